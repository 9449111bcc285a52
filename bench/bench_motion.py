"""CPU of a free-drop run against a constant-speed run of the same case at the same error
(issue 13's speed goal: <= 1.5x at N = 20, error 1e-6).

    python bench/bench_motion.py [--repeats 15] [--quick] [--numpy]

For case 2 (V = 12 m/s) dropped with M = 1500 kg and case 1 (V = 8.28 m/s) with M = 5 kg
(g = 9.81), and the constant-speed entry of each case:
* a reference of the same motion: the order-5 "radau" at rtol 1e-12 (another method than
  the one measured, as bench/work_precision.py does; 1e-11 with --quick); its own error is
  estimated against radau13 at rtol 1e-12 and printed;
* a ladder of radau13 rtols, 4 a decade from 1e-5 (its max_rtol) to 1e-10; the error of a
  run is the largest of the force, deflection (w_max) and gauge-strain (xx_outer, 0.95 R)
  history errors relative to their peaks, the force's samples between the two t* left out
  and |dt*|/t* counted instead (model.analysis.fidelity.errors, metric "history"; the
  deflection's peak error of work_precision's "all" is printed too);
* "rtol at 1e-6": the loosest rtol of the ladder whose error and every tighter one's are
  <= 1e-6; its CPU is the best of --repeats runs (time.process_time of one whole run in this
  process, tables loaded beforehand: Solver, sampling 601 times to 3 T_sc, w_max and the
  gauge strain: bench/work_precision.py run_case), the free-drop and constant-speed runs
  interleaved so that both see the same load. The ratio is free drop / constant speed; the
  ratio of the medians and the log-log interpolated CPU at 1e-6 (work_precision's cost_at)
  are printed as well, and how noisy the repeats were (median / best).
* --numpy: also the free drop on the numpy backend at its rtol (the cost before the kernel
  ran the motions).

Ends with one line `SUMMARY {json}`.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")      # one BLAS thread: CPU time is one core

import argparse                                                       # noqa: E402
import json                                                           # noqa: E402
import math                                                           # noqa: E402
import statistics                                                     # noqa: E402
import sys                                                            # noqa: E402
from pathlib import Path                                              # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import model                                                          # noqa: E402
import work_precision as wp                                           # noqa: E402
from model.analysis import fidelity as fid                            # noqa: E402
from model.integrate import kernel                                    # noqa: E402

TARGET = wp.TARGET
GOAL = 1.5
N_MODES = 20
CASES = {"case2": (lambda: model.Cone.case2(12.0), 1500.0),
         "case1": (lambda: model.Cone.case1(), 5.0)}


def ladder(quick: bool) -> list:
    per = 2 if quick else 4
    return [float(10.0 ** -(5 + k / per)) for k in range(5 * per + 1)]


def _options(rtol, mass):
    opts = {"rtol": rtol}
    if mass is not None:
        opts["motion"] = model.FreeDrop(mass)
    return opts


def run(cone, method, rtol, mass):
    r = wp.run_case(cone, N_MODES, method, _options(rtol, mass))
    if r["status"] != "ok":
        raise RuntimeError(f"{method} rtol {rtol:g} mass {mass}: {r['status']} {r['message']}")
    return r


def error(r, ref) -> dict:
    e = fid.errors(r, ref, fid.OUTPUTS, "history")
    e["all"] = max(e.values())
    e["deflection_peak"] = fid.errors(r, ref, ("deflection",), "peak")["deflection"]
    return e


def loosest(points) -> int | None:
    """Index of the loosest ladder point (loose to tight) from which on every error is <=
    TARGET, None if the tightest is not."""
    k = None
    for i in range(len(points) - 1, -1, -1):
        if points[i]["err"]["all"] <= TARGET:
            k = i
        else:
            break
    return k


def best_of(jobs, repeats):
    """CPU of each job (cone, rtol, mass, numpy?) over `repeats` rounds, interleaved."""
    cpus = [[] for _ in jobs]
    for _ in range(repeats):
        for i, (cone, rtol, mass, numpy) in enumerate(jobs):
            saved = kernel.available
            if numpy:
                kernel.available = lambda: False
            try:
                cpus[i].append(run(cone, "radau13", rtol, mass)["cpu"])
            finally:
                kernel.available = saved
    return cpus


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=15,
                    help="timed runs per point at the chosen rtol (best of; default 15)")
    ap.add_argument("--quick", action="store_true", help="2 rtols a decade, reference 1e-11")
    ap.add_argument("--numpy", action="store_true",
                    help="also time the free drop on the numpy backend")
    args = ap.parse_args(argv)
    ref_rtol = 1e-11 if args.quick else 1e-12
    model.get_tables(N_MODES)
    print(f"kernel: {kernel.describe()}")
    summary = {"goal": GOAL, "target_error": TARGET, "N": N_MODES, "repeats": args.repeats,
               "reference": f"radau rtol {ref_rtol:g}", "cases": {}}
    for case, (make_cone, mass) in CASES.items():
        cone = make_cone()
        out = {"mass": mass}
        lines = {}
        for label, m in (("constant", None), ("free_drop", mass)):
            ref = run(cone, "radau", ref_rtol, m)
            check = run(cone, "radau13", 1e-12, m)
            ref_err = error(check, ref)["all"]
            pts = []
            for rtol in ladder(args.quick):
                r = run(cone, "radau13", rtol, m)
                pts.append({"rtol": rtol, "cpu": r["cpu"], "nsteps": r["nsteps"],
                            "nfev": r["nfev"], "err": error(r, ref)})
            lines[label] = pts
            k = loosest(pts)
            print(f"\n{case} {label}{'' if m is None else f' (M = {m:g} kg)'}: reference "
                  f"radau rtol {ref_rtol:g} ({ref['nsteps']} steps); radau13 at 1e-12 differs "
                  f"from it by {ref_err:.1e}")
            print("   rtol     steps   nfev  err(all)  force    deflect  strain   defl.peak"
                  "  cpu1[s]")
            for i, p in enumerate(pts):
                e = p["err"]
                mark = " <- loosest at 1e-6" if i == k else ""
                print(f"  {p['rtol']:8.2e} {p['nsteps']:5d} {p['nfev']:6d}  {e['all']:8.1e} "
                      f"{e['force']:8.1e} {e['deflection']:8.1e} {e['strain']:8.1e} "
                      f"{e['deflection_peak']:8.1e}   {p['cpu']:.4f}{mark}")
            if k is None:
                raise SystemExit(f"{case} {label}: the ladder never reaches {TARGET:g}")
            out[label] = {"rtol": pts[k]["rtol"], "nsteps": pts[k]["nsteps"],
                          "nfev": pts[k]["nfev"], "error": pts[k]["err"]["all"],
                          "reference_error": ref_err}
            out[label]["cpu_interp"] = wp.cost_at([(p["cpu"], p["err"]["all"]) for p in pts])
        jobs = [(cone, out["constant"]["rtol"], None, False),
                (cone, out["free_drop"]["rtol"], mass, False)]
        if args.numpy:
            jobs.append((cone, out["free_drop"]["rtol"], mass, True))
        cpus = best_of(jobs, args.repeats)
        for label, c in zip(("constant", "free_drop", "free_drop_numpy"), cpus, strict=False):
            d = out.setdefault(label, {})
            d.update(cpu_best=min(c), cpu_median=statistics.median(c),
                     noise=statistics.median(c) / min(c) - 1.0, cpu_max=max(c))
        c, f = out["constant"], out["free_drop"]
        out["ratio"] = f["cpu_best"] / c["cpu_best"]
        out["ratio_median"] = f["cpu_median"] / c["cpu_median"]
        out["ratio_interp"] = (f["cpu_interp"] / c["cpu_interp"]
                               if math.isfinite(f["cpu_interp"] + c["cpu_interp"]) else None)
        out["ratio_steps"] = f["nsteps"] / c["nsteps"]
        print(f"\n{case}: at error {TARGET:g}: constant speed rtol {c['rtol']:.2e} "
              f"({c['nsteps']} steps) best {c['cpu_best']:.4f} s (median {c['cpu_median']:.4f},"
              f" max {c['cpu_max']:.4f}); free drop rtol {f['rtol']:.2e} ({f['nsteps']} steps) "
              f"best {f['cpu_best']:.4f} s (median {f['cpu_median']:.4f}, max "
              f"{f['cpu_max']:.4f})")
        print(f"{case}: ratio free drop / constant speed = {out['ratio']:.2f} (best of "
              f"{args.repeats}), {out['ratio_median']:.2f} (medians), "
              + (f"{out['ratio_interp']:.2f} (interpolated at 1e-6)"
                 if out["ratio_interp"] is not None else "interpolation n/a")
              + f"; steps {out['ratio_steps']:.2f}; goal <= {GOAL}")
        if args.numpy:
            n = out["free_drop_numpy"]
            out["ratio_numpy"] = n["cpu_best"] / c["cpu_best"]
            print(f"{case}: free drop on the numpy backend: best {n['cpu_best']:.4f} s, "
                  f"{out['ratio_numpy']:.2f}x the compiled constant-speed run")
        print(f"{case}: noise of the repeats (median / best - 1): constant "
              f"{c['noise']:.0%}, free drop {f['noise']:.0%}")
        summary["cases"][case] = out
    summary["met"] = all(c["ratio"] <= GOAL for c in summary["cases"].values())
    print("SUMMARY " + json.dumps(summary, default=lambda x: None if x != x else x))
    return 0


if __name__ == "__main__":
    sys.exit(main())
