"""The iterated coupled drop through fmpy, timed against a baseline revision (issue 16: an
iterating master saves both FMUs' states every communication step and restores them after
every trial, so a save and a restore weigh as much as a step).

    python bench/fmu_iterated_drop.py --baseline REV [--t-end 3e-3] [--step 1e-5]
        [--mass 5] [--N 12] [--rounds 3]

conefmu.cosim.run_fmpy_iterated (ConeFMU with motion = input and DropBody, the iterated
exchange of docs/coupling.md section 5): case 1 from 1 mm, a body of --mass kg, --N modes,
fixed steps. Each run is a child process (a process imports `model` once, and the FMUs then
run the host's copy): the FMUs built from REV (a git worktree, removed after) and from this
tree, in alternation, --rounds times each, best CPU time per communication step kept. CPU
times on this shared machine move by up to 2x between minutes, so the rounds alternate and
the ratio is of the best of each; bench/fmu_state_instructions.py counts a save and a
restore in instructions. The last line is `SUMMARY {json}` with both and their ratio.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_CHILD = r"""
import json, sys, tempfile, time
import model
from conefmu import cosim
fmus = cosim.build_fmus(tempfile.mkdtemp(), n_max={N})
cp, bp = cosim.drop_parameters(model.Cone.case1(), mass={mass}, height=1e-3, n_modes={N})
t0 = time.process_time()
run, it = cosim.run_fmpy_iterated(cp, bp, {step}, {t_end}, fmus=fmus)
cpu = time.process_time() - t0
print(json.dumps({{"steps": len(run.t), "cone_steps_per_step": float(it.mean()),
                  "ms_per_step": 1e3 * cpu / max(len(run.t), 1), "status": run.status,
                  "V_end": float(run.V[-1])}}))
"""


def child(root: Path, args) -> dict:
    script = _CHILD.format(N=args.N, mass=args.mass, step=args.step, t_end=args.t_end)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(root)}, cwd=tempfile.gettempdir(),
                          timeout=3600)
    if done.returncode != 0:
        raise SystemExit(f"run from {root} failed:\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--baseline", required=True, help="git revision to compare with")
    ap.add_argument("--t-end", type=float, default=3e-3)
    ap.add_argument("--step", type=float, default=1e-5)
    ap.add_argument("--mass", type=float, default=5.0)
    ap.add_argument("--N", type=int, default=12)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="conefmu-base-") as tmp:
        base = Path(tmp) / "tree"
        subprocess.run(["git", "worktree", "add", "--detach", str(base), args.baseline],
                       cwd=ROOT, check=True, capture_output=True)
        try:
            runs = {"baseline": [], "main": []}
            for k in range(args.rounds):
                for name, root in (("baseline", base), ("main", ROOT)):
                    runs[name].append(child(root, args))
                    r = runs[name][-1]
                    print(f"round {k + 1} {name:<9} {r['ms_per_step']:8.3f} ms per step "
                          f"({r['steps']} steps, {r['cone_steps_per_step']:.2f} cone steps "
                          f"each, {r['status']})", flush=True)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(base)], cwd=ROOT,
                           capture_output=True)
    best = {name: min(r["ms_per_step"] for r in rs) for name, rs in runs.items()}
    same = runs["baseline"][0]["V_end"] == runs["main"][0]["V_end"]
    print(f"best: baseline {best['baseline']:.3f} ms, main {best['main']:.3f} ms per "
          f"communication step; main / baseline {best['main'] / best['baseline']:.2f}; "
          f"same final V: {same}")
    print("SUMMARY " + json.dumps({"baseline": args.baseline, "best_ms_per_step": best,
                                   "main_over_baseline": best["main"] / best["baseline"],
                                   "same_V_end": same, "runs": runs}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
