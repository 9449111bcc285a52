"""Speed against accuracy (issue 5): work-precision charts, cost growth, stability limits,
Wagner-breakdown and regime maps, the DAF of the cone, and the proof of the fidelity plan.

    python bench/work_precision.py [--quick] [--out DIR] [--workers 2] [--budget S]

Writes DIR/figures/*.png and DIR/performance.md (DIR defaults to docs/), prints the omissions
(failed runs: breakdown, exception, unstable, over the CPU budget), and ends with one line
`SUMMARY {json}`. Every number in performance.md is measured in the run that wrote it.
Runs are spread over a local process pool with model.sweep (one BLAS thread per worker).

Definitions
-----------
* CPU time: time.process_time of one whole run in its worker, tables loaded beforehand
  (integration plus sampling 601 output times to 3 T_sc and evaluating w_max and the gauge
  strain; sampling costs every method the same).
* Errors against a converged reference at the same N (radau at rtol 1e-12 for N <= 20 in the
  full mode, 1e-11 above; 1e-10 in --quick): "deflection" = relative error of the maximum
  deflection max_t max_x |w|; "strain" = max-norm error of the xx_outer strain history at the
  gauge x = 0.95 R relative to its peak; "force" = max-norm error of F(t) relative to its
  peak, samples between the two end-of-impact times t* left out and |dt*|/t* counted instead
  (model.analysis.fidelity.errors); "all" = the largest of the three.
* CPU at error 1e-6: the cheapest CPU on a method's work-precision line (log-log
  interpolation between neighbouring runs of its ladder, loose to tight) whose error is
  <= 1e-6; a method whose line never reaches 1e-6 has none ("not reached"). Ratios are
  CPU(other) / CPU(the default method, model.DEFAULT_METHOD = "radau13"). The references are
  computed with the order-5 "radau", a different method from the default.
* Failed runs are drawn as x at the top of the charts and listed under "Omissions".
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")      # one BLAS thread per worker: CPU time is one core

import argparse                                                       # noqa: E402
import json                                                           # noqa: E402
import math                                                           # noqa: E402
import pickle                                                         # noqa: E402
import platform                                                       # noqa: E402
import sys                                                            # noqa: E402
import tempfile                                                       # noqa: E402
import time                                                           # noqa: E402
import warnings                                                       # noqa: E402
from pathlib import Path                                              # noqa: E402

import numpy as np                                                    # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import model                                                          # noqa: E402
from model.analysis import fidelity as fid                                     # noqa: E402
from model.results import Result, default_times                      # noqa: E402
from model.analysis.sweep import sweep                                         # noqa: E402
from model.core.wetdry import REGIME_THRESHOLDS                            # noqa: E402

TARGET = 1e-6
SCIPY = ("RK45", "DOP853", "Radau", "BDF", "LSODA")
EXPLICIT = ("paper-rk4", "RK45", "DOP853")
DEFAULT = model.DEFAULT_METHOD
RADAU_FAMILY = ("radau13", "radau9", "radau")          # Radau IIA of order 13, 9, 5
METHOD_ORDER = RADAU_FAMILY + ("paper-rk4",) + SCIPY
COLORS = {"radau13": "k", "radau9": "tab:gray", "radau": "tab:brown", "paper-rk4": "tab:red",
          "RK45": "tab:blue", "DOP853": "tab:cyan", "Radau": "tab:green", "BDF": "tab:olive",
          "LSODA": "tab:purple"}
MEASURES = ("deflection", "strain", "force", "all")
UNSTABLE_ERROR = 0.5          # a finished run this far off is unstable, not merely inaccurate
CASE1_PLANE = dict(E=1.2e11, rho_s=2700.0, nu=0.3, rho=1000.0, R=0.128,
                   beta=math.radians(6.0))


def _decades(lo, hi, per=1):
    """10^-lo ... 10^-hi, `per` points a decade."""
    return [float(10.0 ** -k) for k in np.arange(lo, hi + 1e-9, 1.0 / per)]


CONFIG = {
    "full": dict(
        budget=20.0, repeats=2, ref_rtol=1e-12, ref_rtol_big=1e-11, ref_big_N=21,
        wp_panels=[("case2", 20), ("case2", 60), ("case1", 20), ("case1", 60)],
        radau=_decades(3, 10, 2), scipy=_decades(3, 10, 1), scipy_big=_decades(3, 10, 1),
        rk4_factors=(1.6, 1.3, 1.0, 0.8, 0.6, 0.4, 0.25, 0.15), rk4_extra=(1e-4,),
        growth_N=(5, 10, 20, 40, 60, 80, 100), growth_methods=METHOD_ORDER,
        growth_radau=_decades(6, 10, 2), growth_scipy=_decades(5, 9, 1),
        growth_rk4=(1.0, 0.7, 0.4, 0.2, 0.1), table_N=(5, 10, 20, 40, 60, 80, 100),
        stab_N=(5, 10, 20, 40, 60, 80, 100), stab_iter=6,
        map_h=np.geomspace(4e-4, 4e-3, 16), map_V=np.geomspace(1.0, 40.0, 16),
        daf_V_case2=np.geomspace(0.8, 40.0, 14), daf_V_case1=np.geomspace(0.6, 30.0, 14),
        daf_V_thick=np.geomspace(0.5, 40.0, 16),
        proof_beta=(4.0, 8.0, 12.0, 16.0), proof_hR=(0.004, 0.007, 0.012, 0.02),
        proof_ratio=(0.3, 0.6, 1.2, 2.5, 5.0)),
    "quick": dict(
        budget=5.0, repeats=1, ref_rtol=1e-10, ref_rtol_big=1e-10, ref_big_N=21,
        wp_panels=[("case2", 20), ("case2", 60), ("case1", 20)],
        radau=(1e-6, 1e-7, 1e-8, 1e-9), scipy=(1e-6, 1e-8),
        rk4_factors=(1.3, 0.8, 0.4), rk4_extra=(1e-4,),
        growth_N=(10, 20, 40, 60),
        growth_methods=("radau13", "radau", "paper-rk4", "DOP853", "LSODA"),
        growth_radau=(1e-8, 1e-9), growth_scipy=(1e-6, 1e-8), growth_rk4=(0.8, 0.4, 0.2),
        scipy_big=(1e-6,),
        table_N=(5, 10, 20, 40), stab_N=(10, 20, 40), stab_iter=3,
        map_h=np.geomspace(4e-4, 4e-3, 7), map_V=np.geomspace(1.0, 40.0, 7),
        daf_V_case2=np.geomspace(1.0, 30.0, 5), daf_V_case1=np.geomspace(0.8, 12.0, 4),
        daf_V_thick=np.geomspace(1.0, 40.0, 5),
        proof_beta=(5.0, 12.0), proof_hR=(0.005, 0.012), proof_ratio=(0.4, 1.2, 4.0)),
}


def cone_of(case: str) -> model.Cone:
    return model.Cone.case2(12.0) if case == "case2" else model.Cone.case1()


def rk4_law(cone: model.Cone, n_modes: int) -> float:
    """NOTES: the explicit stability limit 2 sqrt(2) (4/pi) sqrt(alpha) / lambda_N^2 in a."""
    lam = model.get_tables(n_modes, cone.nu).modes.lam[-1]
    return 2 * math.sqrt(2) * (4 / math.pi) * math.sqrt(cone.alpha) / lam**2


# ================================================================== running one case
class OverBudget(Exception):
    pass


def _guard(solver, budget, t0, record_steps=False):
    """Make the solver's stepper raise OverBudget past `budget` CPU seconds."""
    sizes = []
    if not hasattr(solver.stepper, "step"):             # closed-form models
        return sizes
    inner = solver.stepper.step

    def step():
        if budget is not None and time.process_time() - t0 > budget:
            raise OverBudget(f"over the CPU budget of {budget:g} s")
        s = inner()
        if record_steps:
            sizes.append((s.a0, s.a1 - s.a0))
        return s
    solver.stepper.step = step
    return sizes


