"""Calibrate the constants of model/fidelity.py on a sweep of random scenes.

    python bench/calibrate_fidelity.py [--scenes 90] [--seed 11] [--data runs.pkl]

Draws `--scenes` random cones (steel and two aluminium alloys, R in {0.128, 0.5, 1, 2} m,
beta 1-20 deg, h/R 0.003-0.05, V 0.5-30 m/s, kept if 0.05 < T_im/T_1^(w) < 20), runs on each
(model.sweep, a local process pool) the reference (shell, N=20, radau rtol 1e-9), the rigid
and quasi-static models, the plate, the shell at N = 4..16 (rtol 1e-8: truncation only) and at
N = 20 over the rtol ladder (integration only), measures `model.fidelity.errors` for both
metrics, computes the cheap predictors and prints, for every constant, the largest
measured / predicted ratio and the constant with the 1.5 margin. Scenes whose reference
breaks down (WagnerBreakdown) are counted and left out. `--data` caches the runs (pickle).

The constants in model/fidelity.py were set from this script's output (seed 11, 90 scenes,
82 without breakdown), rounded up.
"""

from __future__ import annotations

import argparse
import math
import os
import pickle
import sys
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")      # one BLAS thread per worker

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import model                                              # noqa: E402
from model import fidelity as fid                         # noqa: E402
from model.sweep import Scene, run_scene, sweep           # noqa: E402

MARGIN = 1.5
KEYS = ("t", "F", "w_max", "strain", "stage", "t_star", "cpu", "n_steps", "status")
TRUNC_NS = (4, 6, 8, 10, 12, 14, 16)
RTOLS = (1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 1e-6)
VARIANTS = [("rigid", 20, None), ("quasistatic", 20, None), ("plate", 20, 1e-8),
            ("plate", 20, 1e-4)] + [("shell", n, 1e-8) for n in TRUNC_NS] + \
    [("shell", 20, r) for r in RTOLS] + [("shell", 10, 1e-3), ("shell", 14, 1e-4)]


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
    ref = run_scene(Scene(cone, dict(n_modes=20, rtol=fid.REFERENCE_RTOL)))
    out = {"cone": cone, "ref": {k: ref.get(k) for k in KEYS}, "message": ref["message"]}
    if ref["status"] != "ok":
        return out
    runs = {}
    for m, n, r in VARIANTS:
        opts = dict(n_modes=n, model=m)
        if r:
            opts["rtol"] = r
        res = run_scene(Scene(cone, opts))
        runs[(m, n, r)] = {k: res.get(k) for k in KEYS}
    out["runs"] = runs
    return out


def _err(run, ref, metric):
    if run is None or run.get("status") != "ok":
        return None
    return fid.errors(run, ref, metric=metric)


def fit(data: list) -> None:
    ok = [d for d in data if d["ref"]["status"] == "ok"]
    print(f"{len(data)} scenes, {len(data) - len(ok)} with a breakdown of the reference")
    ratios = {}

    def note(name, meas, pred):
        if meas is None or not np.isfinite(pred):
            return
        ratios.setdefault(name, []).append((meas, pred))

    int_err = {m: {o: {r: [] for r in RTOLS} for o in fid.OUTPUTS} for m in fid.METRICS}
    for d in ok:
        cone, ref = d["cone"], d["ref"]
        pred = fid.predictors(cone, 20, ladder=TRUNC_NS)
        for metric in fid.METRICS:
            for r in RTOLS:
                e = _err(d["runs"][("shell", 20, r)], ref, metric)
                if e:
                    for o in fid.OUTPUTS:
                        int_err[metric][o][r].append(e[o])
            for n in TRUNC_NS:
                e = _err(d["runs"][("shell", n, 1e-8)], ref, metric)
                if e:
                    for o in fid.OUTPUTS:
                        note(f"C_TRUNC[{metric}][{o}]", e[o], pred["trunc"][n][o])
            e = _err(d["runs"][("plate", 20, 1e-8)], ref, metric)
            if e:
                table = pred["plate_history"] if metric == "history" else pred["plate_peak"]
                for o in fid.OUTPUTS:
                    note(f"C_PLATE[{metric}][{o}]", e[o], table[o])
            e_r = _err(d["runs"][("rigid", 20, None)], ref, metric)
            e_q = _err(d["runs"][("quasistatic", 20, None)], ref, metric)
            if metric == "history":
                note("C_F2 (rigid force, history)", e_r["force"], max(pred["F2"], pred["kappa"]))
            else:
                note("C_KAPPA (rigid force, peak)", e_r["force"], pred["kappa"])
                for o in ("deflection", "strain"):
                    note(f"C_QS[{o}]", e_q[o], pred["qs_dyn"][o] + pred["kappa"])
        for key in (("shell", 10, 1e-3), ("shell", 14, 1e-4)):
            for metric in fid.METRICS:
                e = _err(d["runs"][key], ref, metric)
                if e:
                    for o in fid.OUTPUTS:
                        p = fid._candidate_error("shell", key[1], key[2], (o,), metric,
                                                 {**pred, "trunc": {**pred["trunc"]}})[o]
                        note(f"combined shell N={key[1]} rtol={key[2]:g} [{metric}][{o}] "
                             "(measured / planned, with the current constants)", e[o], p)
    print("\nINT_ERROR (largest error at each rtol x margin):")
    for metric in fid.METRICS:
        print(f"  {metric}:")
        for o in fid.OUTPUTS:
            vals = [MARGIN * max(int_err[metric][o][r]) for r in RTOLS]
            print(f"    {o:10s} " + ", ".join(f"{v:.2g}" for v in vals))
    print("\nratios measured / predictor (the constant is the max times the margin):")
    for name, pairs in ratios.items():
        a = np.array(pairs)
        sel = a[:, 0] > 1e-5
        q = a[sel, 0] / np.maximum(a[sel, 1], 1e-300)
        if not q.size:
            continue
        print(f"  {name:60s} n={q.size:4d} median {np.median(q):7.3g}  98% "
              f"{np.quantile(q, 0.98):7.3g}  max {q.max():7.3g}  -> {MARGIN * q.max():.3g}")
    # cost model check
    print("\ncost model (measured / predicted CPU):")
    for key in VARIANTS + [("shell", 20, fid.REFERENCE_RTOL)]:
        q = []
        for d in ok:
            run = d["ref"] if key == ("shell", 20, fid.REFERENCE_RTOL) else d["runs"][key]
            if run["status"] == "ok":
                q.append(run["cpu"] / fid.predicted_cost(key[0], key[1], key[2]))
        print(f"  {str(key):28s} median {np.median(q):.2f}  min {min(q):.2f}  max {max(q):.2f}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenes", type=int, default=90)
    p.add_argument("--seed", type=int, default=11)
    p.add_argument("--data", type=Path, help="pickle of the runs: read if it exists, else written")
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args(argv)
    if args.data and args.data.exists():
        data = pickle.loads(args.data.read_bytes())
    else:
        data = sweep(random_scenes(args.scenes, args.seed), run=run_variants,
                     max_workers=args.workers, label="calibration")
        if args.data:
            args.data.write_bytes(pickle.dumps(data))
    fit(data)
    return 0


if __name__ == "__main__":
    sys.exit(main())
