"""Child host for tests/test_fmu_misuse.py: call ConeFMU out of sequence and survive.

    python tests/fmu_misuse_child.py <extracted FMU dir> [case ...]

Runs each case (all of CASES if none is named) on its own instance in this one process, prints
one JSON line per case -- {"name", "calls": [[call, status], ...], "logs": [[status, message],
...], plus case-specific fields} -- frees every instance exactly once, then proves the host is
alive with a fresh instance run with the defaults ({"name": "alive", ...}) and exits 0.
A crash shows as a negative return code in the parent.

Like tests/fmu_child.py it imports only fmpy, so the FMU runs on the packages it ships.

`raw_double_free` is not in CASES: it calls fmpy's freeInstance twice on one instance, which
is undefined behaviour in the host (pythonfmu deletes the C++ component twice; glibc aborts
the process with "free(): double free detected in tcache 2"). Run it by name to see it.
"""

from __future__ import annotations

import json
import math
import sys

import fmpy
from fmpy.fmi1 import FMICallException

from fmu_child import Host

DT = None       # T_sc / 20 of the FMU's default cone, set in main()


class Case:
    def __init__(self, unzip_dir, md, name):
        self.name = name
        self.host = Host(unzip_dir, md, name)
        self.fmu, self.vr = self.host.fmu, self.host.vr
        self.calls = []
        self.extra = {}

    def call(self, label, fn, *args, **kwargs):
        """Run one FMI call; record its status (0 OK) and return the result or None."""
        try:
            result = fn(*args, **kwargs)
            status = 0
        except FMICallException as exc:
            result, status = None, exc.status
        self.calls.append([label, status])
        return result

    def init(self, params=None):
        self.call("setupExperiment", self.fmu.setupExperiment, startTime=0.0)
        self.host.set(params or {})
        self.call("enterInitializationMode", self.fmu.enterInitializationMode)
        self.call("exitInitializationMode", self.fmu.exitInitializationMode)

    def free(self):
        """fmi2FreeInstance once, then forget the pointer (tests/support/hosts.py free_instance)."""
        if self.fmu.component is None:
            return False
        try:
            self.fmu.freeInstance()
        finally:
            self.fmu.component = None
        return True

    def report(self):
        return {"name": self.name, "calls": self.calls,
                "logs": [[s, m] for s, m in self.host.logs if s >= 1], **self.extra}


# ------------------------------------------------------------------------------ the cases
def step_before_init(c):
    c.call("doStep", c.fmu.doStep, 0.0, DT)


def step_in_initialization_mode(c):
    c.call("setupExperiment", c.fmu.setupExperiment, startTime=0.0)
    c.call("enterInitializationMode", c.fmu.enterInitializationMode)
    c.call("doStep", c.fmu.doStep, 0.0, DT)


def _nonpositive(c, dt):
    c.init()
    c.call("doStep", c.fmu.doStep, 0.0, dt)


def step_zero(c):
    _nonpositive(c, 0.0)


def step_negative(c):
    _nonpositive(c, -DT)


def step_nan(c):
    _nonpositive(c, math.nan)


def step_skips_ahead(c):
    c.init()
    c.call("doStep", c.fmu.doStep, 0.0, DT)
    c.call("doStep", c.fmu.doStep, 5 * DT, DT)          # last point is DT, not 5 DT


def step_goes_back(c):
    c.init()
    c.call("doStep", c.fmu.doStep, 0.0, DT)
    c.call("doStep", c.fmu.doStep, DT, DT)
    c.call("doStep", c.fmu.doStep, 0.0, DT)             # repeats a step without setFMUstate


def fixed_parameter_after_init(c):
    c.init()
    c.call("doStep", c.fmu.doStep, 0.0, DT)
    h0, x0 = c.fmu.getReal([c.vr["h"], c.vr["gauge1.x_rel"]])
    n0 = c.fmu.getInteger([c.vr["N"]])[0]
    c.call("setReal h", c.fmu.setReal, [c.vr["h"]], [2 * h0])
    c.call("setInteger N", c.fmu.setInteger, [c.vr["N"]], [3])
    c.call("setReal gauge1.x_rel", c.fmu.setReal, [c.vr["gauge1.x_rel"]], [0.5])
    # the values were not taken
    c.extra["unchanged"] = (list(c.fmu.getReal([c.vr["h"], c.vr["gauge1.x_rel"]])) == [h0, x0]
                            and c.fmu.getInteger([c.vr["N"]])[0] == n0)


