"""Where the time goes at N = 20: the observed order of Radau IIA(5) and what order 13 buys.

Case 2 at V = 12 m/s, N = 20, to 3 T_sc, errors of the gauge-strain and force histories (the
work-precision measures of bench/work_precision.py) against the order-5 radau at
rtol = 1e-12, for (a) radau (order 5) and radau13 (order 13, the default) with their error
control switched off at a constant step da (every step accepted), (b) paper-rk4 at the same
da, and (c) the adaptive radau and radau13 over a ladder of rtol, with the numbers of steps
and of right-hand-side evaluations.

What it shows: the strain error is split into the impact stage (read from the steps' dense
output, the collocation polynomial) and the penetration stage (exact from the state at
a = 1); at error 1e-6 both are of the same size. RK4 is stable up to da ~ 3e-3 at N = 20 and
needs da ~ 1e-3 for 1e-6: the problem is not stiff at that accuracy, so an implicit method
gains nothing from its stability there, only from its order: the order-5 radau needs about
as many right-hand sides as RK4, radau13 a fraction of them.

It also gives what bounds the default at N = 20: (d) the per-step error
|R(i theta) - e^(i theta)| of Radau IIA on a free oscillation of phase theta = omega h per
step, and omega_n h of the modes on the steps of
radau13 and of LSODA; (e) the CPU of one radau13 run with the compiled kernel and with its
numpy code, and where it goes (cProfile over repeated runs). Both methods need about the
same number of right-hand sides: LSODA's (explicit Adams) steps are held by the stability of
mode N, radau13's by the resolution of the modes that carry the strain; radau13 evaluates
its 7 stages at once, and in numpy paid a fixed cost per step as large as its Newton
iterations, which the compiled kernel removes.

Run:  python bench/radau_order.py [--out docs/radau_order.md]
"""

from __future__ import annotations

import argparse
import functools
import math
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cProfile  # noqa: E402
import pstats  # noqa: E402

import numpy as np  # noqa: E402
import work_precision as wp  # noqa: E402

import model  # noqa: E402
from model.integrate import METHODS, kernel  # noqa: E402
from model.integrate.radau import RadauIIA, radau_iia_coefficients  # noqa: E402


def fixed_step(cls):
    """`cls` (RadauIIA) at a constant step `da`: every converged step is accepted (its error
    estimate is reported as 0); the Newton iteration converges to the usual tolerance, with
    the compiled kernel as with the numpy code."""

    class FixedStep(cls):
        da = 1e-2

        def step(self):
            self.h = self.da
            return super().step()

        def _attempt(self, h, extrapolate):
            ok, Z, rate, err, err_norm, ZE, scale, n_iter, nfev = super()._attempt(h, extrapolate)
            return ok, Z, rate, err, (0.0 if ok else err_norm), ZE, scale, n_iter, nfev
    return FixedStep


def oscillation_error(stages: int, theta: float) -> float:
    """|R(i theta) - exp(i theta)| for Radau IIA with `stages` stages: the error of one step
    on y' = i omega y with omega h = theta (R(z) = 1 + z b^T (I - z A)^-1 1)."""
    A = radau_iia_coefficients(stages)["A"]
    z = 1j * theta
    R = 1 + z * A[-1] @ np.linalg.solve(np.eye(stages) - z * A, np.ones(stages))
    return float(abs(R - np.exp(z)))


def resolution(cone, N, ref_rtol=1e-8):
    """(d): the oscillation-error table and omega_n h on the steps of radau13 and LSODA."""
    thetas = (2, 3, 4, 5, 6, 8, 10, 15)
    md = ["| stages (order) | " + " | ".join(f"theta = {t}" for t in thetas) + " |",
          "|---" * (len(thetas) + 1) + "|"]
    for s_ in (3, 5, 7):
        md.append(f"| {s_} ({2 * s_ - 1}) | " + " | ".join(
            f"{oscillation_error(s_, t):.1e}" for t in thetas) + " |")
    solver = model.Solver(cone, N, method="radau13", rtol=ref_rtol)
    sizes = []
    while solver.penetration is None:
        solver._take_step()
        sizes.append(solver.step.a1 - solver.step.a0)
    h = float(np.median(sizes))
    J = solver.system.jacobian(0.5, solver.stepper.y * 0.0)
    omega = np.sort(np.abs(np.linalg.eigvals(J).imag))[::2]          # one per +- pair
    lines = [f"radau13 at rtol = {ref_rtol:g} takes {len(sizes)} steps in a, median "
             f"h = {h:.3g}; omega_n h with omega_n the modal frequencies in a (|Im| of the "
             f"Jacobian's eigenvalues at a = 0.5, b = q = 0), modes 1..{N}: "
             + ", ".join(f"{x:.2g}" for x in omega * h)]
    lsoda = wp.run_case(cone, N, "LSODA", {"rtol": 1e-7}, record_steps=True)
    h_l = float(np.median([d for _, d in lsoda["steps"]]))
    lines.append(f"LSODA at rtol = 1e-7 (about error 1e-6 on the strain): {lsoda['nsteps']} "
                 f"steps, median h = {h_l:.3g}, omega_N h = {omega[-1] * h_l:.2g}: every mode "
                 f"resolved, as the stability of its Adams formulas requires; "
                 f"{lsoda['nfev']} right-hand sides against radau13's {solver.nfev}")
    return md, lines