def run_case(cone, n_modes, method="radau", options=None, model_name="shell", budget=None,
             t_eval=None, gauge=fid.GAUGE_X_REL, record_steps=False) -> dict:
    """One run: histories, CPU time and status ('ok', 'breakdown', 'failed', 'over budget')."""
    options = dict(options or {})
    t_eval = default_times(cone) if t_eval is None else t_eval
    model.get_tables(n_modes, cone.nu)                 # table load is not part of the CPU
    out = {"status": "ok", "message": "", "method": method, "n_modes": n_modes}
    t0 = time.process_time()
    try:
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            solver = model.Solver(cone, n_modes, method=method, model=model_name, **options)
            sizes = _guard(solver, budget, t0, record_steps)    # the budget, step by step
            snaps = solver.states(t_eval)
            res = Result(cone, solver, np.asarray(t_eval), snaps)
            summ = fid.summarize(res, gauge * cone.R)
        if not all(np.all(np.isfinite(summ[k])) for k in ("F", "w_max", "strain")):
            raise model.SolverError("non-finite output")
    except OverBudget as exc:
        out.update(status="over budget", message=str(exc), cpu=time.process_time() - t0)
        return out
    except model.WagnerBreakdown as exc:
        out.update(status="breakdown", message=str(exc).split(":")[0],
                   cpu=time.process_time() - t0)
        return out
    except (ArithmeticError, ValueError, np.linalg.LinAlgError) as exc:
        out.update(status="failed", message=f"{type(exc).__name__}: {str(exc)[:120]}",
                   cpu=time.process_time() - t0)
        return out
    out.update(summ, cpu=time.process_time() - t0, nsteps=solver.nsteps, nfev=solver.nfev)
    if record_steps:
        out["steps"] = sizes
    return out


def measure(run: dict, ref: dict) -> dict:
    """The four error measures of the charts (module docstring)."""
    e = fid.errors(run, ref, ("strain", "force"), "history")
    e["deflection"] = fid.errors(run, ref, ("deflection",), "peak")["deflection"]
    e["all"] = max(e.values())
    return e


# ======================================================================== jobs
def job(spec: dict):
    """Every unit of work of the sweep (module-level, picklable)."""
    kind = spec["kind"]
    if kind == "run":
        best = None
        for _ in range(spec.get("repeats", 1)):      # min CPU of the repeats (load noise)
            r = run_case(spec["cone"], spec["N"], spec["method"], spec["options"],
                         budget=spec.get("budget"))
            if best is None or (r["status"] == "ok" and r["cpu"] < best["cpu"]):
                best = r
            if r["status"] != "ok" or r["cpu"] > 5.0:
                break
        return best
    if kind == "ladder":
        return job_ladder(spec)
    if kind == "tables":
        return job_tables(spec["N"])
    if kind == "stability":
        return job_stability(spec)
    if kind == "loose":
        return job_loose(spec)
    if kind == "map":
        return job_map(spec)
    if kind == "daf":
        return job_daf(spec)
    if kind == "proof":
        return job_proof(spec)
    raise ValueError(kind)


def job_tables(n_modes: int) -> dict:
    """Cold build time of the tables for N modes (fresh cache dir, memory caches cleared)."""
    from model.core import tables as tab
    saved = os.environ.get("CONEFMU_CACHE_DIR")
    with tempfile.TemporaryDirectory(prefix="conefmu-wp-") as tmp:
        os.environ["CONEFMU_CACHE_DIR"] = tmp
        tab._tables.cache_clear()
        tab._hydro.cache_clear()
        t0, c0 = time.perf_counter(), time.process_time()
        model.get_tables(n_modes)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if saved is None:
        os.environ.pop("CONEFMU_CACHE_DIR", None)
    else:
        os.environ["CONEFMU_CACHE_DIR"] = saved
    tab._tables.cache_clear()
    tab._hydro.cache_clear()
    return {"N": n_modes, "wall": wall, "cpu": cpu}


def _stable(cone, n_modes, da, ref, t_eval, budget):
    r = run_case(cone, n_modes, "paper-rk4", {"da": da}, t_eval=t_eval, budget=budget)
    if r["status"] == "over budget":
        return None, r
    if r["status"] != "ok":
        return False, r
    err = fid.errors(r, ref, ("deflection",), "history")["deflection"]
    return bool(err < 1e-2), r


def job_stability(spec: dict) -> dict:
    """Largest stable fixed da of paper-rk4 at N (bisection in log da between a stable and
    an unstable step; 'unstable' = raises, non-finite, or w_max history off by >= 1 %)."""
    cone, n_modes, iters, budget = spec["cone"], spec["N"], spec["iters"], spec["budget"]
    t_eval = np.linspace(0.0, 1.2 * cone.T_sc, 61)        # the impact stage and a little more
    ref = run_case(cone, n_modes, "radau", {"rtol": 1e-9}, t_eval=t_eval)
    law = rk4_law(cone, n_modes)
    lo, hi = 0.5 * law, 2.0 * law
    log = []
    for _ in range(6):
        ok, r = _stable(cone, n_modes, lo, ref, t_eval, budget)
        log.append((lo, ok))
        if ok is None:
            return {"N": n_modes, "law": law, "da_max": math.nan, "status": "over budget",
                    "log": log}
        if ok:
            break
        hi, lo = lo, lo / 2
    for _ in range(6):
        ok, r = _stable(cone, n_modes, hi, ref, t_eval, budget)
        log.append((hi, ok))
        if ok is False:
            break
        lo, hi = hi, min(2 * hi, 0.1)
    for _ in range(iters):
        mid = math.sqrt(lo * hi)
        ok, r = _stable(cone, n_modes, mid, ref, t_eval, budget)
        log.append((mid, ok))
        if ok is None:
            break
        lo, hi = (mid, hi) if ok else (lo, mid)
    return {"N": n_modes, "law": law, "da_max": lo, "da_unstable": hi, "status": "ok",
            "log": log}


def job_loose(spec: dict) -> dict:
    """Median accepted step of an adaptive explicit method at a loose rtol over a in
    [0.3, 0.9]: where the step is set by stability, not accuracy."""
    cone, n_modes, method = spec["cone"], spec["N"], spec["method"]
    t_eval = np.linspace(0.0, 1.2 * cone.T_sc, 13)
    r = run_case(cone, n_modes, method, {"rtol": 1e-3}, t_eval=t_eval, budget=spec["budget"],
                 record_steps=True)
    if r["status"] != "ok":
        return {"N": n_modes, "method": method, "h": math.nan, "status": r["status"],
                "message": r["message"]}
    steps = [h for a0, h in r["steps"] if 0.3 <= a0 <= 0.9]
    return {"N": n_modes, "method": method, "h": float(np.median(steps)) if steps else math.nan,
            "status": "ok"}


def job_map(spec: dict) -> list:
    """Wagner breakdown over V at one thickness h for the shell or the plate."""
    out = []
    for V in spec["V"]:
        cone = model.Cone(h=float(spec["h"]), V=float(V), **CASE1_PLANE)
        est = fid.estimate(cone, 20, delta=0.0 if spec["model"] == "plate" else None)
        row = {"h": float(spec["h"]), "V": float(V), "model": spec["model"],
               "pred_den": float(est["den"].min()), "pred_num": float(est["num"].min())}
        t0 = time.process_time()
        try:
            with np.errstate(all="ignore"):
                s = model.Solver(cone, 20, rtol=1e-6, model=spec["model"])
                s.advance_to(2.0 * cone.T_sc)
            row.update(status="ok", a=1.0)
        except model.WagnerBreakdown as exc:
            row.update(status="breakdown", a=float(exc.a))
        except ArithmeticError as exc:
            row.update(status="failed", a=math.nan, message=str(exc)[:100])
        row["cpu"] = time.process_time() - t0
        out.append(row)
    return out


