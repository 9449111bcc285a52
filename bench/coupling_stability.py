"""Issue 17's stability map: where the explicit (Jacobi) exchange of a coupled drop test
fails, and what the added-mass correction buys (docs/coupling.md).

    python bench/coupling_stability.py [--quick] [--backend auto|python|libcosim]
                                       [--figure docs/figures/coupling_stability.png]
                                       [--cells F.json] [--from-cells F.json ...]
                                       [--lib-ratios 0.1 0.5 ...]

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
  (docs/physics.md (M40)), the force a rigid body of the whole mass needs; (e) iterated:
  each step repeated from saved states until body and cone agree on the speed at its end
  (model.analysis.coupling.iterated_step, docs/coupling.md §5; a cell also records the
  mean number of cone steps per communication step);
* the libcosim backend (--backend libcosim, or auto when conefmu.cosim and libcosimpy
  import; not in auto --quick): the elastic cone as ConeFMU (N = 20) + DropBody in
  libcosim (conefmu.cosim.run_libcosim_many, one child process per mass ratio), (a) plain
  and (b) corrected with the fixed-step algorithm, (c) ECCO (power bond cone.F/V_in -
  body.V/F, conefmu.cosim.ecco_parameters: first step T_sc/100, between T_sc/1000 and
  T_sc/10), mass ratios LIB_RATIOS; DropBody also reads Pdot_e, so (a) is the python
  (d) and (b) the python corrected exchange with F_body (AGREE_WITH: run beside them at
  AGREE_DIVS for the agreement). A libcosim run that stops (a discarded step) or leaves
  the speed bound is "diverged" (model.analysis.coupling.from_histories).

Cells: "diverged" (model.analysis.coupling: a model breakdown, a non-finite value or |V| >
2 (V0 + g t_end)), "inaccurate" (e_V or e_F > 1 %, compare()'s definitions: max differences
relative to the reference's peak, F's samples within 2 steps of t* left out), "accurate",
"n/a" (the elastic cone's body lighter than its own shell, M < M_s = 0.0746 m_a(R):
model.FreeDrop refuses it). Ends with one line `SUMMARY {json}`: the smallest mass ratio
from which every larger one is stable at T_sc/100 for each scheme, and the corrected
schemes' errors at ratio 0.1, for each cone model; with libcosim also
libcosim_min_mass_ratio_stable_plain/_corrected (T_sc/100), ecco_error_at_ratio_0.1/_100
(with ECCO's number of steps and smallest/largest step) and the agreement with the python
master.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse                                                       # noqa: E402
import json                                                           # noqa: E402
import math                                                           # noqa: E402
import sys                                                            # noqa: E402
import tempfile                                                       # noqa: E402
import time                                                           # noqa: E402
from pathlib import Path                                              # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np                                                    # noqa: E402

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
# name: (scheme, extrapolate, force, added mass of the corrected body)
SCHEMES = {"plain": ("plain", 0, "F", "m_added"),
           "corrected_held": ("corrected", 0, "F", "m_added"),
           "corrected_linear": ("corrected", 1, "F", "m_added"),
           "plain_F_body": ("plain", 0, "F_body", "m_added"),
           # F_body extrapolated linearly; the interface mass (M41) with F_body
           "plain_F_body_linear": ("plain", 1, "F_body", "m_added"),
           "interface_held": ("corrected", 0, "F_body", "m_interface"),
           "interface_linear": ("corrected", 1, "F_body", "m_interface"),
           # each step repeated from saved states until body and cone agree (§5)
           "iterated": ("iterated", 0, "F", "m_added")}
SCHEMES_OF = {"rigid": ("plain", "corrected_held", "corrected_linear", "iterated"),
              "elastic": ("plain", "corrected_held", "corrected_linear", "plain_F_body",
                          "plain_F_body_linear", "interface_held", "interface_linear",
                          "iterated"),
              "libcosim": ("plain", "corrected", "ecco", "plain_linear", "interface",
                           "interface_linear")}
# the corrected variants the headline keys choose from (the best of them)
CORRECTED = ("corrected_held", "corrected_linear", "interface_held", "interface_linear",
             "iterated")
# the libcosim backend (the elastic cone as ConeFMU + DropBody): name -> (scheme, algorithm,
# DropBody's extrapolate). DropBody reads Pdot_e besides F: its plain exchange is the python
# "plain_F_body", its corrected one (M + m_added) V' = M g - (F_rest + Pdot_e) the python
# corrected exchange with force F_body ("corrected_F_body"); "interface" connects the cone's
# m_interface and F_rest_interface to the body's m_added and F_rest (M41)
LIB_SCHEMES = {"plain": ("plain", "fixed", 0), "corrected": ("corrected", "fixed", 0),
               "ecco": ("plain", "ecco", 0), "plain_linear": ("plain", "fixed", 1),
               "interface": ("corrected_interface", "fixed", 0),
               "interface_linear": ("corrected_interface", "fixed", 1)}
SCHEMES["corrected_F_body"] = ("corrected", 0, "F_body", "m_added")
AGREE_WITH = {"plain": "plain_F_body", "corrected": "corrected_F_body",
              "plain_linear": "plain_F_body_linear", "interface": "interface_held",
              "interface_linear": "interface_linear"}
LIB_RATIOS = (0.1, 0.5, 1.0, 2.0, 10.0, 100.0)
ECCO_DIVS = (100,)                           # ECCO's first step; it adapts from there
AGREE_DIVS = (100, 30)
QUICK_LIB_RATIOS, QUICK_LIB_DIVS = (0.1, 100.0), (100,)


# ------------------------------------------------------------------ backends
def python_backend(cone_params: dict, body_params: dict, step: float, t_end: float,
                   scheme: str, algorithm: str = "fixed_step") -> cp.Coupled:
    """model.analysis.coupling's Jacobi master: the fixed-step algorithm only."""
    if algorithm != "fixed_step":
        raise NotImplementedError(f"the python backend has no {algorithm!r} algorithm")
    name, extrapolate, force, added_mass = SCHEMES[scheme]
    return cp.coupled_drop(cone_params["cone"], body_params["mass"], step, t_end, name,
                           extrapolate=extrapolate, g=body_params["g"], z0=cone_params["z0"],
                           cone_model=cone_params["model"], n_modes=cone_params["n_modes"],
                           force=force, added_mass=added_mass)


