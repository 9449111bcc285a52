"""`conefmu simulate`: run one water entry and write its time histories to CSV, optionally with
the paper's figures 6-12 (Khabakhpasheva & Korobkin, water entry of an elastic conical shell).

    conefmu simulate [cone options] [--n-modes 20] [--method radau] [--rtol 1e-9]
                     [--t-end T] [--n-times 601] [--gauges 0.25 0.5 0.75 0.95]
                     [--out out/simulate.csv] [--plot DIR]

The CSV has one row per output time and the columns
    t [s], a [m], F [N], stage [1], b1 [m] .. bN [m],
    then per gauge x = g R: w@x=gR [m] and eps_xx_inner, eps_xx_outer, eps_tt_inner,
    eps_tt_outer @x=gR [1]  (tension-positive physical strains; "inner" is the dry upper
    surface, "outer" the wetted lower one; NOTES erratum 3).
F is the exact force 2 pi (a B + sum b''_n f_n(a)) rho V^2 R^2 / sin(beta) (NOTES erratum 1).
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

import numpy as np

import model
from model import Cone, SolverError, WagnerBreakdown, simulate
from model.integrate import DEFAULT_RTOL
from model.solver import MODELS

from ._common import CliError, add_cone_arguments, cone_from_args, positive_int

__all__ = ["add_arguments", "run", "csv_columns", "DEFAULT_GAUGES", "GAUGE_STRAINS", "HELP"]

HELP = ("run one water entry (default case 2, V = 12 m/s): CSV of t, a, F, b_n and gauge "
        "strains (out/simulate.csv); --plot DIR for the paper's figures 6-12")

DEFAULT_GAUGES = (0.25, 0.5, 0.75, 0.95)
GAUGE_STRAINS = ("xx_inner", "xx_outer", "tt_inner", "tt_outer")


# ------------------------------------------------------------------------------ options
def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_cone_arguments(parser)
    run = parser.add_argument_group("solver")
    run.add_argument("--n-modes", type=positive_int, default=20, metavar="N",
                     help=f"number of plate modes, 1..{model.N_MAX} (default 20)")
    run.add_argument("--method", choices=sorted(model.METHODS), default=model.DEFAULT_METHOD,
                     help=f"impact-stage integrator (default {model.DEFAULT_METHOD}); "
                          "'paper-rk4' is the paper's fixed-step RK4 in a")
    run.add_argument("--rtol", type=float, default=DEFAULT_RTOL,
                     help="relative tolerance of the error-controlled methods (default 1e-9)")
    run.add_argument("--da", type=float, default=1e-4,
                     help="step in a/R of paper-rk4 (default 1e-4)")
    run.add_argument("--model", choices=MODELS, default="shell",
                     help="'shell' (the conical shell, default), 'plate' (Scolan's plate, "
                          "delta = 0), or the references of model.Solver where available "
                          "('quasistatic': rigid-cone load on the static shell; 'rigid')")
    out = parser.add_argument_group("output")
    out.add_argument("--t-end", type=float, default=None, metavar="T",
                     help="end time [s] (default 3 T_sc = 3 R sin(beta) / V)")
    out.add_argument("--n-times", type=positive_int, default=601, metavar="K",
                     help="number of output times, evenly spaced in [0, t_end] (default 601)")
    out.add_argument("--gauges", type=float, nargs="+", default=list(DEFAULT_GAUGES),
                     metavar="X/R", help="strain-gauge positions along the generator, as "
                     "fractions of R in (0, 1] (default 0.25 0.5 0.75 0.95)")
    out.add_argument("--out", default="out/simulate.csv", metavar="FILE.csv",
                     help="CSV file to write (default out/simulate.csv)")
    out.add_argument("--plot", metavar="DIR",
                     help="write PNGs equivalent to the paper's figures 6-12 into DIR")


def _gauge_label(g: float) -> str:
    return f"{g:.2f}" if abs(round(g, 2) - g) < 1e-12 else f"{g:g}"


def csv_columns(n_modes: int, gauges) -> list[str]:
    cols = ["t [s]", "a [m]", "F [N]", "stage [1]"] + [f"b{n} [m]" for n in range(1, n_modes + 1)]
    for g in gauges:
        at = f"@x={_gauge_label(g)}R"
        cols.append(f"w{at} [m]")
        cols += [f"eps_{name}{at} [1]" for name in GAUGE_STRAINS]
    return cols


def _check(args, cone: Cone):
    if args.n_modes > model.N_MAX:
        raise CliError(f"--n-modes must be at most {model.N_MAX}, got {args.n_modes}")
    if args.n_times < 2:
        raise CliError(f"--n-times must be at least 2, got {args.n_times}")
    bad = [g for g in args.gauges if not (math.isfinite(g) and 0.0 < g <= 1.0)]
    if bad:
        raise CliError(f"--gauges must be fractions of R in (0, 1], got {bad[0]:g}")
    if args.t_end is not None and not (math.isfinite(args.t_end) and args.t_end > 0):
        raise CliError(f"--t-end must be a finite time > 0 s, got {args.t_end:g}")
    if args.method == "paper-rk4":
        if not (0.0 < args.da <= 0.1):
            raise CliError(f"--da must be in (0, 0.1], got {args.da:g}")
        return {"method": args.method, "da": args.da, "model": args.model}
    if not (1e-13 <= args.rtol < 0.1):
        raise CliError(f"--rtol must be in [1e-13, 0.1), got {args.rtol:g}")
    return {"method": args.method, "rtol": args.rtol, "model": args.model}


# -------------------------------------------------------------------------------- run
def run(args: argparse.Namespace) -> int:
    """Run the case, write the CSV (and the figures), print a summary."""
    cone = cone_from_args(args)
    options = _check(args, cone)
    t_end = 3.0 * cone.T_sc if args.t_end is None else args.t_end
    t = np.linspace(0.0, t_end, args.n_times)
    gauges = np.array(args.gauges, dtype=float)
    try:
        res = simulate(cone, args.n_modes, t_end=t_end, t_eval=t, **options)
    except (WagnerBreakdown, SolverError) as exc:
        print(f"conefmu simulate: error: the run stopped: {exc}", file=sys.stderr)
        return 1

    w = res.w(gauges * cone.R)
    strains = res.strains(gauges * cone.R)
    table = [res.t, res.a, res.F, res.stage.astype(float)] + list(res.b.T)
    for k in range(len(gauges)):
        table.append(w[:, k])
        table += [strains[name][:, k] for name in GAUGE_STRAINS]
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(csv_columns(args.n_modes, gauges))
        for row in np.column_stack(table):
            writer.writerow([f"{row[0]:.12g}", *(f"{v:.12g}" for v in row[1:3]),
                             str(int(row[3])), *(f"{v:.12g}" for v in row[4:])])

    out = sys.stdout
    print(f"Cone: h = {cone.h:g} m, beta = {math.degrees(cone.beta):g} deg, V = {cone.V:g} m/s, "
          f"R = {cone.R:g} m; {args.model}, N = {args.n_modes}, method {args.method}", file=out)
    print(f"      T_sc = {cone.T_sc * 1e3:.4g} ms, rigid wetting time pi/4 T_sc = "
          f"{cone.T_impact * 1e3:.4g} ms", file=out)
    if res.t_star is not None:
        print(f"end of the impact stage t* = {res.t_star * 1e3:.6g} ms "
              f"({res.t_star / cone.T_sc:.6g} T_sc)", file=out)
    else:
        print(f"the impact stage lasts beyond t_end = {t_end * 1e3:.6g} ms", file=out)
    i = int(np.argmax(res.F))
    print(f"max F = {res.F[i] / 1e3:.6g} kN at t = {res.t[i] * 1e3:.4g} ms; "
          f"max |w| = {res.w_max().max() * 1e3:.6g} mm", file=out)
    for k, g in enumerate(gauges):
        peaks = ", ".join(f"{name} {np.abs(strains[name][:, k]).max() * 1e6:.4g}"
                          for name in GAUGE_STRAINS)
        print(f"  gauge x = {_gauge_label(g)} R: max |strain| [microstrain]: {peaks}", file=out)
    print(f"wrote {path} ({len(res.t)} times, {len(table)} columns)", file=out)
    if args.plot:
        from .figures import plot_figures
        files = plot_figures(res, args.plot, options)
        print(f"wrote {len(files)} figures in {args.plot}/: "
              + ", ".join(Path(f).name for f in files), file=out)
    return 0