def job_daf(spec: dict) -> dict:
    cone = spec["cone"]
    row = {"family": spec["family"], "V": cone.V, "ratio": model.time_ratio(cone)}
    try:
        with np.errstate(all="ignore"):
            d = model.dynamic_amplification(cone, n_modes=20, rtol=1e-7)
        row.update(status="ok", deflection=d["deflection"], strain=d["strain"])
    except model.WagnerBreakdown as exc:
        row.update(status="breakdown", message=str(exc).split(":")[0])
    except ArithmeticError as exc:
        row.update(status="failed", message=str(exc)[:100])
    return row


PROOF_CONFIGS = (("all outputs, history, tol 0.05", fid.OUTPUTS, 0.05, "history"),
                 ("all outputs, peak, tol 0.05", fid.OUTPUTS, 0.05, "peak"),
                 ("deflection+strain, peak, tol 0.1", ("deflection", "strain"), 0.1, "peak"),
                 ("force, peak, tol 0.05", ("force",), 0.05, "peak"),
                 ("all outputs, history, tol 1e-4", fid.OUTPUTS, 1e-4, "history"))


def job_proof(spec: dict) -> dict:
    """One scene of the fidelity proof: the reference (shell, N=20, rtol 1e-9), the default
    run (shell, N=20, rtol 1e-8) for the CPU comparison, and each plan and its run."""
    cone = spec["cone"]
    ref = run_case(cone, 20, fid.REFERENCE_METHOD, {"rtol": fid.REFERENCE_RTOL})
    out = {"cone": cone, "ratio": model.time_ratio(cone), "ref_status": ref["status"],
           "ref_cpu": ref["cpu"], "ref_message": ref["message"]}
    if ref["status"] != "ok":
        return out
    default = run_case(cone, 20, DEFAULT, {"rtol": 1e-8})
    out["default_cpu"] = default["cpu"]
    out["plans"] = []
    for name, outputs, tol, metric in PROOF_CONFIGS:
        t0 = time.process_time()
        p = fid.plan(cone, outputs=outputs, rtol=tol, metric=metric)
        plan_cpu = time.process_time() - t0
        opts = p.simulate_options()
        r = run_case(cone, opts.pop("n_modes"), opts.pop("method", "radau"),
                     {"rtol": opts["rtol"]} if "rtol" in opts else {},
                     model_name=opts.pop("model"))
        row = {"config": name, "model": p.model, "method": p.method, "n_modes": p.n_modes,
               "rtol": p.solver_rtol,
               "predicted": p.predicted_error, "tol": tol, "plan_cpu": plan_cpu,
               "run_cpu": r["cpu"], "status": r["status"], "predicted_cost": p.predicted_cost}
        if r["status"] == "ok":
            e = fid.errors(r, ref, outputs, metric)
            row["measured"] = max(e.values())
            row["errors"] = e
        else:
            row["measured"] = math.inf
        out["plans"].append(row)
    return out


# ================================================================== building the jobs
def wp_jobs(cfg, cone, case, n_modes, budget, section="wp"):
    jobs = [{"kind": "run", "section": section, "case": case, "cone": cone, "N": n_modes,
             "method": "radau", "options": {"rtol": cfg["ref_rtol"] if n_modes < cfg["ref_big_N"]
                                            else cfg["ref_rtol_big"]},
             "ref": True, "budget": None}]
    radau = cfg["radau"] if section == "wp" else cfg["growth_radau"]
    scipy = cfg["scipy"] if section == "wp" else cfg["growth_scipy"]
    if section == "wp" and n_modes > 40:
        scipy = cfg["scipy_big"]
    factors = cfg["rk4_factors"] if section == "wp" else cfg["growth_rk4"]
    methods = METHOD_ORDER if section == "wp" else cfg["growth_methods"]
    law = rk4_law(cone, n_modes)
    for m in methods:
        if m in RADAU_FAMILY:
            # radau13 runs an rtol looser than its max_rtol at max_rtol: no duplicate runs
            settings = [{"rtol": r} for r in sorted(radau, reverse=True)
                        if r <= model.integrate.max_rtol(m)]
        elif m == "paper-rk4":
            das = sorted({min(0.1, f * law) for f in factors} |
                         (set(cfg["rk4_extra"]) if (section == "wp" and n_modes == 20
                                                    and case == "case2") else set()),
                         reverse=True)
            settings = [{"da": d} for d in das]
        else:
            settings = [{"rtol": r} for r in sorted(scipy, reverse=True)]
        jobs.append({"kind": "ladder", "section": section, "case": case, "cone": cone,
                     "N": n_modes, "method": m, "settings": settings, "budget": budget,
                     "repeats": cfg["repeats"]})
    return jobs


def job_ladder(spec: dict) -> list:
    """A method's ladder, cheapest setting first; once a run is over the CPU budget the
    tighter settings are not run (they would be too) and are reported as skipped."""
    out = []
    for k, options in enumerate(spec["settings"]):
        r = job({**spec, "kind": "run", "options": options})
        out.append(r)
        if r["status"] == "over budget":
            for _ in spec["settings"][k + 1:]:
                out.append({"status": "skipped", "cpu": math.nan, "method": spec["method"],
                            "n_modes": spec["N"], "message": "not run: a cheaper setting "
                            "of this ladder was already over the CPU budget"})
            break
    return out


def flatten(jobs, results):
    """Ladder jobs expanded into one (spec, result) per run."""
    fj, fr = [], []
    for spec, res in zip(jobs, results, strict=False):
        if spec["kind"] == "ladder":
            for options, r in zip(spec["settings"], res, strict=False):
                fj.append({**spec, "kind": "run", "options": options})
                fr.append(r)
        else:
            fj.append(spec)
            fr.append(res)
    return fj, fr


def build_jobs(cfg, budget):
    jobs = []
    for case, n in cfg["wp_panels"]:
        jobs += wp_jobs(cfg, cone_of(case), case, n, budget)
    wp_keys = {(c, n) for c, n in cfg["wp_panels"]}
    for n in cfg["growth_N"]:
        if ("case2", n) in wp_keys:
            continue                       # the work-precision panel already has it
        jobs += wp_jobs(cfg, cone_of("case2"), "case2", n, budget, section="growth")
    for n in cfg["table_N"]:
        jobs.append({"kind": "tables", "N": n})
    c2 = cone_of("case2")
    for n in cfg["stab_N"]:
        jobs.append({"kind": "stability", "cone": c2, "N": n, "iters": cfg["stab_iter"],
                     "budget": budget})
        for m in ("RK45", "DOP853"):
            jobs.append({"kind": "loose", "cone": c2, "N": n, "method": m, "budget": budget})
    for m in ("shell", "plate"):
        for h in cfg["map_h"]:
            jobs.append({"kind": "map", "model": m, "h": float(h), "V": list(cfg["map_V"])})
    for V in cfg["daf_V_case2"]:
        jobs.append({"kind": "daf", "family": "case 2 (steel, R=1 m, beta=10 deg)",
                     "cone": model.Cone.case2(float(V))})
    for V in cfg["daf_V_case1"]:
        jobs.append({"kind": "daf", "family": "case 1 (aluminium, R=0.128 m, beta=6 deg)",
                     "cone": model.Cone.case1(V=float(V))})
    for V in cfg["daf_V_thick"]:            # reaches the impulsive regime without breakdown
        jobs.append({"kind": "daf", "family": "aluminium, R=0.128 m, h=2.5 mm, beta=3 deg",
                     "cone": model.Cone.case1(V=float(V), h=2.5e-3,
                                              beta=math.radians(3.0))})
    for cone in proof_scenes(cfg):
        jobs.append({"kind": "proof", "cone": cone})
    return jobs


def proof_scenes(cfg) -> list:
    """Steel, R = 1 m; beta x h/R x target T_im/T_1^(w) (V = V0 r0 / r: the ratio is
    inversely proportional to V)."""
    out = []
    for beta in cfg["proof_beta"]:
        for hR in cfg["proof_hR"]:
            base = model.Cone(h=hR, beta=math.radians(beta), V=1.0, R=1.0)
            r1 = model.time_ratio(base)
            for r in cfg["proof_ratio"]:
                out.append(base.replace(V=float(r1 / r)))
    return out


