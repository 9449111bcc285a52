"""Instructions of a ConeFMU state save and restore through fmpy, against a step (issue 16:
an iterating master saves the FMU's state every communication step and restores it after
every trial), counted by callgrind.

    python bench/fmu_state_instructions.py [--fmu ConeFMU.fmu] [--steps 300] [--N 12]

The scene of bench/restore_instructions.py through the FMU: motion = input, V_in = 12 m/s
set before every 10 us step, N modes, the FMU's other defaults. After --steps steps (the
impact stage: the stepper's state, the input's intervals), callgrind counts ten of each of
(one run per line, so each count is of that call alone):

    get       fmi2GetFMUstate + fmi2FreeFMUstate (what a master saves every step)
    set       fmi2SetFMUstate of a state saved one step back (what it restores every trial)
    bytes     fmi2SerializeFMUstate + fmi2DeSerializeFMUstate + fmi2SetFMUstate +
              fmi2FreeFMUstate of that state (a checkpoint written and read back)
    step      setReal(V_in) + fmi2DoStep + getReal of every Real output

An A/B of two builds: run it with --fmu of each (a process imports `model` once, so one
build per process: the children are separate). Needs valgrind; a few minutes. The last line
is `SUMMARY {json}`: per call the instructions, and get + set over a step.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from fmu_instructions import CHILD_OPEN, need_valgrind, this_tree_fmu  # noqa: E402
from restore_instructions import callgrind_total  # noqa: E402

# After CHILD_OPEN (fmu_instructions.py: the instance initialised with the settings; vr the
# Real outputs, byname the variables).
_COUNTED = r"""
V_in = byname["V_in"].valueReference
h = 1e-5
def step(k):
    fmu.setReal([V_in], [12.0])
    fmu.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
    fmu.getReal(vr)
for k in range({steps}):
    step(k)
for _ in range(3):                     # warm: the stepper template, the caches
    s = fmu.getFMUstate(); step({steps}); fmu.setFMUstate(s); fmu.freeFMUstate(s)
state = fmu.getFMUstate()
step({steps})
toggle = ["callgrind_control", "-i"]
subprocess.run(toggle + ["on", str(os.getpid())], check=True, capture_output=True)
for _ in range(10):
    if {mode!r} == "get":
        fmu.freeFMUstate(fmu.getFMUstate())
    elif {mode!r} == "set":
        fmu.setFMUstate(state)
    elif {mode!r} == "bytes":
        copy = fmu.deSerializeFMUstate(fmu.serializeFMUstate(state))
        fmu.setFMUstate(copy)
        fmu.freeFMUstate(copy)
    else:
        fmu.setFMUstate(state)
        step({steps})
subprocess.run(toggle + ["off", str(os.getpid())], check=True, capture_output=True)
fmu.terminate()
fmu.freeInstance()
"""

MODES = ("get", "set", "bytes", "set_and_step")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fmu", help="ConeFMU.fmu (default: build one from this tree)")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--N", type=int, default=12)
    args = ap.parse_args(argv)
    need_valgrind()
    with tempfile.TemporaryDirectory(prefix="conefmu-state-") as tmp:
        tmp = Path(tmp)
        fmu = Path(args.fmu) if args.fmu else this_tree_fmu(tmp)
        counts = {}
        for mode in MODES:
            settings = {"motion": "input", "N": str(args.N), "V_in": "12.0"}
            script = CHILD_OPEN.format(fmu=str(fmu), unzip=str(tmp / f"unzip-{mode}"),
                                       settings=settings) + \
                _COUNTED.format(steps=args.steps, mode=mode)
            counts[mode] = callgrind_total(script, tmp, mode) // 10
            print(f"  {mode:<13}{counts[mode]:14,d} instructions", flush=True)
    counts["step"] = counts.pop("set_and_step") - counts["set"]
    print(f"  {'step':<13}{counts['step']:14,d} instructions (set_and_step - set)")
    ratio = (counts["get"] + counts["set"]) / counts["step"]
    print(f"get + set = {ratio:.2f} steps ({fmu}, N = {args.N}, after {args.steps} steps)")
    print("SUMMARY " + json.dumps({"fmu": str(fmu), "N": args.N, "steps": args.steps,
                                   "per_call": counts, "get_and_set_over_step": ratio}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