def set_output(c):
    c.call("setReal a", c.fmu.setReal, [c.vr["a"]], [0.01])


def terminate_then_step(c):
    c.init()
    c.call("doStep", c.fmu.doStep, 0.0, DT)
    c.call("terminate", c.fmu.terminate)
    c.call("doStep", c.fmu.doStep, DT, DT)
    c.call("setReal V", c.fmu.setReal, [c.vr["V"]], [10.0])
    c.extra["a_after_terminate"] = c.fmu.getReal([c.vr["a"]])[0]     # getters stay allowed


def terminate_then_reset(c):
    """fmi2Reset after fmi2Terminate is legal: the instance starts over and runs again."""
    c.init()
    c.call("doStep", c.fmu.doStep, 0.0, DT)
    c.call("terminate", c.fmu.terminate)
    c.call("reset", c.fmu.reset)
    c.init({"V": 10.0})
    c.call("doStep", c.fmu.doStep, 0.0, DT)
    c.extra["a"] = c.fmu.getReal([c.vr["a"]])[0]


def state_restores_phase(c):
    """The FMU state includes the FMI state: restoring one taken in stepComplete after
    fmi2Terminate allows doStep again, from the restored communication point."""
    c.init()
    c.call("doStep", c.fmu.doStep, 0.0, DT)
    state = c.call("getFMUstate", c.fmu.getFMUstate)
    c.call("doStep", c.fmu.doStep, DT, DT)
    a_first = c.fmu.getReal([c.vr["a"]])[0]
    c.call("terminate", c.fmu.terminate)
    c.call("setFMUstate", c.fmu.setFMUstate, state)
    c.call("doStep", c.fmu.doStep, DT, DT)
    c.extra["same"] = c.fmu.getReal([c.vr["a"]])[0] == a_first
    c.call("freeFMUstate", c.fmu.freeFMUstate, state)


def calls_after_fatal(c):
    """Calls the standard forbids after fmi2Fatal (a bad parameter) still fail cleanly."""
    c.init({"h": -1.0})
    c.call("doStep", c.fmu.doStep, 0.0, DT)
    c.call("exitInitializationMode", c.fmu.exitInitializationMode)


def enter_initialization_twice(c):
    c.init()
    c.call("enterInitializationMode", c.fmu.enterInitializationMode)


def free_twice(c):
    c.init()
    c.call("doStep", c.fmu.doStep, 0.0, DT)
    c.call("terminate", c.fmu.terminate)
    c.extra["freed"] = [c.free(), c.free()]              # the second call does nothing


def raw_double_free(c):
    """Undefined behaviour in the host: NOT in CASES (see the module docstring)."""
    c.init()
    c.fmu.freeInstance()
    print(json.dumps({"name": c.name, "note": "freed once"}), flush=True)
    c.fmu.freeInstance()                                  # glibc aborts here
    c.fmu.component = None


CASES = [step_before_init, step_in_initialization_mode, step_zero, step_negative, step_nan,
         step_skips_ahead, step_goes_back, fixed_parameter_after_init, set_output,
         terminate_then_step, terminate_then_reset, state_restores_phase, calls_after_fatal,
         enter_initialization_twice, free_twice]
ALL = {f.__name__: f for f in CASES + [raw_double_free]}


def alive(unzip_dir, md):
    c = Case(unzip_dir, md, "alive")
    c.init()
    t = 0.0
    for k in range(10):
        c.call("doStep", c.fmu.doStep, t, DT)
        t = (k + 1) * DT
    a, F = c.fmu.getReal([c.vr["a"], c.vr["F"]])
    c.call("terminate", c.fmu.terminate)
    c.free()
    return {"name": "alive", "calls": c.calls, "a": a, "F": F}


def main(argv):
    unzip_dir = argv[1]
    names = argv[2:] or [f.__name__ for f in CASES]
    md = fmpy.read_model_description(unzip_dir)
    global DT
    start = {v.name: float(v.start) for v in md.modelVariables if v.name in ("R", "beta", "V")}
    DT = start["R"] * math.sin(start["beta"]) / start["V"] / 20
    for name in names:
        c = Case(unzip_dir, md, name)
        ALL[name](c)
        c.free()              # allowed in every state, also after fmi2Fatal (FmiSlave._fail)
        print(json.dumps(c.report()), flush=True)
    print(json.dumps(alive(unzip_dir, md)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