def _cost_hint(spec) -> float:
    k = spec["kind"]
    if k == "run":
        if spec.get("ref"):
            return 30.0 * (spec["N"] / 20) ** 1.5
        if spec["method"] == "paper-rk4":
            return 2.5e-4 / spec["options"]["da"] * (1 + spec["N"] / 40)
        return (spec["N"] / 20) ** 1.5 * (3 if spec["method"] in SCIPY else 1)
    if k == "ladder":
        return sum(_cost_hint({**spec, "kind": "run", "options": o}) for o in spec["settings"])
    return {"tables": 2.0, "stability": 20.0, "loose": 3.0, "map": 2.0, "daf": 1.0,
            "proof": 4.0}[k]


# ======================================================================== analysis
def cost_at(points, target=TARGET):
    """Cheapest CPU with error <= target on a line of (cpu, error) points in ladder order
    (loose to tight): a run within target, or the log-log interpolation between two
    neighbouring runs of the ladder on either side of it (module docstring)."""
    pts = [(c, e) for c, e in points if np.isfinite(e) and e > 0 and c > 0]   # ladder order
    best = math.inf
    for c, e in pts:
        if e <= target:
            best = min(best, c)
    for (c1, e1), (c2, e2) in zip(pts, pts[1:], strict=False):
        if (e1 - target) * (e2 - target) < 0:
            x = (math.log(target) - math.log(e1)) / (math.log(e2) - math.log(e1))
            best = min(best, math.exp(math.log(c1) + x * (math.log(c2) - math.log(c1))))
    return best


def setting_label(run):
    o = run["options"]
    return f"da={o['da']:.3g}" if "da" in o else f"rtol={o['rtol']:.0e}"


def analyse_lines(jobs, results, section_filter=None):
    """{(case, N): {"ref": run, "lines": {method: [(cpu, errors, spec, run)]}}}."""
    panels = {}
    for spec, res in zip(jobs, results, strict=False):
        if spec["kind"] != "run" or (section_filter and spec["section"] not in section_filter):
            continue
        p = panels.setdefault((spec["case"], spec["N"]), {"ref": None, "lines": {}})
        if spec.get("ref"):
            p["ref"] = (spec, res)
        else:
            p["lines"].setdefault(spec["method"], []).append((spec, res))
    out = {}
    omissions = []
    for key, p in panels.items():
        spec_ref, ref = p["ref"]
        lines = {}
        for m, runs in p["lines"].items():
            pts = []
            for spec, r in runs:
                rec = {"setting": setting_label(spec), "cpu": r["cpu"], "status": r["status"],
                       "message": r["message"], "nsteps": r.get("nsteps", ""),
                       "nfev": r.get("nfev", "")}
                if ref["status"] == "ok" and r["status"] == "ok":
                    e = measure(r, ref)
                    rec["errors"] = e
                    if e["all"] >= UNSTABLE_ERROR:
                        rec["status"] = "unstable"
                        rec["message"] = f"finished but error {e['all']:.2g} >= " \
                                         f"{UNSTABLE_ERROR} (unstable step)"
                if rec["status"] != "ok":
                    omissions.append({"section": spec["section"], "case": key[0], "N": key[1],
                                      "method": m, "setting": rec["setting"],
                                      "status": rec["status"], "cpu": r["cpu"],
                                      "message": rec["message"]})
                pts.append(rec)
            lines[m] = pts
        out[key] = {"ref": ref, "ref_setting": setting_label(spec_ref), "lines": lines}
        if ref["status"] != "ok":
            omissions.append({"section": "reference", "case": key[0], "N": key[1],
                              "method": "radau", "setting": setting_label(spec_ref),
                              "status": ref["status"], "cpu": ref["cpu"],
                              "message": ref["message"]})
    return out, omissions


def crossings(panel, measure_name="all"):
    res = {}
    for m, pts in panel["lines"].items():
        res[m] = cost_at([(p["cpu"], p["errors"][measure_name]) for p in pts
                          if p["status"] == "ok"])
    return res


def _ratio(x, y):
    if not (np.isfinite(x) and np.isfinite(y)) or y <= 0:
        return None
    return float(x / y)


