"""The cost of a communication step with the speed as an input (ConeFMU's motion = input, a
coupled co-simulation), along a long run: it must not grow with the number of steps taken.

    python bench/bench_input_steps.py [--steps 6000] [--block 1000] [--N 12]

Case 1 (model.Cone.case1, 8.28 m/s held), the vertex 1 mm above the water, steps of 10 us
(T_sc / 162): model.Solver with model.dynamics.motion.InputSpeed stepped as ConeFMU's doStep
steps it (`motion.extend(t0, t1, V)`, then `advance_to(t1)`). Prints the CPU per step of each
block of steps and, as the SUMMARY, the ratio of the last block to the first block after
full wetting (t* is about step 150): 1 for a cost that does not grow. (Before 2026-12-22 the
pieces of the input speed were copied at every step: 560 -> 1070 us per step from 2 000 to
6 000 steps, a ratio of 1.9.)
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import model                                              # noqa: E402
from model.dynamics.motion import InputSpeed              # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=6000)
    ap.add_argument("--block", type=int, default=1000)
    ap.add_argument("--N", type=int, default=12)
    args = ap.parse_args(argv)
    cone = model.Cone.case1()
    solver = model.Solver(cone, args.N, motion=InputSpeed(), z0=1e-3)
    h = 1e-5
    blocks, t0 = [], time.process_time()
    for k in range(args.steps):
        solver.motion.extend(k * h, (k + 1) * h, cone.V)
        solver.advance_to((k + 1) * h)
        if (k + 1) % args.block == 0:
            t1 = time.process_time()
            blocks.append((t1 - t0) / args.block * 1e6)
            t0 = t1
            print(f"steps {k + 2 - args.block:6d}-{k + 1:6d}: {blocks[-1]:7.1f} us per step "
                  f"(CPU)", flush=True)
    wet = [b for i, b in enumerate(blocks) if i * args.block * h > solver.t_star * cone.T_sc]
    ratio = wet[-1] / wet[0] if len(wet) >= 2 else None
    print("SUMMARY " + json.dumps({"us_per_step_blocks": [round(b, 1) for b in blocks],
                                   "last_over_first_wetted_block": ratio,
                                   "t_star_s": solver.t_star * cone.T_sc, "N": args.N,
                                   "steps": args.steps}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