def libcosim_backend():
    """conefmu.cosim (run_libcosim_many, build_fmus, drop_parameters), or None with the
    reason."""
    try:
        from conefmu import cosim
        import libcosimpy                                       # noqa: F401
    except ImportError as exc:
        return None, f"conefmu.cosim or libcosimpy not importable ({exc})"
    return cosim, ""


def _lib_jobs(cosim, fmus, cone, ratio, div, schemes, n_modes):
    """run_libcosim_many's jobs of one cell: name -> job (the elastic cone, n_modes)."""
    M = cp.mass_for_ratio(cone, ratio)
    out = {}
    for name in schemes:
        scheme, algorithm, extrapolate = LIB_SCHEMES[name]
        if algorithm == "ecco" and div not in ECCO_DIVS:
            continue
        c, b = cosim.drop_parameters(cone, mass=M, height=Z0, g=G, n_modes=n_modes,
                                     extrapolate=extrapolate)
        out[name] = {"cone_params": c, "body_params": b, "step": cone.T_sc / div,
                     "t_end": T_END * cone.T_sc, "scheme": scheme, "algorithm": algorithm,
                     "fmus": fmus}
    return out


def libcosim_study(cosim, fmus, ratios, divs, agree_divs=(), schemes=tuple(LIB_SCHEMES),
                   n_modes: int = 20) -> dict:
    """The elastic cone's cells through conefmu.cosim in libcosim: "plain" and "corrected"
    (fixed step) and "ecco" (power bond, starting at T_sc/div for div in ECCO_DIVS), each
    against the monolithic reference (n_modes, as the FMU) with compare/classify; a run
    that stops early or leaves the speed bound is "diverged" (cp.from_histories). One child
    process per ratio (fmus: built with N_max >= n_modes).
    For div in agree_divs also the python master of the same exchange (AGREE_WITH):
    agree_V = max |V_lib - V_py| / max |V_ref| over the steps both ran."""
    cone = model.Cone.case1()
    T = cone.T_sc
    cells = {}
    for ratio in ratios:
        M = cp.mass_for_ratio(cone, ratio)
        keys, jobs = [], []
        for div in divs:
            for name, job in _lib_jobs(cosim, fmus, cone, ratio, div, schemes,
                                       n_modes).items():
                keys.append((name, ratio, div))
                jobs.append(job)
        w0 = time.time()
        try:
            runs = cosim.run_libcosim_many(jobs)
        except RuntimeError as exc:   # libcosim ended the child: an FMU did not initialise
            raise RuntimeError(f"libcosim runs of M/m_a(R) = {ratio:g}: {exc}") from None
        wall = (time.time() - w0) / max(len(jobs), 1)
        refs = {}          # the reference at a fixed run's own times (libcosim's ns clock)
        for key, job, lib in zip(keys, jobs, runs, strict=True):
            name, _, div = key
            algorithm = job["algorithm"]
            if len(lib.t) == 0:
                # the cone starts Z0 above the water: no exchange diverges in its first
                # step, a refused first step is a set-up error (e.g. n_modes > the FMU's
                # N_max), not a cell of the map
                raise RuntimeError(f"libcosim {name} at M/m_a(R) = {ratio:g}, T_sc/{div}: "
                                   f"no step made ({lib.status}); check the FMUs' set-up "
                                   f"(N = {n_modes})")
            run = cp.from_histories(cone, M, lib.t, lib.V, lib.z, lib.F, g=G, z0=Z0,
                                    stopped="" if lib.ok else lib.status,
                                    t_end=T_END * T if algorithm == "fixed" else None)
            ref = None
            if algorithm == "fixed":
                times = run.t if not run.diverged else \
                    np.arange(round(T_END * div) + 1) * (round(T / div * 1e9) / 1e9)
                if div not in refs or not np.array_equal(refs[div]["t"], times):
                    refs[div] = cp.reference_drop(cone, M, times, g=G, z0=Z0,
                                                  n_modes=n_modes)
                ref = refs[div]
            elif not run.diverged:
                ref = cp.reference_drop(cone, M, run.t, g=G, z0=Z0, n_modes=n_modes)
            err = cp.compare(run, ref)
            cell = {"class": cp.classify(run, err, TOL), **err, "reason": run.reason,
                    "cpu": wall}
            if algorithm == "ecco":
                h = np.diff(np.r_[0.0, lib.t])
                cell.update(steps=len(lib.t), h_min_T_sc=float(h.min() / T),
                            h_max_T_sc=float(h.max() / T))
            if div in agree_divs and name in AGREE_WITH:
                # the python master at libcosim's step (whole ns: T_sc/100 = 16159 ns is
                # 6.5e-7 longer than T_sc/100, which alone moves F by 3e-5 near contact)
                h = round(T / div * 1e9) / 1e9
                py = python_backend({"cone": cone, "z0": Z0, "model": "elastic",
                                     "n_modes": n_modes}, {"mass": M, "g": G}, h,
                                    round(T_END * div) * h, AGREE_WITH[name])
                n = min(np.isfinite(py.V).sum(), np.isfinite(run.V).sum())
                cell["agree_V"] = float(np.abs(py.V[:n] - run.V[:n]).max()
                                        / np.abs(refs[div]["V"]).max())
                cell["agree_F"] = float(np.abs(py.F[:n] - run.F[:n]).max()
                                        / np.abs(refs[div]["F"]).max())
                cell["python_class"] = cp.classify(py, cp.compare(py, refs[div]), TOL)
            cells[key] = cell
            extra = (f"  {cell['steps']} steps, h/T_sc {cell['h_min_T_sc']:.4f}.."
                     f"{cell['h_max_T_sc']:.4f}" if "steps" in cell else "")
            if "agree_V" in cell:
                extra += (f"  vs python {AGREE_WITH[name]}: dV {cell['agree_V']:.1e} dF "
                          f"{cell['agree_F']:.1e} ({cell['python_class']})")
            print(f"libcosim {name:10s} M/m_a(R) = {ratio:6g}  h = T_sc/{div:<5d} "
                  f"{cell['class']:10s} e_V {cell['e_V']:.2e}  e_F {cell['e_F']:.2e}  "
                  f"wall {wall:5.1f} s/run{extra}  {run.reason[:60]}", flush=True)
    return cells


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
                if run.iterations is not None and not run.diverged:
                    cells[(s, ratio, div)]["iterations"] = float(run.iterations.mean())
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