# ========================================================================= figures
def fig_wp(panel, key, path):
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(2, 2, figsize=(11, 8.5), sharex=True)
    case, n = key
    titles = {"deflection": "maximum deflection", "strain": "gauge strain history (0.95 R)",
              "force": "force history", "all": "all three (largest)"}
    cpus = [p["cpu"] for pts in panel["lines"].values() for p in pts
            if np.isfinite(p["cpu"]) and p["cpu"] > 0]
    for ax, meas in zip(axes.ravel(), MEASURES, strict=False):
        top = 3.0
        for m in METHOD_ORDER:
            pts = panel["lines"].get(m)
            if not pts:
                continue
            good = [(p["cpu"], p["errors"][meas]) for p in pts if p["status"] == "ok"]
            bad = [p["cpu"] for p in pts if p["status"] != "ok" and np.isfinite(p["cpu"])]
            if good:
                c, e = zip(*good, strict=False)
                ax.loglog(c, np.maximum(e, 1e-16), "o-", color=COLORS[m], ms=4, lw=1.2,
                          label=m)
            if bad:
                ax.loglog(bad, [top] * len(bad), "x", color=COLORS[m], ms=9, mew=2,
                          label=None if good else m)
        ax.axhline(TARGET, color="0.5", ls="--", lw=0.8)
        ax.set_title(titles[meas], fontsize=10)
        ax.set_ylim(1e-13, 10)
        ax.grid(True, which="major", alpha=0.3)
        if meas in ("force", "all"):
            ax.set_xlabel("CPU time per run [s]")
        if meas in ("deflection", "force"):
            ax.set_ylabel("relative error")
    if cpus:
        axes[0, 0].set_xlim(min(cpus) / 1.5, max(cpus) * 1.5)
    axes[0, 0].legend(fontsize=8, loc="lower left")
    label = "case 2, V = 12 m/s" if case == "case2" else "case 1 (V = 8.28 m/s)"
    fig.suptitle(f"Work-precision, {label}, N = {n} (x at the top: failed runs; dashed: 1e-6)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_growth(growth, tables, path):
    import matplotlib.pyplot as plt
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.5))
    for m in METHOD_ORDER:
        pts = sorted((n, c) for (n, mm), c in growth.items() if mm == m and np.isfinite(c))
        if pts:
            ns, cs = zip(*pts, strict=False)
            ax.loglog(ns, cs, "o-", color=COLORS[m], label=m)
        miss = [n for (n, mm), c in growth.items() if mm == m and not np.isfinite(c)]
        if miss:
            ax.loglog(miss, [ax.get_ylim()[1] if pts else 10.0] * len(miss), "x",
                      color=COLORS[m], ms=9, mew=2)
    ax.set_xlabel("N (modes)")
    ax.set_ylabel("CPU time at error 1e-6 (all three measures) [s]")
    ax.set_title("Cost growth, case 2, V = 12 m/s (x: 1e-6 not reached)", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ns = [t["N"] for t in tables]
    bx.loglog(ns, [t["wall"] for t in tables], "o-", label="wall")
    bx.loglog(ns, [t["cpu"] for t in tables], "s--", label="CPU")
    bx.set_xlabel("N (modes)")
    bx.set_ylabel("cold table build [s]")
    bx.set_title("Table build time (empty cache)", fontsize=10)
    bx.grid(True, which="both", alpha=0.3)
    bx.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_stability(stab, loose, path):
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.5, 4.8))
    s = sorted(stab, key=lambda r: r["N"])
    ns = [r["N"] for r in s]
    ax.loglog(ns, [r["da_max"] for r in s], "o-", color="tab:red",
              label="paper-rk4: largest stable da (measured)")
    ax.loglog(ns, [r["law"] for r in s], "k--",
              label=r"NOTES: $2\sqrt{2}(4/\pi)\sqrt{\alpha}/\lambda_N^2$")
    for m, mk in (("RK45", "s"), ("DOP853", "^")):
        pts = sorted((r["N"], r["h"]) for r in loose if r["method"] == m and np.isfinite(r["h"]))
        if pts:
            a, b = zip(*pts, strict=False)
            ax.loglog(a, b, mk + ":", color=COLORS[m], label=f"{m}: median step at rtol 1e-3")
    ax.set_xlabel("N (modes)")
    ax.set_ylabel("step in a")
    ax.set_title("Explicit stability limit, case 2, V = 12 m/s", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _grid(rows, hs, Vs, key):
    Z = np.full((len(hs), len(Vs)), np.nan)
    for r in rows:
        i = int(np.argmin(np.abs(np.log(hs) - math.log(r["h"]))))
        j = int(np.argmin(np.abs(np.log(Vs) - math.log(r["V"]))))
        Z[i, j] = key(r)
    return Z


def regime_grid(hs_fine, Vs_fine):
    """T_im / T_1^(w) over (h, V): one eigenproblem per h (the ratio is proportional to 1/V)."""
    Z = np.empty((len(hs_fine), len(Vs_fine)))
    for i, h in enumerate(hs_fine):
        r1 = model.time_ratio(model.Cone(h=float(h), V=1.0, **CASE1_PLANE))
        Z[i] = r1 / Vs_fine
    return Z


def fig_maps(rows, hs, Vs, path_break, path_regime):
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    hs_f = np.geomspace(hs[0], hs[-1], 60)
    Vs_f = np.geomspace(Vs[0], Vs[-1], 80)
    ratio = regime_grid(hs_f, Vs_f)
    case1 = model.Cone.case1()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8), sharey=True)
    code = {"ok": 0, "breakdown": 1, "failed": 2}
    cmap = ListedColormap(["#cfe8cf", "#f4a6a6", "#b0b0b0"])
    for ax, m in zip(axes, ("shell", "plate"), strict=False):
        sub = [r for r in rows if r["model"] == m]
        Z = _grid(sub, hs, Vs, lambda r: code[r["status"]])
        ax.pcolormesh(Vs, hs * 1e3, Z, cmap=cmap, vmin=0, vmax=2, shading="nearest")
        P = _grid(sub, hs, Vs, lambda r: r["pred_den"])
        ax.contour(Vs, hs * 1e3, P, levels=[0.0], colors="k", linestyles="--", linewidths=1)
        cs = ax.contour(Vs_f, hs_f * 1e3, ratio, levels=list(REGIME_THRESHOLDS),
                        colors="tab:blue", linewidths=0.8)
        ax.clabel(cs, fmt=lambda v: f"T_im/T1w={v:g}", fontsize=7)
        ax.plot(case1.V, case1.h * 1e3, "k*", ms=13, label="paper case 1")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("V [m/s]")
        ax.set_title(f"{m}: green ok, red WagnerBreakdown, grey other failure\n"
                     "dashed: DLD estimate of the boundary (min denominator = 0)", fontsize=9)
        ax.legend(fontsize=8, loc="lower left")
    axes[0].set_ylabel("h [mm]")
    fig.suptitle("Wagner condition over (h, V): aluminium (E=120 GPa, 2700 kg/m3), "
                 "R = 0.128 m, beta = 6 deg, N = 20")
    fig.tight_layout()
    fig.savefig(path_break, dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6.8, 5))
    pc = ax.pcolormesh(Vs_f, hs_f * 1e3, ratio, shading="nearest", cmap="viridis",
                       norm=__import__("matplotlib.colors", fromlist=["LogNorm"]).LogNorm())
    fig.colorbar(pc, ax=ax, label="T_im / T_1^(w)")
    cs = ax.contour(Vs_f, hs_f * 1e3, ratio, levels=list(REGIME_THRESHOLDS), colors="w")
    ax.clabel(cs, fmt=lambda v: f"{v:g}", fontsize=8)
    sub = [r for r in rows if r["model"] == "shell"]
    Z = _grid(sub, hs, Vs, lambda r: 1.0 if r["status"] != "ok" else 0.0)
    if np.nanmax(Z) > 0:
        ax.contour(Vs, hs * 1e3, Z, levels=[0.5], colors="r", linewidths=1.5)
    ax.plot(case1.V, case1.h * 1e3, "r*", ms=13, label="paper case 1 (0.558)")
    ax.text(0.03, 0.95, "quasi-static (>2)", transform=ax.transAxes, color="w", fontsize=9,
            va="top")
    ax.text(0.6, 0.05, "impulsive (<1)", transform=ax.transAxes, color="w", fontsize=9)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("V [m/s]")
    ax.set_ylabel("h [mm]")
    ax.set_title("Regime map (white: thresholds 1 and 2; red: shell breakdown edge)",
                 fontsize=9)
    ax.legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    fig.savefig(path_regime, dpi=110)
    plt.close(fig)


