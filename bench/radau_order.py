"""Why an implicit method cannot be 30x faster than RK4 at N = 20: the observed order.

Case 2 at V = 12 m/s, N = 20, to 3 T_sc, errors of the gauge-strain and force histories (the
work-precision measures of bench/work_precision.py) against radau at rtol = 1e-12, for
(a) radau with its error control switched off at a constant step da (every step accepted),
(b) paper-rk4 at the same da, and (c) the adaptive radau over a ladder of rtol, with the
number of steps and of right-hand-side evaluations.

What it shows (docs/performance.md, "Why the speed targets are not met"): the strain error is
split into the impact stage (read from the steps' dense output: Radau's collocation polynomial,
local order 4) and the penetration stage (exact from the state at a = 1: the method's own
global order 5); both are of the same size at error 1e-6, so neither a better interpolant nor
a better end point alone buys much. And RK4 is stable up to da ~ 3e-3 at N = 20 while it needs
da ~ 1e-3 for 1e-6: the problem is not stiff at that accuracy, so an implicit method has no
large step to gain over an explicit one at N = 20, only a higher order.

Run:  python bench/radau_order.py
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import work_precision as wp  # noqa: E402

import model  # noqa: E402
from model import integrators  # noqa: E402


class FixedStepRadau(integrators.Radau5):
    """Radau5 at a constant step: the error estimate is made to accept every step (the
    Newton iteration still converges to the usual tolerance)."""

    da = 1e-2

    def step(self):
        self.h = self.da
        return super().step()

    def _scale(self, y0, y1):
        return super()._scale(y0, y1) * 1e12


def main() -> int:
    integrators.METHODS["radau-fixed"] = FixedStepRadau
    cone = model.Cone.case2(12.0)
    N = 20
    model.get_tables(N, cone.nu)
    ref = wp.run_case(cone, N, "radau", {"rtol": 1e-12})
    rows = []

    def run(label, method, options):
        t0 = time.process_time()
        r = wp.run_case(cone, N, method, options)
        cpu = time.process_time() - t0
        if r["status"] != "ok":
            rows.append((label, r["status"], math.nan, math.nan, math.nan, math.nan, 0, 0, cpu))
            return
        e = wp.measure(r, ref)
        scale = abs(ref["strain"]).max()
        diff = abs(r["strain"] - ref["strain"]) / scale
        t_star = (min(r["t_star"], ref["t_star"]), max(r["t_star"], ref["t_star"]))
        impact = diff[r["t"] < t_star[0] * 0.999].max()
        penetration = diff[r["t"] > t_star[1] * 1.001].max()
        rows.append((label, "ok", e["strain"], impact, penetration, e["force"], r["nsteps"],
                     r.get("nfev", 0), cpu))

    for da in (1e-2, 5e-3, 2.5e-3, 1.25e-3):
        FixedStepRadau.da = da
        # rtol only sets the Newton tolerance here
        run(f"radau fixed da={da:g}", "radau-fixed", {"rtol": 1e-10})
        run(f"paper-rk4 da={da:g}", "paper-rk4", {"da": da})
    for rtol in (1e-6, 1e-7, 1e-8, 1e-9):
        run(f"radau rtol={rtol:g}", "radau", {"rtol": rtol})

    print(f"case 2, V = 12 m/s, N = {N}; errors against radau rtol=1e-12")
    print(f"{'run':28s} {'status':8s} {'strain':>9s} {'(impact':>9s} {'penetr.)':>9s} "
          f"{'force':>9s} {'steps':>6s} {'rhs':>6s} {'CPU [s]':>8s}")
    for label, status, es, ei, ep, ef, steps, nfev, cpu in rows:
        print(f"{label:28s} {status:8s} {es:9.2e} {ei:9.2e} {ep:9.2e} {ef:9.2e} {steps:6d} "
              f"{nfev:6d} {cpu:8.3f}")
    fixed = [r for r in rows if r[0].startswith("radau fixed") and r[1] == "ok"]
    for (l0, _, e0, *_), (l1, _, e1, *_) in zip(fixed, fixed[1:], strict=False):
        print(f"observed order of radau on the strain, {l0.split()[-1]} -> "
              f"{l1.split()[-1]}: {math.log2(e0 / e1):.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
