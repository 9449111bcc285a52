"""Child host for tests/test_fmu_state.py: restore FMU states in fmpy, in a fresh process.

    python tests/fmu_state_child.py refuse <extracted FMU dir> <state file> [<state file> ...]
    python tests/fmu_state_child.py resume <extracted FMU dir> <state file> <dt> <k1> <k2> \
        [<speed law JSON>]

Imports only fmpy and numpy (not `model` nor `conefmu`), so the FMU runs on the copies of
the packages it ships in resources/.

refuse: for each file, a new instance is initialised with the defaults, the bytes go through
fmi2DeSerializeFMUstate and fmi2SetFMUstate (fmpy's deSerializeFMUstate / setFMUstate), and
the instance is freed; one JSON line per file says which call failed with which status and
what the FMU logged. Then a new instance runs 20 steps: the host is still alive and works.

resume: a new instance, instantiated but not initialised, restores the state and steps from
the communication point k1 * dt to k2 * dt (the points of np.arange(k2 + 1) * dt, as the
parent computes them), printing every Real and Integer output after every step. With a speed
law [V0, c] (motion = input) V_in = V0 (1 - c t) is set before each doStep at its start t.
"""

from __future__ import annotations

import json
import math
import sys
from ctypes import byref

import fmpy
import numpy as np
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
        outs = [v for v in md.modelVariables if v.causality == "output"]
        self.real = [v.valueReference for v in outs if v.type == "Real"]
        self.int = [v.valueReference for v in outs if v.type == "Integer"]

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

    def init(self):
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def outputs(self):
        return list(self.fmu.getReal(self.real)) + list(self.fmu.getInteger(self.int))

    def free(self):
        try:
            self.fmu.freeInstance()
        finally:
            self.fmu.component = None     # never twice (tests/support/hosts.free_instance)


def refuse(unzip_dir, md, path):
    out = {"file": path, "failed": None}
    host = Host(unzip_dir, md, "refuse")
    host.init()
    with open(path, "rb") as f:
        blob = f.read()
    call = "fmi2DeSerializeFMUstate"
    try:
        state = host.fmu.deSerializeFMUstate(blob)
        call = "fmi2SetFMUstate"
        host.fmu.setFMUstate(state)
        out["restored"] = True
    except FMICallException as exc:
        out["failed"] = {"function": call, "status": exc.status}
    out["messages"] = [m for s, m in host.logs if s >= 3]
    host.free()
    return out


def alive(unzip_dir, md, steps=20, dt=1e-4):
    host = Host(unzip_dir, md, "alive")
    host.init()
    for k in range(steps):
        host.fmu.doStep(currentCommunicationPoint=k * dt, communicationStepSize=dt)
    values = host.outputs()
    host.fmu.terminate()
    host.free()
    return {"alive": True, "finite": all(math.isfinite(v) for v in values)}


def resume(unzip_dir, md, path, dt, k1, k2, law=None):
    host = Host(unzip_dir, md, "resume")
    with open(path, "rb") as f:
        state = host.fmu.deSerializeFMUstate(f.read())
    host.fmu.setFMUstate(state)
    host.fmu.freeFMUstate(state)
    v_in = [v.valueReference for v in md.modelVariables if v.name == "V_in"]
    grid = np.arange(k2 + 1) * dt
    rows = []
    for t0, t1 in zip(grid[k1:-1], grid[k1 + 1:], strict=True):
        if law is not None:
            host.fmu.setReal(v_in, [law[0] * (1.0 - law[1] * t0)])
        host.fmu.doStep(currentCommunicationPoint=t0, communicationStepSize=t1 - t0)
        rows.append(host.outputs())
    host.fmu.terminate()
    host.free()
    return {"rows": rows}


def main(argv):
    mode, unzip_dir = argv[1], argv[2]
    md = fmpy.read_model_description(unzip_dir)
    if mode == "refuse":
        for path in argv[3:]:
            print(json.dumps(refuse(unzip_dir, md, path)), flush=True)
        print(json.dumps(alive(unzip_dir, md)), flush=True)
    elif mode == "resume":
        path, dt, k1, k2 = argv[3], float(argv[4]), int(argv[5]), int(argv[6])
        law = json.loads(argv[7]) if len(argv) > 7 else None
        print(json.dumps(resume(unzip_dir, md, path, dt, k1, k2, law)), flush=True)
    else:
        raise SystemExit(f"unknown mode {mode!r}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