def _integrate(cone, N):
    s = model.Solver(cone, N, method="radau13", rtol=1e-8)
    while s.penetration is None:
        s._take_step()
    return s


def _profile(cone, N, repeats):
    _integrate(cone, N)
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(repeats):
        s = _integrate(cone, N)
    prof.disable()
    stats = pstats.Stats(prof).stats

    def cum(name, module=""):
        """Cumulative time of the functions called `name` (in files ending with `module`):
        CompiledBackend.stage_tables and kernel.stage_tables share a name, and one calls
        the other."""
        return sum(v[3] for k, v in stats.items()
                   if k[2] == name and k[0].endswith(module)) / repeats
    return s, sum(v[2] for v in stats.values()) / repeats, cum


def cost_split(cone, N, repeats=10):
    """(e): CPU per radau13 run (rtol 1e-8) with the compiled kernel and with its numpy
    code, and the compiled run split by what the profiler sees."""
    rows, runs = [], {}
    for label, compiled in (("compiled kernel (model/integrate/kernel.py)", True),
                            ("numpy code (CONEFMU_KERNEL=numpy)", False)):
        saved = kernel.available
        if not compiled:
            kernel.available = lambda: False
        try:
            with_out = min(wp.run_case(cone, N, "radau13", {"rtol": 1e-8})["cpu"]
                           for _ in range(7))
            integ = []
            for _ in range(7):
                t0 = time.process_time()
                s = _integrate(cone, N)
                integ.append(time.process_time() - t0)
            runs[compiled] = s
            rows.append((label, with_out, min(integ), s.nsteps, s.nfev))
        finally:
            kernel.available = saved
    md = ["| radau13, rtol 1e-8 | CPU with 601 outputs [ms] | integration only [ms] | "
          "per step [us] | steps | rhs |", "|---|---|---|---|---|---|"]
    for label, with_out, integ, steps, nfev in rows:
        md.append(f"| {label} | {1e3 * with_out:.1f} | {1e3 * integ:.1f} | "
                  f"{1e6 * integ / steps:.0f} | {steps} | {nfev} |")
    lines = [f"the same steps and right-hand sides with both codes "
             f"({rows[0][3]} / {rows[1][3]} steps): the same iteration to rounding "
             "(tests/test_kernel.py); speed-up of the integration "
             f"{rows[1][2] / rows[0][2]:.2f}x, of the whole run {rows[1][1] / rows[0][1]:.2f}x"]
    s, total, cum = _profile(cone, N, repeats)
    steps = s.nsteps
    parts = {
        "stage tables (C: Q, Q', S, f and the Cholesky factor of M at the 7 stages)":
            cum("stage_tables", "kernel.py"),
        # kernel.py's wrappers only: CompiledBackend.attempt and .factor (radau.py) share
        # their names and call them (counting both counted the C twice)
        "Newton iterations and error estimate (C: radau_attempt)": cum("attempt", "kernel.py"),
        "factorisations (C: four N x N, with the rank-one update)": cum("factor", "kernel.py"),
        "Jacobian parts (read off the end point's C values)": cum("jacobian", "radau.py"),
        "end point (C: kinematics, slope, Jacobian parts)": cum("end_point", "radau.py"),
    }
    parts["the rest (step control, dense output, solver's checks)"] = \
        total - sum(parts.values())
    md += ["", "| part of the compiled run | CPU per run [ms] | per step [us] |", "|---|---|---|"]
    for label, t in parts.items():
        md.append(f"| {label} | {1e3 * t:.1f} | {1e6 * t / steps:.0f} |")
    md.append(f"| all (profiled) | {1e3 * total:.1f} | {1e6 * total / steps:.0f} |")
    lines.append(f"{steps} steps, {s.nfev} right-hand sides ({s.nfev / steps:.0f} per step), "
                 f"mean Newton iterations per step {(s.nfev - steps) / steps / 7:.1f}; the "
                 "profiler adds its own overhead to every Python call")
    lsoda = min((wp.run_case(cone, N, "LSODA", {"rtol": 1e-7}) for _ in range(3)),
                key=lambda r: r["cpu"])
    lines.append(f"LSODA at rtol = 1e-7 (about error 1e-6 on the strain): {lsoda['nsteps']} "
                 f"steps, {lsoda['nfev']} right-hand sides, CPU {lsoda['cpu']:.3f} s with the "
                 f"outputs (least of 3): {1e6 * lsoda['cpu'] / lsoda['nfev']:.0f} us per "
                 "right-hand side, nearly all of it per-step overhead of the scipy wrapper "
                 "and the Python right-hand side")
    return md, lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, help="also write the table as markdown to this file")
    args = ap.parse_args(argv)
    fixed_cls = fixed_step(RadauIIA)
    METHODS.update({f"{m}-fixed": functools.partial(fixed_cls, **METHODS[m].keywords)
                    for m in ("radau", "radau13")})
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
        for m in ("radau", "radau13"):
            fixed_cls.da = da
            # rtol only sets the Newton tolerance here
            run(f"{m} fixed da={da:g}", f"{m}-fixed", {"rtol": 1e-10})
        run(f"paper-rk4 da={da:g}", "paper-rk4", {"da": da})
    for m in ("radau", "radau13"):
        for rtol in (1e-6, 1e-7, 1e-8, 1e-9):
            run(f"{m} rtol={rtol:g}", m, {"rtol": rtol})

    print(f"case 2, V = 12 m/s, N = {N}; errors against radau rtol=1e-12")
    print(f"{'run':28s} {'status':8s} {'strain':>9s} {'(impact':>9s} {'penetr.)':>9s} "
          f"{'force':>9s} {'steps':>6s} {'rhs':>6s} {'CPU [s]':>8s}")
    md = ["| run | status | strain | strain, impact stage | strain, penetration stage | "
          "force | steps | rhs | CPU [s] |", "|---" * 9 + "|"]
    for label, status, es, ei, ep, ef, steps, nfev, cpu in rows:
        print(f"{label:28s} {status:8s} {es:9.2e} {ei:9.2e} {ep:9.2e} {ef:9.2e} {steps:6d} "
              f"{nfev:6d} {cpu:8.3f}")
        md.append(f"| {label} | {status} | {es:.2e} | {ei:.2e} | {ep:.2e} | {ef:.2e} | "
                  f"{steps} | {nfev} | {cpu:.3f} |")
    orders = []
    for m in ("radau", "radau13"):
        runs = [r for r in rows if r[0].startswith(f"{m} fixed") and r[1] == "ok"]
        for (l0, _, e0, *_), (l1, _, e1, *_) in zip(runs, runs[1:], strict=False):
            orders.append(f"observed order of {m} on the strain, {l0.split()[-1]} -> "
                          f"{l1.split()[-1]}: {math.log2(e0 / e1):.2f}")
            print(orders[-1])
    res_md, res_lines = resolution(cone, N)
    cost_md, cost_lines = cost_split(cone, N)
    for line in res_md + res_lines + cost_md + cost_lines:
        print(line)
    if args.out:
        head = (f"# Radau IIA of order 5 and 13: observed order, case 2, V = 12 m/s, N = {N}\n\n"
                f"Generated by `python bench/radau_order.py --out {args.out}` on "
                f"{time.strftime('%Y-%m-%d %H:%M')} (Python {platform.python_version()}); do "
                "not edit by hand. Errors relative, against radau at rtol = 1e-12; CPU = "
                "time.process_time of the whole run with 601 output times. '... fixed' is "
                "the method with its error control switched off at a constant step da "
                "(radau: order 5, radau13: order 13, the default). Errors below ~1e-10 "
                "approach the reference's own error, so the last orders of radau13 are "
                "understated.\n\n")
        tail = ("\n\n## What bounds the step: resolution of the modes\n\n"
                "Error of one step of Radau IIA on a free oscillation y' = i omega y, "
                "theta = omega h (exact: |R(i theta) - e^(i theta)|; beyond theta ~ 2 stages "
                "the method damps the oscillation instead of following it):\n\n"
                + "\n".join(res_md) + "\n\n" + "\n".join(f"- {x}" for x in res_lines)
                + "\n\nThe gauge strain weighs the modes by their curvature: the gauge at "
                "0.95 R sees almost only modes 8-20. radau13's steps follow the modes with "
                "theta up to ~5 and damp the faster ones; the error left is the free "
                "vibration of the damped modes. For 1e-6 on the strain that takes ~50 steps, "
                "whatever the error norm: weighting the norm by lambda_n^2, and tighter or "
                "looser Newton tolerances, were measured to move along the same steps-error "
                "curve (2026-12-15).\n\n"
                "## Where the CPU of a radau13 run goes\n\n" + "\n".join(cost_md)
                + "\n\n" + "\n".join(f"- {x}" for x in cost_lines)
                + "\n\nradau13 needs about as many right-hand sides as LSODA and wins by "
                "evaluating them 7 at a time. In numpy, a step's fixed cost (stage tables, "
                "four 2N x 2N LU factorisations, Jacobian, end-point slope) was about that of "
                "its Newton iterations, nearly all of it per-call overhead on 20 x 20 and "
                "40 x 40 matrices: ~2.5x over LSODA at error 1e-6. The compiled kernel "
                "(radau_kernel.c, built on first use) runs the stage tables, the Newton "
                "iteration and the error estimate without the interpreter, and factorises "
                "s^2 a'^2 M + K / alpha (N x N) with a rank-one update instead of the "
                "2N x 2N matrices; what is left in Python is the step control. At N = 60 the "
                "stability bound of the explicit methods shrinks as lambda_N^-2 and the gap "
                "grows.\n")
        args.out.write_text(head + "\n".join(md) + "\n\n" +
                            "\n".join(f"- {o}" for o in orders) + tail)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
