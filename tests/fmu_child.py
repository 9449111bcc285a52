"""Child host for tests/test_fmu.py: drive ConeFMU into a failure and prove the host survives.

    python tests/fmu_child.py <extracted FMU dir> '<JSON list of cases>'

Imports only fmpy (not `model` nor `conefmu`), so the FMU runs on the copies of the packages
it ships in resources/. Each case is a dict:

    {"name": str, "params": {variable: value}, "expect": "init" | "discard",
     "dt": float, "steps": int, "probe": output read after (optional, default "F")}

"init": the FMU is instantiated with a logger, the parameters are set, initialisation must
fail; "discard": initialisation must succeed and some doStep (of at most `steps` steps of
`dt` seconds) must fail. Either way the failed instance is freed and a NEW instance with the
default parameters is initialised and stepped `steps` times. One JSON line per case goes to
stdout; the process exits 0 if it got through all cases.
"""

from __future__ import annotations

import json
import math
import sys
from ctypes import byref

import fmpy
from fmpy.fmi1 import FMICallException, calloc, free
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)
from fmpy.logging import addLoggerProxy


class Host:
    """One instance of the FMU with a logger that keeps (status, message)."""

    def __init__(self, unzip_dir, md, name):
        self.md, self.logs = md, []
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.types = {v.name: v.type for v in md.modelVariables}

        def logger(_env, _instance, status, _category, message):
            self.logs.append((status, (message or b"").decode(errors="replace")))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(byref(cb))
        self._cb = cb                     # keep the ctypes callbacks alive
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip_dir,
                             modelIdentifier=md.coSimulation.modelIdentifier,
                             instanceName=name)
        self.fmu.instantiate(callbacks=cb, loggingOn=True)

    def set(self, params):
        for name, value in params.items():
            if self.types[name] == "Integer":
                self.fmu.setInteger([self.vr[name]], [int(value)])
            elif self.types[name] == "Boolean":
                self.fmu.setBoolean([self.vr[name]], [bool(value)])
            elif self.types[name] == "String":
                self.fmu.setString([self.vr[name]], [str(value)])
            else:
                self.fmu.setReal([self.vr[name]], [float(value)])

    def init(self, params):
        self.fmu.setupExperiment(startTime=0.0)
        self.set(params)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def messages(self, min_status):
        return [m for s, m in self.logs if s >= min_status]


def failure(exc):
    return {"function": exc.function, "status": exc.status, "text": str(exc)}


def run_case(unzip_dir, md, case):
    out = {"name": case["name"], "failed": None}
    host = Host(unzip_dir, md, case["name"])
    dt, steps = case["dt"], case["steps"]
    try:
        host.init(case["params"])
        out["initialised"] = True
        t = 0.0
        for k in range(steps):
            host.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=dt)
            t = (k + 1) * dt
        out["steps_done"] = steps
    except FMICallException as exc:
        out["failed"] = failure(exc)
        out["t_fail"] = t if out.get("initialised") else None
    out["messages"] = host.messages(min_status=1)        # warning, discard, error, fatal
    if out["failed"] and out["failed"]["status"] == 2:   # Discard: the FMU is still usable
        host.fmu.terminate()
    host.fmu.freeInstance()

    # the host is alive: a new instance with good parameters works
    good = Host(unzip_dir, md, case["name"] + "-after")
    good.init({})
    t, vr_F = 0.0, good.vr[case.get("probe", "F")]
    for k in range(steps):
        good.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=dt)
        t = (k + 1) * dt
    F = good.fmu.getReal([vr_F])[0]
    good.fmu.terminate()
    good.fmu.freeInstance()
    out["after"] = {"steps": steps, "F": F, "finite": math.isfinite(F)}
    return out


def main(argv):
    unzip_dir, cases = argv[1], json.loads(argv[2])
    md = fmpy.read_model_description(unzip_dir)
    for case in cases:
        print(json.dumps(run_case(unzip_dir, md, case)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
