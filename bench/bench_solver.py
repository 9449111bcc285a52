"""Benchmark of the impact-stage integrators (issue 3, "Speed").

Case 2 (steel cone, beta = 10 deg), V = 12 m/s, N = 20 modes, impact + penetration stage up to
t = 3 T_sc. Error metric: the relative error of the largest deflection max |w(x, t)| over a
fixed grid of 601 times in [0, 3 T_sc] and 400 points x in [0, R], against the order-5 "radau"
at rtol = 1e-12 (the default is "radau13", Radau IIA of order 13: the reference is another
method).

Methods: the paper's RK4 in a at da = 1e-4 (the baseline); the default method over a ladder of
rtol; each scipy.integrate method over a ladder of rtol. For each ladder the chosen rtol is the
loosest one whose error is <= 1e-6 and whose next tighter rung also passes (so that a lucky
cancellation at one loose rtol is not picked). CPU time by time.process_time, best of 3 repeats,
all in this process, (a) for the whole run with output sampling (simulate + max |w|) and (b) for
the integration alone (Solver(...).advance_to(3 T_sc)); output costs are the same for every
method, so (b) isolates the integrators.

Run:  python bench/bench_solver.py [--repeats 3] [--quick]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import model  # noqa: E402
from model import Cone, Solver, simulate  # noqa: E402

N = 20
TARGET = 1e-6
GOALS = {"paper-rk4 / default": 30.0, "best scipy / default": 5.0}
SCIPY = ("RK45", "DOP853", "Radau", "BDF", "LSODA")


def half_decades(lo_exp: float, hi_exp: float):
    """rtol = 10^-k for k = lo_exp, lo_exp + 0.5, ..., hi_exp (loose to tight)"""
    return [float(10.0 ** -k) for k in np.arange(lo_exp, hi_exp + 0.25, 0.5)]


# the default (Radau IIA order 13), the order-5 radau it replaced, and scipy's methods
# The default (radau13) runs an rtol looser than its max_rtol at max_rtol: ladder from there.
LADDERS = {model.DEFAULT_METHOD: [r for r in half_decades(2, 11)
                                  if r <= model.integrate.max_rtol(model.DEFAULT_METHOD)],
           "radau": half_decades(2, 11),
           **{m: half_decades(2, 11) for m in SCIPY}}


class Case:
    def __init__(self):
        self.cone = Cone.case2(12.0)
        self.t_end = 3.0 * self.cone.T_sc
        self.t = np.linspace(0.0, self.t_end, 601)
        self.x = np.linspace(0.0, self.cone.R, 400)
        model.get_tables(N, self.cone.nu)                      # build/load tables once

    def w_max(self, **options) -> float:
        res = simulate(self.cone, N, t_eval=self.t, **options)
        return float(np.abs(res.w(self.x)).max())

    def advance(self, **options):
        solver = Solver(self.cone, N, **options)
        solver.advance_to(self.t_end)
        return solver


def cpu(fn, repeats: int) -> float:
    best = math.inf
    for _ in range(repeats):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return best


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true",
                        help="decade ladders only (fewer runs)")
    args = parser.parse_args(argv)
    case = Case()
    ladders = {m: (r[::2] if args.quick else r) for m, r in LADDERS.items()}

    print(f"case 2, V = {case.cone.V} m/s, N = {N}, t_end = 3 T_sc = {case.t_end * 1e3:.3f} ms, "
          f"grid {len(case.t)} times x {len(case.x)} points; error target {TARGET:g}")
    ref = case.w_max(method="radau", rtol=1e-12)
    print(f"reference (radau, rtol 1e-12): max |w| = {ref:.12e} m\n")

    def error(**options):
        try:
            return abs(case.w_max(**options) / ref - 1.0)
        except ArithmeticError as exc:                         # breakdown / failed steps
            print(f"    {options}: failed: {exc}")
            return math.inf

    rows = []
    # baseline
    opts = dict(method="paper-rk4", da=1e-4)
    rows.append(("paper-rk4", "da=1e-4", error(**opts), opts))

    ladder_log = {}
    for method, ladder in ladders.items():
        errs = []
        chosen = None
        for i, rtol in enumerate(ladder):
            e = error(method=method, rtol=rtol)
            errs.append((rtol, e))
            if e <= TARGET and i > 0 and errs[i - 1][1] <= TARGET:
                chosen = errs[i - 1][0]
                break
        else:
            # the tightest rung passing on its own, if any
            passing = [r for r, e in errs if e <= TARGET]
            chosen = passing[0] if passing else None
        ladder_log[method] = errs
        if chosen is None:
            rows.append((method, "none", math.inf, None))
        else:
            e = dict(errs)[chosen]
            rows.append((method, f"rtol={chosen:.0e}", e, dict(method=method, rtol=chosen)))

    print("error ladders (rtol: relative error of max |w|):")
    for method, errs in ladder_log.items():
        print(f"  {method:7s} " + "  ".join(f"{r:.0e}:{e:.1e}" for r, e in errs))
    print()

    results = []
    for name, setting, err, opts in rows:
        if opts is None:
            results.append((name, setting, err, math.nan, math.nan, None))
            continue
        t_full = cpu(lambda o=opts: case.w_max(**o), args.repeats)
        t_int = cpu(lambda o=opts: case.advance(**o), args.repeats)
        s = case.advance(**opts)
        results.append((name, setting, err, t_full, t_int, s))

    hdr = (f"{'method':10s} {'setting':11s} {'error':>9s} {'CPU full [s]':>13s} "
           f"{'CPU integ. [s]':>15s} {'steps':>6s} {'nfev':>7s} {'njev':>5s} {'nlu':>5s}")
    print(hdr)
    print("-" * len(hdr))
    for name, setting, err, t_full, t_int, s in results:
        counters = (f"{s.nsteps:6d} {s.nfev:7d} {s.njev:5d} {s.nlu:5d}" if s is not None
                    else f"{'-':>6s} {'-':>7s} {'-':>5s} {'-':>5s}")
        print(f"{name:10s} {setting:11s} {err:9.2e} {t_full:13.4f} {t_int:15.4f} {counters}")
    print()

    by = {r[0]: r for r in results}
    default = by[model.DEFAULT_METHOD]
    scipy_ok = [r for r in results if r[0] in SCIPY and np.isfinite(r[3])]
    for label, col in (("with output sampling", 3), ("integration only", 4)):
        rk = by["paper-rk4"][col] / default[col]
        best = min(scipy_ok, key=lambda r: r[col])
        sc = best[col] / default[col]
        print(f"{label}:")
        print(f"  paper-rk4 / default            = {rk:7.2f}x   (goal >= "
              f"{GOALS['paper-rk4 / default']:.0f}x: {'met' if rk >= 30 else 'NOT met'})")
        print(f"  best scipy ({best[0]:6s}) / default = {sc:7.2f}x   (goal >= "
              f"{GOALS['best scipy / default']:.0f}x: {'met' if sc >= 5 else 'NOT met'})")


if __name__ == "__main__":
    main()