# cpu: a python run's CPU time [s]; for a libcosim cell the wall time per run of its batch
# (the child's CPU is not the bench's)
CELL_FIELDS = ("class", "e_V", "e_F", "e_F_all", "reason", "cpu", "steps", "h_min_T_sc",
               "h_max_T_sc", "agree_V", "agree_F", "python_class", "iterations")


def load_cells(path: Path) -> dict:
    """{cone: (cells, ratios, divs)} from a --cells file (None errors: diverged, inf)."""
    out = {}
    for row in json.loads(path.read_text()):
        cells, ratios, divs = out.setdefault(row["cone"], ({}, set(), set()))
        cell = {k: row[k] for k in CELL_FIELDS if k in row}
        for k in ("e_V", "e_F", "e_F_all"):
            if cell.get(k) is None and cell["class"] != "n/a":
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
        if not any(k[0] == s for k in cells):
            continue                     # a scheme not run
        lines.append(f"\n{cone_model} cone, {s}: max(e_V, e_F), D diverged, bold within "
                     f"{TOL:g}\n")
        lines.append("| h \\ M/m_a(R) | " + " | ".join(f"{r:g}" for r in ratios) + " |")
        lines.append("|---" * (len(ratios) + 1) + "|")
        for d in divs:
            if not any((s, r, d) in cells for r in ratios):
                continue                 # a step not run (ECCO: only its first steps)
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
    models = [cm for cm in ("rigid", "elastic", "libcosim") if cm in results]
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
        grid = [[colour[cells.get((s, r, d), {"class": "n/a"})["class"]] for r in ratios]
                for d in divs]
        ax.imshow(grid, cmap=cmap, vmin=0, vmax=3, aspect="auto", origin="lower")
        ax.set_xticks(range(len(ratios)), [f"{r:g}" for r in ratios], rotation=90,
                      fontsize=7)
        ax.set_yticks(range(len(divs)), [f"T/{d}" for d in divs], fontsize=7)
        ax.set_title(f"{cm}: {s}" + (" (adaptive, from its first step)" if s == "ecco" else ""),
                     fontsize=8)
        ax.set_xlabel("M / m_a(R)", fontsize=7)
    for row in axes:
        row[0].set_ylabel("communication step (T = T_sc)", fontsize=7)
    handles = [plt.Rectangle((0, 0), 1, 1, color=cmap(i)) for i in range(4)]
    fig.legend(handles, list(colour), loc="lower center", ncol=4, fontsize=8)
    fig.suptitle("Partitioned coupled drop (case 1, 0 < t <= 3 T_sc; libcosim: ConeFMU + "
                 "DropBody): diverged / > 1 % on V or F / within 1 %", fontsize=9)
    fig.tight_layout(rect=(0, 0.05, 1, 0.96))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    print(f"figure: {path}")


