"""Calibrate the constants of the fidelity plan on a sweep of random scenes and write them to
model/analysis/fidelity_calibration.json, which model.analysis.fidelity reads.

    python bench/calibrate_fidelity.py [--scenes 90] [--seed 11] [--data runs.pkl]
                                       [--write [FILE]] [--merge]

Draws `--scenes` random cones (steel and two aluminium alloys, R in {0.128, 0.5, 1, 2} m,
beta 1-20 deg, h/R 0.003-0.05, V 0.5-30 m/s, kept if 0.05 < T_im/T_1^(w) < 20), runs on each
(model.sweep, a local process pool) the reference (shell, N=20, radau rtol 1e-9), the rigid
and quasi-static models, the plate, the shell at N = 4..16 (rtol 1e-8: truncation only) and at
N = 20 over the rtol ladders of radau and of radau13 (integration only), measures
`model.analysis.fidelity.errors` for both metrics, computes the cheap predictors and prints,
for every constant, the largest measured / predicted ratio and the constant with the 1.5
margin.
Scenes whose reference breaks down (WagnerBreakdown) are counted and left out. `--data`
caches the runs (pickle).

The constants in model/fidelity.py were set from this script's output (seed 11, 90 scenes,
82 without breakdown), rounded up; INT_ERROR_RADAU13, STEPS_RADAU13 and the cost constants
from its run of 2026-12-15 (the steps printed as median and max; the plan uses the 75th
percentile, see fidelity.py).
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import pickle
import platform
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")      # one BLAS thread per worker

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import model                                              # noqa: E402
from model.analysis import fidelity as fid                         # noqa: E402
from model.analysis.sweep import Scene, run_scene, sweep           # noqa: E402

MARGIN = 1.5
KEYS = ("t", "F", "w_max", "strain", "stage", "t_star", "cpu", "n_steps", "status")
TRUNC_NS = (4, 6, 8, 10, 12, 14, 16)
RTOLS = (1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 1e-6)
RTOLS13 = tuple(fid.RTOL_LADDERS["radau13"])
# (model, N, rtol, method): every integrated run names its method, so that the tables stay
# those of the method the plan uses whatever the library's default is.
VARIANTS = [("rigid", 20, None, None), ("quasistatic", 20, None, None),
            ("plate", 20, 1e-8, "radau"), ("plate", 20, 1e-4, "radau")] + \
    [("shell", n, 1e-8, "radau") for n in TRUNC_NS] + \
    [("shell", 20, r, "radau") for r in RTOLS] + \
    [("shell", 20, r, "radau13") for r in RTOLS13] + \
    [("shell", 10, 1e-3, "radau"), ("shell", 14, 1e-4, "radau"), ("shell", 14, 1e-6, "radau13")]


def random_scenes(n: int, seed: int) -> list:
    rng = np.random.default_rng(seed)
    mats = [dict(E=2.1e11, rho_s=7850.0), dict(E=7.0e10, rho_s=2700.0),
            dict(E=1.2e11, rho_s=2700.0)]
    out = []
    while len(out) < n:
        R = float(rng.choice([0.128, 0.5, 1.0, 2.0]))
        if rng.uniform() < 0.25:            # stiff and shallow: small delta (plate-like)
            hR = float(rng.uniform(0.015, 0.05))
            beta = math.radians(float(rng.uniform(1, 5)))
        else:
            hR = float(np.exp(rng.uniform(np.log(3e-3), np.log(3e-2))))
            beta = math.radians(float(rng.uniform(2, 20)))
        V = float(np.exp(rng.uniform(np.log(0.5), np.log(30))))
        c = model.Cone(h=hR * R, beta=beta, V=V, R=R, **mats[rng.integers(3)])
        if 0.05 < model.time_ratio(c, 20) < 20:
            out.append(c)
    return out


def run_variants(cone) -> dict:
    """The reference and every variant of one scene (module-level: picklable)."""
    ref = run_scene(Scene(cone, dict(n_modes=20, rtol=fid.REFERENCE_RTOL,
                                     method=fid.REFERENCE_METHOD)))
    out = {"cone": cone, "ref": {k: ref.get(k) for k in KEYS}, "message": ref["message"]}
    if ref["status"] != "ok":
        return out
    runs = {}
    for m, n, r, method in VARIANTS:
        opts = dict(n_modes=n, model=m)
        if r:
            opts.update(rtol=r, method=method)
        res = run_scene(Scene(cone, opts))
        runs[(m, n, r, method)] = {k: res.get(k) for k in KEYS}
    out["runs"] = runs
    return out


def _err(run, ref, metric):
    if run is None or run.get("status") != "ok":
        return None
    return fid.errors(run, ref, metric=metric)


def _round_up(x: float) -> float:
    """x rounded up to two significant digits."""
    if x <= 0 or not math.isfinite(x):
        return x
    e = math.floor(math.log10(x)) - 1
    return math.ceil(x / 10**e - 1e-9) * 10**e


def fit(data: list) -> dict:
    """Print the calibration and return it in the layout of fidelity_calibration.json."""
    ok = [d for d in data if d["ref"]["status"] == "ok"]
    print(f"{len(data)} scenes, {len(data) - len(ok)} with a breakdown of the reference")
    ratios = {}
    constants = {}

    def note(name, meas, pred):
        if meas is None or not np.isfinite(pred):
            return
        ratios.setdefault(name, []).append((meas, pred))

    ladders = {"radau": RTOLS, "radau13": RTOLS13}
    int_err = {meth: {m: {o: {r: [] for r in lad} for o in fid.OUTPUTS} for m in fid.METRICS}
               for meth, lad in ladders.items()}
    for d in ok:
        cone, ref = d["cone"], d["ref"]
        pred = fid.predictors(cone, 20, ladder=TRUNC_NS)
        for metric in fid.METRICS:
            for meth, lad in ladders.items():
                for r in lad:
                    e = _err(d["runs"][("shell", 20, r, meth)], ref, metric)
                    if e:
                        for o in fid.OUTPUTS:
                            int_err[meth][metric][o][r].append(e[o])
            for n in TRUNC_NS:
                e = _err(d["runs"][("shell", n, 1e-8, "radau")], ref, metric)
                if e:
                    for o in fid.OUTPUTS:
                        note(f"C_TRUNC[{metric}][{o}]", e[o], pred["trunc"][n][o])
            e = _err(d["runs"][("plate", 20, 1e-8, "radau")], ref, metric)
            if e:
                table = pred["plate_history"] if metric == "history" else pred["plate_peak"]
                for o in fid.OUTPUTS:
                    note(f"C_PLATE[{metric}][{o}]", e[o], table[o])
            e_r = _err(d["runs"][("rigid", 20, None, None)], ref, metric)
            e_q = _err(d["runs"][("quasistatic", 20, None, None)], ref, metric)
            if metric == "history":
                note("C_F2 (rigid force, history)", e_r["force"], max(pred["F2"], pred["kappa"]))
            else:
                note("C_KAPPA (rigid force, peak)", e_r["force"], pred["kappa"])
                for o in ("deflection", "strain"):
                    note(f"C_QS[{o}]", e_q[o], pred["qs_dyn"][o] + pred["kappa"])
        for key in (("shell", 10, 1e-3, "radau"), ("shell", 14, 1e-4, "radau"),
                    ("shell", 14, 1e-6, "radau13")):
            for metric in fid.METRICS:
                e = _err(d["runs"][key], ref, metric)
                if e:
                    for o in fid.OUTPUTS:
                        p = fid._candidate_error("shell", key[1], key[2], (o,), metric,
                                                 {**pred, "trunc": {**pred["trunc"]}},
                                                 method=key[3])[o]
                        note(f"combined shell N={key[1]} {key[3]} rtol={key[2]:g} "
                             f"[{metric}][{o}] (measured / planned, current constants)", e[o], p)
    int_error = {}
    for meth, lad in ladders.items():
        print(f"\nint_error[{meth!r}] (largest error at each rtol x margin, rtol {lad}):")
        int_error[meth] = {}
        for metric in fid.METRICS:
            print(f"  {metric}:")
            int_error[meth][metric] = {}
            for o in fid.OUTPUTS:
                vals = [MARGIN * max(int_err[meth][metric][o][r]) for r in lad]
                if meth == "radau":           # 1e-7 and 1e-8, linearly in rtol from 1e-6
                    vals += [vals[-1] * r / lad[-1] for r in fid.RTOL_LADDERS["radau"][len(lad):]]
                vals = [max(vals[i:]) for i in range(len(vals))]     # never looser = better
                int_error[meth][metric][o] = [float(f"{v:.2g}") for v in vals]
                print(f"    {o:10s} " + ", ".join(f"{v:.2g}" for v in vals))
    print("\nratios measured / predictor (the constant is the max times the margin):")
    for name, pairs in ratios.items():
        a = np.array(pairs)
        sel = a[:, 0] > 1e-5
        q = a[sel, 0] / np.maximum(a[sel, 1], 1e-300)
        if not q.size:
            continue
        constants[name] = _round_up(MARGIN * q.max())
        print(f"  {name:60s} n={q.size:4d} median {np.median(q):7.3g}  98% "
              f"{np.quantile(q, 0.98):7.3g}  max {q.max():7.3g}  -> {MARGIN * q.max():.3g}")
    cal = json.loads(fid.CALIBRATION_FILE.read_text())          # what is not fitted here
    cal["int_error"] = int_error
    cal["margin"] = MARGIN
    for metric in fid.METRICS:
        for o in fid.OUTPUTS:
            for key, table in (("C_TRUNC", "c_trunc"), ("C_PLATE", "c_plate")):
                value = constants.get(f"{key}[{metric}][{o}]")
                if value is not None:
                    cal[table][metric][o] = value
    for o in ("deflection", "strain"):
        if f"C_QS[{o}]" in constants:
            cal["c_qs"][o] = constants[f"C_QS[{o}]"]
    if "C_KAPPA (rigid force, peak)" in constants:
        cal["c_kappa"] = constants["C_KAPPA (rigid force, peak)"]
    if "C_F2 (rigid force, history)" in constants:
        cal["c_f2"] = constants["C_F2 (rigid force, history)"]
    cal["cost"].update(fit_cost(ok, cal["cost"]))
    return cal


def fit_cost(ok: list, cost: dict) -> dict:
    """Steps per rtol (median over the scenes at N = 20) for each method, the least-squares
    CPU per step and per output time, and the cost model's measured / predicted ratios;
    returns the fitted entries of "cost" (step_n2 from `cost`, not fitted)."""
    fitted = {}
    print("\nsteps at N = 20 (median, 75th percentile, max over the scenes; radau's STEPS_* "
          "formula for comparison):")
    for meth, lad in (("radau", RTOLS), ("radau13", RTOLS13)):
        p75 = []
        for r in lad:
            n = [d["runs"][("shell", 20, r, meth)]["n_steps"] for d in ok
                 if d["runs"][("shell", 20, r, meth)]["status"] == "ok"]
            p75.append(float(np.quantile(n, 0.75)))
            formula = (cost["steps_min"] + cost["steps_k"] * r ** -cost["steps_q"]) * \
                (1 + 20 / cost["steps_n"])
            print(f"  {meth:8s} rtol {r:7.0e}: median {np.median(n):6.1f}  p75 {p75[-1]:6.1f}  "
                  f"max {max(n):5d}  formula {formula:6.1f}")
        print(f"  {meth} 75th percentiles: " + ", ".join(f"{m:.0f}" for m in p75))
        if meth == "radau13":
            fitted["steps_radau13"] = [round(m) for m in p75]
    for meth in ("radau", "radau13"):
        rows = [(d["runs"][k]["n_steps"], d["runs"][k]["cpu"]) for d in ok
                for k in d["runs"] if k[3] == meth and k[1] == 20 and k[0] == "shell"
                and d["runs"][k]["status"] == "ok"]
        steps, cpu = np.array(rows, dtype=float).T
        A = np.column_stack([np.full_like(steps, fid.N_TIMES), steps])
        (per_out, per_step), *_ = np.linalg.lstsq(A, cpu, rcond=None)
        print(f"  {meth}: CPU ~ {per_out:.3g} s per output time + {per_step:.3g} s per step "
              f"(N = 20, {len(rows)} runs)")
        if meth == "radau":
            fitted.update(out=float(f"{per_out:.2g}"),
                          step=float(f"{per_step - cost['step_n2'] * 400:.2g}"))
        else:
            fitted["step_radau13"] = float(f"{per_step:.2g}")
    print("\ncost model (measured / predicted CPU):")
    for key in [v for v in VARIANTS if v[1] == 20 or v[0] == "shell"]:
        q = []
        for d in ok:
            run = d["runs"][key]
            if run["status"] == "ok":
                q.append(run["cpu"] / fid.predicted_cost(key[0], key[1], key[2],
                                                         method=key[3] or "radau"))
        print(f"  {str(key):36s} median {np.median(q):.2f}  min {min(q):.2f}  max {max(q):.2f}")
    return fitted


def provenance(args, data) -> dict:
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                            cwd=ROOT).stdout.strip() or "unknown"
    from model.integrate import kernel
    return {"written_by": "bench/calibrate_fidelity.py --write"
                          + (" --merge" if args.merge else ""),
            "date": datetime.date.today().isoformat(),
            "machine": f"{platform.node()}: {platform.machine()} {platform.system()}, "
                       f"{os.cpu_count()} CPUs, Python {platform.python_version()}, numpy "
                       f"{np.__version__}, Radau kernel {kernel.origin()}",
            "commit": commit,
            "settings": {"scenes": args.scenes, "seed": args.seed, "workers": args.workers,
                         "kept_without_breakdown": sum(d["ref"]["status"] == "ok" for d in data),
                         "n_modes_max": 20, "margin": MARGIN,
                         "reference": f"shell, N = 20, {fid.REFERENCE_METHOD} rtol "
                                      f"{fid.REFERENCE_RTOL:g}"},
            "notes": ["radau's steps formula (steps_*) and step_n2 are not fitted by this script"
                      " and were kept from the previous file"]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenes", type=int, default=90)
    p.add_argument("--seed", type=int, default=11)
    p.add_argument("--data", type=Path, help="pickle of the runs: read if it exists, else written")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--write", nargs="?", type=Path, const=fid.CALIBRATION_FILE,
                   help="write the calibration (default: the file model reads)")
    p.add_argument("--merge", action="store_true",
                   help="with --write: keep the larger of the new and the file's int_error")
    args = p.parse_args(argv)
    if args.data and args.data.exists():
        data = pickle.loads(args.data.read_bytes())
    else:
        data = sweep(random_scenes(args.scenes, args.seed), run=run_variants,
                     max_workers=args.workers, label="calibration")
        if args.data:
            args.data.write_bytes(pickle.dumps(data))
    cal = fit(data)
    if args.write:
        if args.merge:
            old = json.loads(args.write.read_text())["int_error"]
            for meth, by_metric in cal["int_error"].items():
                for metric, by_out in by_metric.items():
                    for o, vals in by_out.items():
                        by_out[o] = [max(a, b) for a, b in zip(vals, old[meth][metric][o],
                                                                strict=True)]
        cal["provenance"] = provenance(args, data)
        args.write.write_text(json.dumps(cal, indent=1) + "\n")
        print(f"\nwrote {args.write}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
