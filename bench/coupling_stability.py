"""Issue 17's stability map: where the explicit (Jacobi) exchange of a coupled drop test
fails, and what the added-mass correction buys (docs/coupling.md).

    python bench/coupling_stability.py [--quick] [--backend auto|python|libcosim]
                                       [--figure docs/figures/coupling_stability.png]

Case 1 geometry (model.Cone.case1, V0 = 8.28 m/s), g = 9.81, the body's vertex z0 = 2 mm above
the water (so that the frame's acceleration at contact is g, as in model.FreeDrop), 0 < t <=
3 T_sc. For mass ratios M / m_a(R) (m_a(R) = 4 rho R^3 / 3 = 2.796 kg) from 0.05 to 100 and
communication steps T_sc/1000 .. T_sc/10, each scheme runs against the monolithic free drop
of the same cone (model.analysis.coupling.reference_drop):

* cone "elastic": ConeFMU's model (Solver, shell, N = 20, stepped as its do_step steps it);
  cone "rigid": the rigid-cone toy of the same exchange (the added-mass model of the analysis);
* schemes: (a) plain, M V' = M g - F, F held; (b) corrected, (M + m_added) V' = M g - F_rest,
  inputs held (RigidBody extrapolate=0); (b2) the same with F_rest and m_added extrapolated
  linearly (extrapolate=1); for the elastic cone also (d) plain with F_body = F + dP_e/dt
  (docs/physics.md (M40)), the force a rigid body of the whole mass needs; (c) ECCO comes
  with the libcosim backend (conefmu.cosim, another branch): without it the bench says so.

Cells: "diverged" (model.analysis.coupling: a model breakdown, a non-finite value or |V| >
2 (V0 + g t_end)), "inaccurate" (e_V or e_F > 1 %, compare()'s definitions: max differences
relative to the reference's peak, F's samples within 2 steps of t* left out), "accurate",
"n/a" (the elastic cone's body lighter than its own shell, M < M_s = 0.0746 m_a(R):
model.FreeDrop refuses it). Ends with one line `SUMMARY {json}`: the smallest mass ratio
from which every larger one is stable at T_sc/100 for each scheme, and the corrected
schemes' errors at ratio 0.1, for each cone model.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse                                                       # noqa: E402
import json                                                           # noqa: E402
import math                                                           # noqa: E402
import sys                                                            # noqa: E402
import time                                                           # noqa: E402
from pathlib import Path                                              # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import model                                                          # noqa: E402
from model.analysis import coupling as cp                             # noqa: E402

Z0 = 2e-3
G = 9.81
T_END = 3.0                                    # in T_sc
TOL = 0.01
RATIOS = {"rigid": (0.05, 0.1, 0.2, 0.5, 0.8, 0.9, 1.0, 1.2, 2.0, 5.0, 10.0, 100.0),
          "elastic": (0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 10.0, 100.0)}
DIVS = (1000, 300, 100, 30, 10)
QUICK_RATIOS = {"rigid": (0.1, 0.5, 0.9, 1.2, 100.0), "elastic": (0.1, 100.0)}
QUICK_DIVS = {"rigid": (1000, 100, 10), "elastic": (100,)}
# name: (scheme, extrapolate, force)
SCHEMES = {"plain": ("plain", 0, "F"),
           "corrected_held": ("corrected", 0, "F"),
           "corrected_linear": ("corrected", 1, "F"),
           "plain_F_body": ("plain", 0, "F_body")}
SCHEMES_OF = {"rigid": ("plain", "corrected_held", "corrected_linear"),
              "elastic": ("plain", "corrected_held", "corrected_linear", "plain_F_body")}


# ------------------------------------------------------------------ backends
def python_backend(cone_params: dict, body_params: dict, step: float, t_end: float,
                   scheme: str, algorithm: str = "fixed_step") -> cp.Coupled:
    """model.analysis.coupling's Jacobi master: the fixed-step algorithm only."""
    if algorithm != "fixed_step":
        raise NotImplementedError(f"the python backend has no {algorithm!r} algorithm")
    name, extrapolate, force = SCHEMES[scheme]
    return cp.coupled_drop(cone_params["cone"], body_params["mass"], step, t_end, name,
                           extrapolate=extrapolate, g=body_params["g"], z0=cone_params["z0"],
                           cone_model=cone_params["model"], n_modes=cone_params["n_modes"],
                           force=force)