def python_summary(cells, ratios, schemes) -> dict:
    s = {}
    for name in schemes:
        s[f"min_mass_ratio_stable_{name}"] = min_stable_ratio(cells, name, ratios, 100)
    for name in (n for n in CORRECTED if n in schemes):
        c = cells.get((name, 0.1, 100), {})
        s[f"{name}_error_at_ratio_0.1"] = {"e_V": finite(c.get("e_V")),
                                           "e_F": finite(c.get("e_F")),
                                           "class": c.get("class"),
                                           **({"iterations": c["iterations"]}
                                              if "iterations" in c else {})}
    c100 = {name: cells.get((name, 100.0, 100), {}) for name in schemes}
    s["error_at_ratio_100"] = {k: {"e_V": finite(v.get("e_V")), "e_F": finite(v.get("e_F"))}
                               for k, v in c100.items()}
    return s


def libcosim_summary(cells, ratios) -> dict:
    """The libcosim block: the smallest stable ratios at T_sc/100, the errors at 0.1 and
    100, ECCO's cells (its steps), and the agreement with the python master."""
    names = [n for n in SCHEMES_OF["libcosim"] if any(k[0] == n for k in cells)]
    s = {f"min_mass_ratio_stable_{n}": min_stable_ratio(cells, n, ratios, 100)
         for n in names}
    for name in names:
        for r in (0.1, 100.0):
            c = cells.get((name, r, 100), {})
            s[f"{name}_error_at_ratio_{r:g}"] = {
                "e_V": finite(c.get("e_V")), "e_F": finite(c.get("e_F")),
                "class": c.get("class"),
                **{k: c[k] for k in ("steps", "h_min_T_sc", "h_max_T_sc") if k in c}}
    for name, py in AGREE_WITH.items():
        both = [c for (n, _, _), c in cells.items() if n == name and "agree_V" in c]
        ok = [c for c in both if c["class"] != "diverged" and c["python_class"] != "diverged"]
        s[f"agreement_{name}_vs_python_{py}"] = {
            "cells": len(both),
            "same_class": sum(c["class"] == c["python_class"] for c in both),
            "max_dV_both_ok": max((c["agree_V"] for c in ok), default=None),
            "max_dF_both_ok": max((c["agree_F"] for c in ok), default=None)}
    return s


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="a CI-sized subset")
    ap.add_argument("--backend", default="auto", choices=("auto", "python", "libcosim"),
                    help="python: model.analysis.coupling only; libcosim: the elastic "
                         "cone's cells in libcosim only (with the python master's agreement); "
                         "auto: both if conefmu.cosim and libcosimpy import")
    ap.add_argument("--cone", default="both", choices=("both", "rigid", "elastic"))
    ap.add_argument("--figure", type=Path, default=None,
                    help="where to write the map (default: docs/figures/"
                         "coupling_stability.png unless --quick or --backend libcosim)")
    ap.add_argument("--cells", type=Path, default=None,
                    help="write every cell (class, errors, reason, CPU) to this JSON file")
    ap.add_argument("--from-cells", type=Path, default=None, nargs="+",
                    help="no runs: the summary, tables and figure of --cells files")
    ap.add_argument("--schemes", nargs="+", default=None,
                    help="run these schemes only (names of SCHEMES_OF; merge the --cells "
                         "files of several runs with --from-cells)")
    ap.add_argument("--lib-ratios", type=float, nargs="+", default=None,
                    help=f"the libcosim cells' mass ratios (default {LIB_RATIOS}; split the "
                         "grid over processes, then --from-cells the files)")
    args = ap.parse_args(argv)
    cosim, why = libcosim_backend()
    if args.backend == "libcosim" and cosim is None:
        print(f"libcosim backend unavailable: {why}")
        return 2
    use_python = args.backend in ("auto", "python")
    # auto --quick stays CI-sized: the libcosim quick subset costs ~40 s (ECCO's small steps)
    use_lib = (args.backend == "libcosim" or (args.backend == "auto" and cosim is not None
                                              and not args.quick)) and args.cone != "rigid"
    if cosim is None and args.backend == "auto":
        print(f"backend: python (model.analysis.coupling); libcosim and ECCO not run: {why}")
    models = (("rigid", "elastic") if args.cone == "both" else (args.cone,)) \
        if use_python else ()
    if use_lib:
        models += ("libcosim",)
    summary = {"backend": "+".join(m for m, on in (("python", use_python),
                                                  ("libcosim", use_lib)) if on),
               "ecco": None, "t_end_T_sc": T_END, "z0": Z0, "tol": TOL}
    loaded = {}
    for f in args.from_cells or ():
        for cm, (c, r, d) in load_cells(f).items():      # files of one cone merge
            c0, r0, d0 = loaded.get(cm, ({}, (), ()))
            loaded[cm] = ({**c0, **c}, tuple(sorted(set(r0) | set(r))),
                          tuple(sorted(set(d0) | set(d), reverse=True)))
    if loaded:
        models = tuple(cm for cm in ("rigid", "elastic", "libcosim") if cm in loaded)
    results = {}

    def chosen(cm):
        return tuple(n for n in SCHEMES_OF[cm] if args.schemes is None or n in args.schemes)
    for cm in models:
        if loaded:
            cells, ratios, divs = loaded[cm]
        elif cm == "libcosim":
            ratios = QUICK_LIB_RATIOS if args.quick else (args.lib_ratios or LIB_RATIOS)
            divs = QUICK_LIB_DIVS if args.quick else DIVS
            with tempfile.TemporaryDirectory(prefix="coupling_fmus_") as tmp:
                fmus = cosim.build_fmus(Path(tmp), n_max=20)
                cells = libcosim_study(cosim, fmus, ratios, divs, schemes=chosen(cm),
                                       agree_divs=() if args.quick else AGREE_DIVS)
        else:
            ratios = QUICK_RATIOS[cm] if args.quick else RATIOS[cm]
            divs = QUICK_DIVS[cm] if args.quick else DIVS
            cells = study(cm, python_backend, ratios, divs, chosen(cm))
        results[cm] = (cells, ratios, divs)
        print(markdown(cm, cells, ratios, divs))
        ran = tuple(n for n in SCHEMES_OF[cm] if any(k[0] == n for k in cells))
        summary[cm] = (libcosim_summary(cells, ratios) if cm == "libcosim" else
                       python_summary(cells, ratios, ran))
    pythons = [cm for cm in models if cm != "libcosim"]
    if pythons:
        # the headline keys the issue asks for: ConeFMU's (elastic) cone if it ran, the
        # better of the two corrected variants
        head = summary.get("elastic") or summary[pythons[0]]
        summary["headline_cone"] = "elastic" if "elastic" in summary else pythons[0]
        summary["min_mass_ratio_stable_plain"] = head.get("min_mass_ratio_stable_plain")
        cands = [head.get(f"min_mass_ratio_stable_{n}") for n in CORRECTED]
        cands = [r for r in cands if r is not None]
        summary["min_mass_ratio_stable_corrected"] = min(cands) if cands else None
        errs = [dict(head[f"{n}_error_at_ratio_0.1"], scheme=n)
                for n in CORRECTED if f"{n}_error_at_ratio_0.1" in head]
        finite_errs = [e for e in errs if e["e_V"] is not None]
        summary["corrected_error_at_ratio_0.1"] = (
            min(finite_errs, key=lambda e: max(e["e_V"], e["e_F"])) if finite_errs
            else errs[0])
        if "rigid" in summary and summary["headline_cone"] != "rigid":
            r = summary["rigid"]
            # (absent when --schemes left the scheme out)
            summary["rigid_min_mass_ratio_stable_plain"] = r.get("min_mass_ratio_stable_plain")
            summary["rigid_corrected_linear_error_at_ratio_0.1"] = \
                r.get("corrected_linear_error_at_ratio_0.1")
    if "libcosim" in summary:
        lib = summary["libcosim"]
        for n in SCHEMES_OF["libcosim"]:
            if f"min_mass_ratio_stable_{n}" in lib and n != "ecco":
                summary[f"libcosim_min_mass_ratio_stable_{n}"] = \
                    lib[f"min_mass_ratio_stable_{n}"]
        if "ecco_error_at_ratio_0.1" in lib:
            summary["ecco"] = {f"ratio_{r:g}": lib[f"ecco_error_at_ratio_{r:g}"]
                               for r in (0.1, 100.0)}
            summary["ecco_error_at_ratio_0.1"] = lib["ecco_error_at_ratio_0.1"]
            summary["ecco_error_at_ratio_100"] = lib["ecco_error_at_ratio_100"]
    if args.cells is not None:
        rows = [{"cone": cm, "scheme": k[0], "ratio": k[1], "div": k[2],
                 **{f: (finite(v[f]) if isinstance(v.get(f), float) else v.get(f))
                    for f in CELL_FIELDS if f in v}}
                for cm, (cells, _, _) in results.items() for k, v in cells.items()]
        args.cells.write_text(json.dumps(rows, indent=0))
        print(f"cells: {args.cells}")
    fig_path = args.figure
    if fig_path is None and not args.quick and use_python:
        fig_path = ROOT / "docs" / "figures" / "coupling_stability.png"
    if fig_path is not None:
        figure(results, fig_path)
    print("SUMMARY " + json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