def fig_daf(rows, path):
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4.8))
    lo, hi = REGIME_THRESHOLDS
    ax.axvspan(0.03, lo, color="tab:orange", alpha=0.12)
    ax.axvspan(lo, hi, color="tab:red", alpha=0.10)
    ax.axvspan(hi, 100, color="tab:green", alpha=0.10)
    for fam, mk in zip(sorted({r["family"] for r in rows}), ("o", "s", "^", "D"), strict=False):
        ok = sorted((r["ratio"], r["deflection"], r["strain"]) for r in rows
                    if r["family"] == fam and r["status"] == "ok")
        if ok:
            x, d, s = zip(*ok, strict=False)
            ax.semilogx(x, d, mk + "-", color="k", label=f"deflection, {fam}")
            ax.semilogx(x, s, mk + "--", color="tab:blue", mfc="none",
                        label=f"gauge strain, {fam}")
        bad = [r["ratio"] for r in rows if r["family"] == fam and r["status"] != "ok"]
        if bad:
            ax.semilogx(bad, [0.05] * len(bad), "x", color="r", ms=9, mew=2)
    ax.axhline(1.0, color="0.4", lw=0.8)
    rs = [r["ratio"] for r in rows]
    ax.set_xlim(min(rs) / 1.3, max(rs) * 1.3)
    ax.set_ylim(0, None)
    ax.text(0.02, 0.97, "impulsive", transform=ax.transAxes, va="top", fontsize=9)
    ax.text(0.45, 0.97, "dynamic", transform=ax.transAxes, va="top", fontsize=9)
    ax.text(0.8, 0.97, "quasi-static", transform=ax.transAxes, va="top", fontsize=9)
    ax.set_xlabel("T_im / T_1^(w)")
    ax.set_ylabel("DAF = max elastic / max quasi-static")
    ax.set_title("Dynamic amplification of the cone (x: Wagner breakdown)", fontsize=10)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_fidelity(proof, path):
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(PROOF_CONFIGS), figsize=(4.2 * len(PROOF_CONFIGS), 4.2))
    markers = {"rigid": ("v", "tab:red"), "quasistatic": ("s", "tab:green"),
               "plate": ("D", "tab:purple"), "shell": ("o", "tab:blue")}
    for ax, (name, _, tol, _) in zip(np.atleast_1d(axes), PROOF_CONFIGS, strict=False):
        for m, (mk, color) in markers.items():
            pts = [(s["ratio"], p["measured"]) for s in proof if s["ref_status"] == "ok"
                   for p in s["plans"] if p["config"] == name and p["model"] == m]
            if pts:
                x, y = zip(*pts, strict=False)
                ax.loglog(x, np.clip(y, 1e-8, 10), mk, ms=5, mfc="none", color=color,
                          label=f"{m} ({len(pts)})")
        ax.xaxis.set_minor_formatter(__import__("matplotlib.ticker",
                                                fromlist=["NullFormatter"]).NullFormatter())
        ax.axhline(tol, color="r", lw=1)
        for t in REGIME_THRESHOLDS:
            ax.axvline(t, color="0.6", lw=0.6, ls=":")
        ax.set_xlabel("T_im / T_1^(w)")
        ax.set_title(name, fontsize=9)
        ax.grid(True, which="major", alpha=0.3)
        ax.legend(fontsize=7)
    np.atleast_1d(axes)[0].set_ylabel("measured error vs full shell")
    fig.suptitle("Fidelity plan: measured error of the planned model (red: tolerance)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ========================================================================= report
def _fmt(x, digits=3):
    if x is None:
        return "n/a"
    if isinstance(x, float) and not np.isfinite(x):
        return "not reached"
    return f"{x:.{digits}g}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small ladders (< 3 min)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs",
                    help="folder for figures/ and performance.md (default docs/)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--budget", type=float, help="CPU budget per run [s] (20 full, 5 quick)")
    ap.add_argument("--raw", type=Path, help="pickle of the raw results: loaded if it exists "
                    "(figures and report only), else written after the runs")
    args = ap.parse_args(argv)
    mode = "quick" if args.quick else "full"
    cfg = CONFIG[mode]
    budget = args.budget or cfg["budget"]
    figdir = args.out / "figures"
    figdir.mkdir(parents=True, exist_ok=True)
    wall0 = time.perf_counter()

    for n in sorted({n for _, n in cfg["wp_panels"]} | set(cfg["growth_N"]) | set(cfg["stab_N"])
                    | set(fid.N_LADDER[:7]) | {20}):
        model.get_tables(n)                         # build or load once, before the pool forks
    jobs = build_jobs(cfg, budget)
    from_raw = bool(args.raw and args.raw.exists())
    if from_raw:
        saved = pickle.loads(args.raw.read_bytes())
        results, run_wall = saved["results"], saved["wall"]
    else:
        order = sorted(range(len(jobs)), key=lambda i: -_cost_hint(jobs[i]))
        done = sweep([jobs[i] for i in order], run=job, max_workers=args.workers,
                     label=f"work_precision --{mode}")
        results = [None] * len(jobs)
        for k, i in enumerate(order):
            results[i] = done[k]
        run_wall = time.perf_counter() - wall0
        if args.raw:
            args.raw.write_bytes(pickle.dumps({"results": results, "wall": run_wall}))
    jobs, results = flatten(jobs, results)
    cpu_total = sum(r.get("cpu", 0.0) for r in results
                    if isinstance(r, dict) and np.isfinite(r.get("cpu", 0.0)))

    # ---------------------------------------------------------------- work precision
    panels, omissions = analyse_lines(jobs, results)
    wp = {k: v for k, v in panels.items() if k in {tuple(p) for p in cfg["wp_panels"]}}
    figs = []
    for key, panel in sorted(wp.items()):
        name = f"wp_{key[0]}_N{key[1]}.png"
        fig_wp(panel, key, figdir / name)
        figs.append(name)
    cross = {key: {meas: crossings(panel, meas) for meas in MEASURES}
             for key, panel in panels.items() if panel["ref"]["status"] == "ok"}

    def ratio_vs(key, meas, others):
        c = cross.get(key, {}).get(meas, {})
        best = min((c.get(m, math.inf) for m in others), default=math.inf)
        return _ratio(best, c.get(DEFAULT, math.inf))

    rk4_1e4 = None
    p20 = panels.get(("case2", 20))
    if p20:
        for rec in p20["lines"].get("paper-rk4", []):
            if rec["setting"] == "da=0.0001" and rec["status"] == "ok":
                rk4_1e4 = rec["cpu"]
    default_1e6 = cross.get(("case2", 20), {}).get("all", {}).get(DEFAULT, math.inf)
    # The issue's wording: "at error 1e-6, N=20: default method >= 30x faster than paper-rk4
    # at da=1e-4", the paper's own setting; the ratio of both at error 1e-6 is kept beside it.
    summary = {
        "n20_vs_paper_rk4": _ratio(rk4_1e4 or math.inf, default_1e6),
        "n20_vs_best_solve_ivp": ratio_vs(("case2", 20), "all", SCIPY),
        "n60_vs_best_explicit": ratio_vs(("case2", 60), "all", EXPLICIT),
    }
    extra = {
        "n20_lead_over_explicit": ratio_vs(("case2", 20), "all", EXPLICIT),
        "n20_vs_paper_rk4_at_1e-6": ratio_vs(("case2", 20), "all", ["paper-rk4"]),
        "n20_vs_paper_rk4_deflection": ratio_vs(("case2", 20), "deflection", ["paper-rk4"]),
        "n20_vs_paper_rk4_da1e-4_deflection": _ratio(
            rk4_1e4 or math.inf,
            cross.get(("case2", 20), {}).get("deflection", {}).get(DEFAULT, math.inf)),
        "n20_vs_best_solve_ivp_deflection": ratio_vs(("case2", 20), "deflection", SCIPY),
        "n60_vs_best_explicit_deflection": ratio_vs(("case2", 60), "deflection", EXPLICIT),
        "case1_n20_vs_paper_rk4": ratio_vs(("case1", 20), "all", ["paper-rk4"]),
        "case1_n20_vs_best_solve_ivp": ratio_vs(("case1", 20), "all", SCIPY),
        "n20_vs_radau5": ratio_vs(("case2", 20), "all", ["radau"]),
        "n60_vs_radau5": ratio_vs(("case2", 60), "all", ["radau"]),
    }

    # ------------------------------------------------------------------ cost growth
    growth = {}
    for n in cfg["growth_N"]:
        c = cross.get(("case2", n), {}).get("all", {})
        for m in cfg["growth_methods"]:
            growth[(n, m)] = c.get(m, math.inf)
    tables = sorted((r for s, r in zip(jobs, results, strict=False) if s["kind"] == "tables"),
                    key=lambda r: r["N"])
    fig_growth(growth, tables, figdir / "cost_growth.png")
    figs.append("cost_growth.png")

    # ------------------------------------------------------------------- stability
    stab = [r for s, r in zip(jobs, results, strict=False) if s["kind"] == "stability"]
    loose = [r for s, r in zip(jobs, results, strict=False) if s["kind"] == "loose"]
    for r in stab:
        if r["status"] != "ok":
            omissions.append({"section": "stability", "case": "case2", "N": r["N"],
                              "method": "paper-rk4", "setting": "bisection",
                              "status": r["status"], "cpu": math.nan, "message": ""})
    for r in loose:
        if r["status"] != "ok":
            omissions.append({"section": "stability", "case": "case2", "N": r["N"],
                              "method": r["method"], "setting": "rtol=1e-3",
                              "status": r["status"], "cpu": math.nan,
                              "message": r.get("message", "")})
    fig_stability([r for r in stab if np.isfinite(r["da_max"])], loose,
                  figdir / "stability_step.png")
    figs.append("stability_step.png")
    map_rows = [row for s, r in zip(jobs, results, strict=False) if s["kind"] == "map" for row in r]
    fig_maps(map_rows, np.asarray(cfg["map_h"]), np.asarray(cfg["map_V"]),
             figdir / "breakdown_map.png", figdir / "regime_map.png")
    figs += ["breakdown_map.png", "regime_map.png"]
    daf = [r for s, r in zip(jobs, results, strict=False) if s["kind"] == "daf"]
    for r in daf:
        if r["status"] != "ok":
            omissions.append({"section": "DAF", "case": r["family"], "N": 20,
                              "method": "radau", "setting": f"V={r['V']:.3g}",
                              "status": r["status"], "cpu": math.nan,
                              "message": r.get("message", "")})
    fig_daf(daf, figdir / "daf.png")
    figs.append("daf.png")

    # ----------------------------------------------------------------- fidelity proof
    proof = [r for s, r in zip(jobs, results, strict=False) if s["kind"] == "proof"]
    fig_fidelity(proof, figdir / "fidelity.png")
    figs.append("fidelity.png")
    proof_ok = [s for s in proof if s["ref_status"] == "ok"]
    proof_stats = {}
    for name, *_ in PROOF_CONFIGS:
        rows = [p for s in proof_ok for p in s["plans"] if p["config"] == name]
        within = sum(p["measured"] <= p["tol"] for p in rows)
        plan_cpu = sum(p["plan_cpu"] + p["run_cpu"] for p in rows)
        default_cpu = sum(s["default_cpu"] for s in proof_ok)
        ref_cpu = sum(s["ref_cpu"] for s in proof_ok)
        models_used = {}
        for p in rows:
            label = p["model"] if p["method"] == "closed-form" else \
                f"{p['model']} ({p['method']})"
            models_used[label] = models_used.get(label, 0) + 1
        proof_stats[name] = {
            "n": len(rows), "within": within,
            "fraction": within / len(rows) if rows else None,
            "plan_cpu": plan_cpu, "default_cpu": default_cpu, "ref_cpu": ref_cpu,
            "saved_vs_default": 1 - plan_cpu / default_cpu if default_cpu else None,
            "speedup_vs_default": default_cpu / plan_cpu if plan_cpu else None,
            "models": models_used,
            "worst": max((p["measured"] / p["tol"] for p in rows), default=math.nan)}
    summary["plan_within_tol_fraction"] = proof_stats[PROOF_CONFIGS[0][0]]["fraction"]
    extra["plan_within_tol_fraction_peak"] = proof_stats[PROOF_CONFIGS[1][0]]["fraction"]
    extra["plan_cpu_speedup_vs_default"] = proof_stats[PROOF_CONFIGS[0][0]]["speedup_vs_default"]
    extra["plan_within_tol_fraction_1e-4"] = proof_stats[PROOF_CONFIGS[4][0]]["fraction"]
    extra["plan_scenes"] = len(proof_ok)
    for s in proof:
        if s["ref_status"] != "ok":
            omissions.append({"section": "fidelity proof", "case": _scene(s["cone"]), "N": 20,
                              "method": "radau", "setting": "reference rtol=1e-9",
                              "status": s["ref_status"], "cpu": s["ref_cpu"],
                              "message": s["ref_message"]})

    wall = time.perf_counter() - wall0
    if from_raw:                      # report the wall time of the runs that made the data
        wall = run_wall + wall
    extra.update(mode=mode, wall_s=round(wall, 1), cpu_s=round(cpu_total, 1),
                 omissions=len(omissions))
    report = write_report(args.out / "performance.md", mode, cfg, budget, panels, cross,
                          summary, extra, growth, tables, stab, loose, map_rows, daf, proof,
                          proof_stats, omissions, figs, wall, cpu_total)
    print(report["omissions_text"])
    print(f"figures: {', '.join(str(figdir / f) for f in figs)}")
    print(f"report: {args.out / 'performance.md'}")
    print(f"wall {wall:.1f} s, CPU in runs {cpu_total:.1f} s")
    print("SUMMARY " + json.dumps({**summary, **extra}, allow_nan=False,
                                  default=lambda o: None))
    return 0