def libcosim_backend():
    """conefmu.cosim's libcosim runner (run_libcosim(cone_params, body_params, step, t_end,
    scheme, algorithm)), or None with the reason."""
    try:
        from conefmu.cosim import run_libcosim                  # the i17-fmu branch
    except ImportError as exc:
        return None, f"conefmu.cosim not importable ({exc})"
    return run_libcosim, ""


# ---------------------------------------------------------------------- map
def study(cone_model: str, backend, ratios, divs, schemes) -> dict:
    cone = model.Cone.case1()
    T = cone.T_sc
    m_s = cone.rho_s * cone.h * math.pi * cone.R**2
    cells = {}
    for ratio in ratios:
        M = cp.mass_for_ratio(cone, ratio)
        for div in divs:
            step = T / div
            if cone_model == "elastic" and M <= m_s:
                for s in schemes:
                    cells[(s, ratio, div)] = {"class": "n/a", "reason": "M < M_s"}
                continue
            ref = None
            for s in schemes:
                c0 = time.process_time()
                run = backend({"cone": cone, "z0": Z0, "model": cone_model, "n_modes": 20},
                              {"mass": M, "g": G}, step, T_END * T, s)
                cpu = time.process_time() - c0
                if ref is None:
                    try:
                        ref = cp.reference_drop(cone, M, run.t, g=G, z0=Z0,
                                                cone_model=cone_model)
                    except (ValueError, ArithmeticError) as exc:
                        print(f"{cone_model} M/m_a(R) = {ratio:g}: no reference ({exc})")
                        for s2 in schemes:
                            cells[(s2, ratio, div)] = {"class": "n/a", "reason": str(exc)}
                        break
                err = cp.compare(run, ref)
                cells[(s, ratio, div)] = {"class": cp.classify(run, err, TOL), **err,
                                          "reason": run.reason, "cpu": cpu}
                e = cells[(s, ratio, div)]
                print(f"{cone_model:8s} {s:17s} M/m_a(R) = {ratio:6g}  h = T_sc/{div:<5d} "
                      f"{e['class']:10s} e_V {e['e_V']:.2e}  e_F {e['e_F']:.2e}  "
                      f"(all {e['e_F_all']:.2e})  cpu {cpu:5.1f} s  {run.reason[:70]}",
                      flush=True)
    return cells


def min_stable_ratio(cells, scheme, ratios, div):
    """The smallest ratio from which every larger ratio of the grid is stable at h = T_sc/div
    (None if the largest is not)."""
    best = None
    for r in sorted(ratios, reverse=True):
        c = cells.get((scheme, r, div))
        if c is None or c["class"] == "n/a":
            continue
        if c["class"] == "diverged":
            break
        best = r
    return best


def load_cells(path: Path) -> dict:
    """{cone: (cells, ratios, divs)} from a --cells file (None errors: diverged, inf)."""
    out = {}
    for row in json.loads(path.read_text()):
        cells, ratios, divs = out.setdefault(row["cone"], ({}, set(), set()))
        cell = {k: row.get(k) for k in ("class", "e_V", "e_F", "e_F_all", "reason", "cpu")}
        for k in ("e_V", "e_F", "e_F_all"):
            if cell[k] is None and cell["class"] != "n/a":
                cell[k] = math.inf
        cells[(row["scheme"], row["ratio"], row["div"])] = cell
        ratios.add(row["ratio"])
        divs.add(row["div"])
    return {cm: (c, tuple(sorted(r)), tuple(sorted(d, reverse=True)))
            for cm, (c, r, d) in out.items()}


