"""The cost of a communication step with the speed as an input (ConeFMU's motion = input, a
coupled co-simulation), along a long run: it must not grow with the number of steps taken.

    python bench/bench_input_steps.py [--steps 6000] [--block 1000] [--N 12] [--repeats 20]
                                      [--long-impact]

Case 1 (model.Cone.case1, 8.28 m/s held), the vertex 1 mm above the water, steps of 10 us
(T_sc / 162): model.Solver with model.dynamics.motion.InputSpeed stepped as ConeFMU's doStep
steps it (`motion.extend(t0, t1, V)`, then `advance_to(t1)`). Prints the CPU per step of each
block of steps and, as the SUMMARY, the ratio of the last block to the first block after
full wetting (t* is about step 150): 1 for a cost that does not grow. (Before 2026-12-22 the
pieces of the input speed were copied at every step: 560 -> 1070 us per step from 2 000 to
6 000 steps, a ratio of 1.9.)

At the end of each block it also saves the state as plain data and restores it, as ConeFMU's
fmi2GetFMUstate and fmi2SetFMUstate do (Solver.get_state_data / set_state_data; an iterating
master, model.analysis.coupling.iterated_step, saves every step and restores after every
trial), the restored state one step old (the last step taken again after it): the CPU of a
save and of a restore, and the SUMMARY's restore_last_over_first, the growth of a restore
along the run, and restore_over_step, a restore against a step of the same block.
(Before 2026-12-22 09:00 a restore built all the input's pieces again and checked each break
in Python: 0.9 ms after 100 steps, 7.8 ms after 20 000, at case 1, N = 12, T_sc / 100.)

--long-impact: `model.Cone()` (R = 1 m, 10 deg, 12 m/s, T_sc = 14.5 ms) from contact in
steps of 1 us, so that 10 000 steps (--steps 10000 --block 2000) stay in the impact stage,
where the compiled kernel reads the input's pieces at every step: the growth of a step with
the number of pieces (before f851849 the kernel packed all of them into one array at every
change: 607 618 626 637 662 us per step per block, then 566 567 575 574 593; interleaved
runs, 2026-12-22). Its SUMMARY ratio is then over all blocks (every block is wetted).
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
    ap.add_argument("--repeats", type=int, default=20, help="save/restore pairs per block")
    ap.add_argument("--long-impact", action="store_true",
                    help="model.Cone() from contact at 1 us steps (see above)")
    args = ap.parse_args(argv)
    if args.long_impact:
        cone, z0, h = model.Cone(), 0.0, 1e-6
    else:
        cone, z0, h = model.Cone.case1(), 1e-3, 1e-5
    solver = model.Solver(cone, args.N, motion=InputSpeed(), z0=z0)

    def step(k):
        solver.motion.extend(k * h, (k + 1) * h, cone.V)
        solver.advance_to((k + 1) * h)

    blocks, saves, restores, t0 = [], [], [], time.process_time()
    for k in range(args.steps):
        step(k)
        if (k + 1) % args.block == 0:
            t1 = time.process_time()
            blocks.append((t1 - t0) / args.block * 1e6)
            save = restore = 0.0
            for _ in range(args.repeats):          # save at k, step k + 1, back to k
                c0 = time.process_time()
                state = solver.get_state_data()
                c1 = time.process_time()
                step(k + 1)
                c2 = time.process_time()
                solver.set_state_data(state)
                c3 = time.process_time()
                save, restore = save + c1 - c0, restore + c3 - c2
            saves.append(save / args.repeats * 1e6)
            restores.append(restore / args.repeats * 1e6)
            print(f"steps {k + 2 - args.block:6d}-{k + 1:6d}: {blocks[-1]:7.1f} us per step "
                  f"(CPU), state saved in {saves[-1]:6.1f} us, restored in {restores[-1]:6.1f} "
                  "us", flush=True)
            t0 = time.process_time()
    t_star = None if solver.t_star is None else solver.t_star * cone.T_sc   # None: impact
    wet = [b for i, b in enumerate(blocks) if t_star is None or i * args.block * h > t_star]
    ratio = wet[-1] / wet[0] if len(wet) >= 2 else None
    print("SUMMARY " + json.dumps({"us_per_step_blocks": [round(b, 1) for b in blocks],
                                   "last_over_first_wetted_block": ratio,
                                   "us_per_save": [round(b, 1) for b in saves],
                                   "us_per_restore": [round(b, 1) for b in restores],
                                   "restore_last_over_first": restores[-1] / restores[0],
                                   "restore_over_step": [
                                       round(r / b, 2)
                                       for r, b in zip(restores, blocks, strict=True)],
                                   "t_star_s": t_star, "N": args.N,
                                   "steps": args.steps}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