def _pct(x):
    return None if x is None else 100.0 * x


def _fmt_cpu(x):
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.3g}"


def _scene(cone):
    return (f"beta={math.degrees(cone.beta):.3g} deg, h={cone.h * 1e3:.3g} mm, R={cone.R:g} m, "
            f"V={cone.V:.3g} m/s")


def write_report(path, mode, cfg, budget, panels, cross, summary, extra, growth, tables, stab,
                 loose, map_rows, daf, proof, proof_stats, omissions, figs, wall, cpu_total):
    L = []
    add = L.append
    add("# Performance: speed against accuracy\n")
    add(f"Generated by `python bench/work_precision.py{' --quick' if mode == 'quick' else ''}`"
        f" on {time.strftime('%Y-%m-%d %H:%M')} ({platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} CPUs, Python {platform.python_version()}, numpy {np.__version__}); "
        f"mode **{mode}**, wall {wall:.0f} s, CPU in runs {cpu_total:.0f} s, CPU budget per run "
        f"{budget:g} s. Do not edit by hand: rerun the script.\n")
    add("CPU time is `time.process_time` of one whole run in one worker process with one BLAS "
        "thread (integration plus sampling 601 output times and evaluating w_max and the gauge "
        "strain; tables loaded beforehand). Errors are relative, against a converged reference "
        "at the same N (radau, rtol as listed): *deflection* = maximum deflection; *strain* = "
        "xx_outer history at the gauge 0.95 R (max-norm over the peak); *force* = F(t) history "
        "(max-norm over the peak; samples between the two t* left out, |dt*|/t* counted); "
        "*all* = the largest of the three. \"CPU at 1e-6\" is the cheapest CPU on a method's "
        "line (log-log interpolation between neighbouring runs of its ladder) with error "
        "<= 1e-6.\n")
    add("## Summary\n")
    add("| quantity | value | issue target |\n|---|---|---|")
    targets = {"n20_vs_paper_rk4": ">= 30", "n20_vs_best_solve_ivp": ">= 5",
               "n60_vs_best_explicit": "> `n20_lead_over_explicit`",
               "plan_within_tol_fraction": ">= 0.95"}
    for k, v in summary.items():
        add(f"| `{k}` | {_fmt(v)} | {targets.get(k, '')} |")
    for k, v in extra.items():
        add(f"| `{k}` | {_fmt(v) if isinstance(v, float) else v} | |")
    add(f"\nAll ratios are CPU(other) / CPU(default {DEFAULT}, Radau IIA of order 13), case 2 at "
        "V = 12 m/s, the default "
        "taken at error 1e-6 on *all* measures. `n20_vs_paper_rk4`: paper-rk4 at the paper's "
        "da = 1e-4 (as the issue words the target; that run is far more accurate than 1e-6, "
        "see its row below). `n20_vs_paper_rk4_at_1e-6`: paper-rk4 also at error 1e-6 (its "
        "cheapest da reaching it). `n20_vs_best_solve_ivp`, `n60_vs_best_explicit`, "
        "`n20_lead_over_explicit`: the best SciPy method / the best explicit method "
        "(paper-rk4, RK45, DOP853), each at error 1e-6. `_vs_radau5`: the order-5 radau, the "
        "default before radau13 (`radau9` is order 9). `_deflection`: on the maximum "
        "deflection alone. The *rhs* column of the run tables counts right-hand-side "
        "evaluations: a machine-independent measure of "
        "the work (Radau's stages count one each). Where the time goes at N = 20 (observed "
        "orders of Radau IIA 5 and 13, the error split between the stages, why stability "
        "buys nothing there, what sets radau13's step, and the CPU of a step with the "
        "compiled kernel and with its numpy code, split into its parts): "
        "[radau_order.md](radau_order.md), made by `python bench/radau_order.py --out "
        "docs/radau_order.md`.\n")

    add("## Work-precision\n")
    for f in figs:
        if f.startswith("wp_"):
            add(f"![{f}](figures/{f})\n")
    for key in sorted(cross):
        if key not in {tuple(p) for p in cfg["wp_panels"]}:
            continue
        add(f"### {key[0]}, N = {key[1]} (reference: radau {panels[key]['ref_setting']}, "
            f"{panels[key]['ref']['cpu']:.2f} s)\n")
        add("| method | " + " | ".join(f"CPU at 1e-6, {m} [s]" for m in MEASURES) +
            f" | ratio to {DEFAULT} (all) |")
        add("|---" * (len(MEASURES) + 2) + "|")
        base = cross[key]["all"].get(DEFAULT, math.inf)
        for m in METHOD_ORDER:
            if m not in cross[key]["all"]:
                continue
            vals = " | ".join(_fmt(cross[key][meas][m]) for meas in MEASURES)
            add(f"| {m} | {vals} | {_fmt(_ratio(cross[key]['all'][m], base))} |")
        add("")
        add("<details><summary>all runs</summary>\n")
        add("| method | setting | status | CPU [s] | steps | rhs | deflection | strain | "
            "force |")
        add("|---|---|---|---|---|---|---|---|---|")
        for m in METHOD_ORDER:
            for p in panels[key]["lines"].get(m, []):
                e = p.get("errors", {})
                add(f"| {m} | {p['setting']} | {p['status']} | {_fmt_cpu(p['cpu'])} | "
                    f"{p.get('nsteps', '')} | {p.get('nfev', '')} | "
                    f"{_fmt(e.get('deflection'), 2)} | {_fmt(e.get('strain'), 2)} | "
                    f"{_fmt(e.get('force'), 2)} |")
        add("\n</details>\n")

    add("## Cost growth with N\n")
    add("![cost growth](figures/cost_growth.png)\n")
    methods = [m for m in METHOD_ORDER if any(mm == m for _, mm in growth)]
    add("CPU [s] at error 1e-6 (all three measures), case 2, V = 12 m/s:\n")
    add("| N | " + " | ".join(methods) + " |")
    add("|---" * (len(methods) + 1) + "|")
    for n in sorted({n for n, _ in growth}):
        add(f"| {n} | " + " | ".join(_fmt(growth.get((n, m), math.inf)) for m in methods) + " |")
    add("\nCold table build (empty disk cache, fresh memory caches):\n")
    add("| N | wall [s] | CPU [s] |\n|---|---|---|")
    for t in tables:
        add(f"| {t['N']} | {t['wall']:.2f} | {t['cpu']:.2f} |")

    add("\n## Stability where methods fail\n")
    add("![stability](figures/stability_step.png)\n")
    add("(a) Largest stable fixed step of paper-rk4 (bisection in log da; unstable = raises, "
        "non-finite or the w_max history off by >= 1 % against radau rtol 1e-9), against the "
        "NOTES law 2 sqrt(2) (4/pi) sqrt(alpha) / lambda_N^2, case 2, V = 12 m/s; and the "
        "median accepted step of RK45 and DOP853 at rtol 1e-3 over 0.3 <= a <= 0.9, where their "
        "step is set by stability:\n")
    add("| N | measured da_max | first unstable da | law | measured / law | RK45 step | "
        "DOP853 step |\n|---|---|---|---|---|---|---|")
    lk = {(r["N"], r["method"]): r["h"] for r in loose}
    for r in sorted(stab, key=lambda r: r["N"]):
        add(f"| {r['N']} | {_fmt(r['da_max'])} | {_fmt(r.get('da_unstable'))} | "
            f"{_fmt(r['law'])} | {_fmt(r['da_max'] / r['law'])} | "
            f"{_fmt(lk.get((r['N'], 'RK45')))} | {_fmt(lk.get((r['N'], 'DOP853')))} |")
    add("\n(b) Wagner breakdown over (h, V), aluminium of case 1 (E = 120 GPa, 2700 kg/m3, "
        "nu = 0.3), R = 0.128 m, beta = 6 deg, N = 20, radau rtol 1e-6; the dashed line is the "
        "cheap estimate of model.fidelity (the decoupled modal response in the Wagner "
        "denominator) reaching 0. (c) The regime map T_im/T_1^(w) over the same plane.\n")
    add("![breakdown map](figures/breakdown_map.png)\n")
    add("![regime map](figures/regime_map.png)\n")
    for m in ("shell", "plate"):
        sub = [r for r in map_rows if r["model"] == m]
        nb = sum(r["status"] == "breakdown" for r in sub)
        nf = sum(r["status"] == "failed" for r in sub)
        agree = sum((r["status"] != "ok") == (r["pred_den"] <= 0) for r in sub)
        add(f"- {m}: {nb} of {len(sub)} grid points break down, {nf} fail otherwise; the "
            f"estimate agrees on {agree} of {len(sub)}.")
    add(f"- paper case 1 (h = 1.5 mm, V = 8.28 m/s): T_im/T_1^(w) = "
        f"{model.time_ratio(model.Cone.case1()):.3f}.\n")
    add("(d) Dynamic amplification (model.dynamic_amplification: largest elastic response over "
        "0..3 T_sc / largest quasi-static response):\n")
    add("![DAF](figures/daf.png)\n")
    add("| family | V [m/s] | T_im/T_1^(w) | regime | DAF deflection | DAF strain |")
    add("|---|---|---|---|---|---|")
    for r in sorted(daf, key=lambda r: (r["family"], r["ratio"])):
        add(f"| {r['family']} | {r['V']:.3g} | {r['ratio']:.3g} | {model.regime(r['ratio'])} | "
            f"{_fmt(r.get('deflection')) if r['status'] == 'ok' else r['status']} | "
            f"{_fmt(r.get('strain')) if r['status'] == 'ok' else r['status']} |")

    add("\n## Fidelity plan (model.analysis.fidelity.plan)\n")
    add("![fidelity](figures/fidelity.png)\n")
    nref = sum(s["ref_status"] == "ok" for s in proof)
    add(f"{len(proof)} scenes: steel, R = 1 m, beta x h/R x T_im/T_1^(w) = "
        f"{cfg['proof_beta']} deg x {cfg['proof_hR']} x {cfg['proof_ratio']}; {nref} with a "
        f"reference (the others break down and are listed under omissions). Each plan is run "
        "and its measured error compared with the full shell (N = 20, radau rtol 1e-9). CPU "
        f"saved: the plan plus its run against the default run (shell, N = 20, {DEFAULT} rtol "
        "1e-8) of the same scenes. The plan integrates with the order-5 radau or with "
        "radau13, each on its own calibrated error and cost tables (model/fidelity.py).\n")
    add("| plan | scenes | within tolerance | fraction | worst measured/tol | models chosen | "
        "CPU plan+run [s] | CPU default [s] | saved |")
    add("|---|---|---|---|---|---|---|---|---|")
    for name, st in proof_stats.items():
        add(f"| {name} | {st['n']} | {st['within']} | {_fmt(st['fraction'])} | "
            f"{_fmt(st['worst'])} | "
            f"{', '.join(f'{k} {v}' for k, v in sorted(st['models'].items()))} | "
            f"{st['plan_cpu']:.2f} | {st['default_cpu']:.2f} | "
            f"{_fmt(_pct(st['saved_vs_default']))} % "
            f"({_fmt(st['speedup_vs_default'])}x) |")
    bad = [(s, p) for s in proof if s["ref_status"] == "ok" for p in s["plans"]
           if p["measured"] > p["tol"]]
    if bad:
        add("\nScenes outside the tolerance:\n")
        for s, p in bad:
            add(f"- {p['config']}: {_scene(s['cone'])} (T_im/T1w = {s['ratio']:.3g}): "
                f"{p['model']} N={p['n_modes']} {p['method']} rtol={p['rtol']}, predicted "
                f"{p['predicted']:.3g}, measured {p['measured']:.3g}")

    add("\n## Omissions\n")
    if omissions:
        add("Runs that did not give a point on the charts (never silently dropped):\n")
        add("| section | case | N | method | setting | status | CPU [s] | message |")
        add("|---|---|---|---|---|---|---|---|")
        for o in omissions:
            add(f"| {o['section']} | {o['case']} | {o['N']} | {o['method']} | {o['setting']} | "
                f"{o['status']} | {_fmt_cpu(o['cpu'])} | {o['message'][:90]} |")
    else:
        add("None: every run finished.")
    text = "\n".join(L) + "\n"
    path.write_text(text)
    om = ["OMISSIONS (" + str(len(omissions)) + "):"] + [
        f"  {o['section']}: {o['case']} N={o['N']} {o['method']} {o['setting']}: {o['status']}"
        f" {o['message'][:80]}" for o in omissions]
    return {"omissions_text": "\n".join(om)}


if __name__ == "__main__":
    sys.exit(main())
