"""Instructions of a state restore along a long input-speed run (issue 16: an iterating master
restores a state every step), counted by callgrind, against a step of the same run.

    python bench/restore_instructions.py [--steps 300 3000 20000] [--N 12]

Case 1 (model.Cone.case1), the speed an input (model.dynamics.motion.InputSpeed) held at V,
steps of 10 us, as bench_input_steps.py: after each number of steps, the state is saved as
plain data (Solver.get_state_data, what ConeFMU's fmi2GetFMUstate keeps), one more step is
taken, and the state is restored (set_state_data) ten times; callgrind counts only those ten
restores (callgrind_control -i on/off), then, in a second run, ten restore-and-step pairs. A
restore that does not grow with the run counts the same after 20 000 steps as after 300.
Timings of the same thing move by 2x on this machine (bench_input_steps.py prints them);
instructions repeat. Needs valgrind; about a minute per 1 000 steps. The last line is
`SUMMARY {json}`: per number of steps the instructions of a restore and of a step, their
ratio, and the growth of a restore from the first number of steps to the last.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_CHILD = r"""
import os, subprocess, sys
sys.path.insert(0, {root!r})
import model
from model.dynamics.motion import InputSpeed
cone = model.Cone.case1()
s = model.Solver(cone, {N}, motion=InputSpeed(), z0=1e-3)
h = 1e-5
def step(k):
    s.motion.extend(k * h, (k + 1) * h, cone.V)
    s.advance_to((k + 1) * h)
n = {steps}
for k in range(n):
    step(k)
for _ in range(3):                   # warm: the stepper template, the caches
    d = s.get_state_data(); step(n); s.set_state_data(d)
d = s.get_state_data(); step(n)
toggle = ["callgrind_control", "-i"]
subprocess.run(toggle + ["on", str(os.getpid())], check=True, capture_output=True)
for _ in range(10):
    s.set_state_data(d)
    if {with_step}:
        step(n)
subprocess.run(toggle + ["off", str(os.getpid())], check=True, capture_output=True)
"""


def count(steps: int, N: int, with_step: bool, work: Path) -> int:
    script = _CHILD.format(root=str(ROOT), N=N, steps=steps, with_step=with_step)
    return callgrind_total(script, work, f"{steps}.{int(with_step)}") // 10


def callgrind_total(script: str, work: Path, tag: str) -> int:
    """All instructions callgrind counts while the Python `script` has instrumentation on
    (it toggles it with callgrind_control -i on/off around what it measures)."""
    path = work / f"child.{tag}.py"
    path.write_text(script)
    out = work / f"callgrind.{tag}"
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")  # no spinning
    done = subprocess.run(["valgrind", "--tool=callgrind", "--instr-atstart=no",
                           f"--callgrind-out-file={out}", sys.executable, str(path)],
                          capture_output=True, text=True, env=env, timeout=7200)
    if done.returncode != 0 or not out.exists():
        raise SystemExit(f"callgrind run failed:\n{done.stderr[-2000:]}")
    annotate = subprocess.run(["callgrind_annotate", str(out)], capture_output=True,
                              text=True, check=True).stdout
    total = re.search(r"^\s*([\d,]+) \(100\.0+%\)\s+PROGRAM TOTALS", annotate, re.M)
    if total is None:
        raise SystemExit("callgrind_annotate: no PROGRAM TOTALS line")
    return int(total.group(1).replace(",", ""))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, nargs="+", default=[300, 3000, 20000])
    ap.add_argument("--N", type=int, default=12)
    args = ap.parse_args(argv)
    for tool in ("valgrind", "callgrind_control", "callgrind_annotate"):
        if shutil.which(tool) is None:
            raise SystemExit(f"{tool} not found: this bench needs valgrind")
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.steps:
            restore = count(n, args.N, False, Path(tmp))
            step = count(n, args.N, True, Path(tmp)) - restore
            rows[n] = {"restore": restore, "step": step, "restore_over_step": restore / step}
            print(f"after {n:6d} steps: restore {restore:12,d} instructions, step "
                  f"{step:12,d}, ratio {restore / step:6.2f}", flush=True)
    first, last = rows[args.steps[0]], rows[args.steps[-1]]
    print("SUMMARY " + json.dumps({"per_steps": rows, "N": args.N,
                                   "restore_last_over_first":
                                       last["restore"] / first["restore"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