def markdown(cone_model, cells, ratios, divs) -> str:
    """One table per scheme: rows the steps, columns the ratios; a cell is D (diverged), or
    the larger of e_V and e_F, bold when within TOL."""
    lines = []
    for s in SCHEMES_OF[cone_model]:
        lines.append(f"\n{cone_model} cone, {s}: max(e_V, e_F), D diverged, bold within "
                     f"{TOL:g}\n")
        lines.append("| h \\ M/m_a(R) | " + " | ".join(f"{r:g}" for r in ratios) + " |")
        lines.append("|---" * (len(ratios) + 1) + "|")
        for d in divs:
            row = []
            for r in ratios:
                c = cells.get((s, r, d), {"class": "n/a"})
                if c["class"] == "n/a":
                    row.append("n/a")
                elif c["class"] == "diverged":
                    row.append("D")
                else:
                    e = max(c["e_V"], c["e_F"])
                    row.append(f"**{e:.1e}**" if c["class"] == "accurate" else f"{e:.1e}")
            lines.append(f"| T_sc/{d} | " + " | ".join(row) + " |")
    return "\n".join(lines)


def finite(x):
    return None if x is None or not math.isfinite(x) else x


def figure(results: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    colour = {"n/a": 0, "diverged": 1, "inaccurate": 2, "accurate": 3}
    cmap = ListedColormap(["#dddddd", "#d62728", "#ff9f0e", "#2ca02c"])
    models = [cm for cm in ("rigid", "elastic") if cm in results]
    ncol = max(len(SCHEMES_OF[cm]) for cm in models)
    fig, axes = plt.subplots(len(models), ncol, figsize=(3.2 * ncol, 3.3 * len(models) + 0.6),
                             squeeze=False)
    for ax in axes.flat:
        ax.set_visible(False)
    panels = [(axes[i][j], cm, s) for i, cm in enumerate(models)
              for j, s in enumerate(SCHEMES_OF[cm])]
    for ax, cm, s in panels:
        ax.set_visible(True)
        cells, ratios, divs = results[cm]
        grid = [[colour[cells[(s, r, d)]["class"]] for r in ratios] for d in divs]
        ax.imshow(grid, cmap=cmap, vmin=0, vmax=3, aspect="auto", origin="lower")
        ax.set_xticks(range(len(ratios)), [f"{r:g}" for r in ratios], rotation=90,
                      fontsize=7)
        ax.set_yticks(range(len(divs)), [f"T/{d}" for d in divs], fontsize=7)
        ax.set_title(f"{cm}: {s}", fontsize=8)
        ax.set_xlabel("M / m_a(R)", fontsize=7)
    for row in axes:
        row[0].set_ylabel("communication step (T = T_sc)", fontsize=7)
    handles = [plt.Rectangle((0, 0), 1, 1, color=cmap(i)) for i in range(4)]
    fig.legend(handles, list(colour), loc="lower center", ncol=4, fontsize=8)
    fig.suptitle("Jacobi exchange of a coupled drop (case 1, 0 < t <= 3 T_sc): diverged / "
                 "> 1 % on V or F / within 1 %", fontsize=9)
    fig.tight_layout(rect=(0, 0.05, 1, 0.96))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    print(f"figure: {path}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="a CI-sized subset")
    ap.add_argument("--backend", default="auto", choices=("auto", "python", "libcosim"))
    ap.add_argument("--cone", default="both", choices=("both", "rigid", "elastic"))
    ap.add_argument("--figure", type=Path, default=None,
                    help="where to write the map (default: docs/figures/"
                         "coupling_stability.png unless --quick)")
    ap.add_argument("--cells", type=Path, default=None,
                    help="write every cell (class, errors, reason, CPU) to this JSON file")
    ap.add_argument("--from-cells", type=Path, default=None,
                    help="no runs: the summary, tables and figure of a --cells file")
    args = ap.parse_args(argv)
    runner, why = libcosim_backend()
    if args.backend == "libcosim" and runner is None:
        print(f"libcosim backend unavailable: {why}")
        return 2
    if args.backend == "auto" and runner is not None:
        print("libcosim backend found (conefmu.cosim); this bench version runs the python "
              "backend only: wire run_libcosim into study() at merge")
    if runner is None:
        print(f"backend: python (model.analysis.coupling); libcosim and ECCO not run: {why}")
    backend = python_backend
    models = ("rigid", "elastic") if args.cone == "both" else (args.cone,)
    results, summary = {}, {"backend": "python", "ecco": None, "t_end_T_sc": T_END,
                            "z0": Z0, "tol": TOL}
    loaded = load_cells(args.from_cells) if args.from_cells is not None else {}
    if loaded:
        models = tuple(cm for cm in ("rigid", "elastic") if cm in loaded)
    for cm in models:
        ratios = QUICK_RATIOS[cm] if args.quick else RATIOS[cm]
        divs = QUICK_DIVS[cm] if args.quick else DIVS
        schemes = SCHEMES_OF[cm]
        if loaded:
            cells, ratios, divs = loaded[cm]
        else:
            cells = study(cm, backend, ratios, divs, schemes)
        results[cm] = (cells, ratios, divs)
        print(markdown(cm, cells, ratios, divs))
        s = {}
        for name in schemes:
            s[f"min_mass_ratio_stable_{name}"] = min_stable_ratio(cells, name, ratios, 100)
        for name in ("corrected_held", "corrected_linear"):
            c = cells.get((name, 0.1, 100), {})
            s[f"{name}_error_at_ratio_0.1"] = {"e_V": finite(c.get("e_V")),
                                               "e_F": finite(c.get("e_F")),
                                               "class": c.get("class")}
        c100 = {name: cells.get((name, 100.0, 100), {}) for name in schemes}
        s["error_at_ratio_100"] = {k: {"e_V": finite(v.get("e_V")), "e_F": finite(v.get("e_F"))}
                                   for k, v in c100.items()}
        summary[cm] = s
    # the headline keys the issue asks for: ConeFMU's (elastic) cone if it ran, the better
    # of the two corrected variants
    head = summary.get("elastic") or summary[models[0]]
    summary["headline_cone"] = "elastic" if "elastic" in summary else models[0]
    summary["min_mass_ratio_stable_plain"] = head["min_mass_ratio_stable_plain"]
    cands = [r for r in (head["min_mass_ratio_stable_corrected_held"],
                         head["min_mass_ratio_stable_corrected_linear"]) if r is not None]
    summary["min_mass_ratio_stable_corrected"] = min(cands) if cands else None
    errs = [dict(head[f"{n}_error_at_ratio_0.1"], scheme=n)
            for n in ("corrected_held", "corrected_linear")]
    finite_errs = [e for e in errs if e["e_V"] is not None]
    summary["corrected_error_at_ratio_0.1"] = (
        min(finite_errs, key=lambda e: max(e["e_V"], e["e_F"])) if finite_errs else errs[0])
    if "rigid" in summary and summary["headline_cone"] != "rigid":
        r = summary["rigid"]
        summary["rigid_min_mass_ratio_stable_plain"] = r["min_mass_ratio_stable_plain"]
        summary["rigid_corrected_linear_error_at_ratio_0.1"] = \
            r["corrected_linear_error_at_ratio_0.1"]
    if args.cells is not None:
        rows = [{"cone": cm, "scheme": k[0], "ratio": k[1], "div": k[2],
                 **{f: (finite(v[f]) if isinstance(v.get(f), float) else v.get(f))
                    for f in ("class", "e_V", "e_F", "e_F_all", "reason", "cpu")}}
                for cm, (cells, _, _) in results.items() for k, v in cells.items()]
        args.cells.write_text(json.dumps(rows, indent=0))
        print(f"cells: {args.cells}")
    fig_path = args.figure
    if fig_path is None and not args.quick:
        fig_path = ROOT / "docs" / "figures" / "coupling_stability.png"
    if fig_path is not None:
        figure(results, fig_path)
    print("SUMMARY " + json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
