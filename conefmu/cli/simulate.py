"""`conefmu simulate`: run one water entry and write its time histories to CSV, optionally with
the paper's figures 6-12 (Khabakhpasheva & Korobkin, water entry of an elastic conical shell).

    conefmu simulate [cone options] [--n-modes 20] [--method radau] [--rtol 1e-9]
                     [--t-end T] [--n-times 601] [--gauges 0.25 0.5 0.75 0.95]
                     [--out out/simulate.csv] [--plot DIR]
                     [--drop-mass M [--gravity 9.81] | --speed-csv FILE] [--z0 H]

The CSV has one row per output time and the columns
    t [s], a [m], F [N], stage [1], b1 [m] .. bN [m],
    then per gauge x = g R: w@x=gR [m] and eps_xx_inner, eps_xx_outer, eps_tt_inner,
    eps_tt_outer @x=gR [1]  (tension-positive physical strains; "inner" is the dry upper
    surface, "outer" the wetted lower one; NOTES erratum 3).
F is the exact force 2 pi (a B + sum b''_n f_n(a)) rho V^2 R^2 / sin(beta) (NOTES erratum 1).

The entry motion (issue 13) is the paper's constant speed V unless one of
    --drop-mass M     a free drop of the whole body (frame and shell) of mass M [kg] under
                      --gravity g [m/s2] (default 9.81), starting at speed V;
    --speed-csv FILE  a prescribed speed: a CSV with a header row and the columns t [s] and
                      V [m/s] (downward positive), from t <= 0 to past the end of the run;
and --z0 H [m] starts the vertex H above the free surface (default 0: contact at t = 0).
With a motion the CSV has four more columns at its end: V [m/s] (body speed, downward),
z [m] (vertex depth below the undisturbed surface), acc [m/s2] (dV/dt) and m_added [kg]
(the wetted disc's added mass 4 rho a^3 / 3, a the wetted radius [m]; docs/physics.md M12a).
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

import numpy as np

import model
from model import Cone, FreeDrop, PrescribedSpeed, SolverError, WagnerBreakdown, simulate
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
    motion = parser.add_argument_group("entry motion (default: the constant speed --V)")
    which = motion.add_mutually_exclusive_group()
    which.add_argument("--drop-mass", type=float, default=None, metavar="M",
                       help="free drop of the whole body (frame and shell) of mass M [kg], "
                            "starting at the speed --V")
    which.add_argument("--speed-csv", default=None, metavar="FILE.csv",
                       help="prescribed speed: CSV with header and columns t [s], V [m/s] "
                            "(downward positive), covering the whole run")
    motion.add_argument("--gravity", type=float, default=None, metavar="G",
                        help="gravity of --drop-mass [m/s2] (default 9.81)")
    motion.add_argument("--z0", type=float, default=0.0, metavar="H",
                        help="height of the vertex above the free surface at t = 0 [m] "
                             "(default 0)")
    out = parser.add_argument_group("output")
    out.add_argument("--t-end", type=float, default=None, metavar="T",
                     help="end time [s] (default 3 T_sc = 3 R sin(beta) / V, or the last "
                          "time of --speed-csv if earlier)")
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


MOTION_COLUMNS = ("V [m/s]", "z [m]", "acc [m/s2]", "m_added [kg]")


def csv_columns(n_modes: int, gauges, motion: bool = False) -> list[str]:
    cols = ["t [s]", "a [m]", "F [N]", "stage [1]"] + [f"b{n} [m]" for n in range(1, n_modes + 1)]
    for g in gauges:
        at = f"@x={_gauge_label(g)}R"
        cols.append(f"w{at} [m]")
        cols += [f"eps_{name}{at} [1]" for name in GAUGE_STRAINS]
    return cols + list(MOTION_COLUMNS) if motion else cols


def read_speed_csv(path: str) -> PrescribedSpeed:
    """PrescribedSpeed from a CSV with a header row and the columns t [s], V [m/s]."""
    try:
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise CliError(f"--speed-csv: cannot read {path}: {exc.strerror}") from None
    if len(rows) < 3:
        raise CliError(f"--speed-csv: {path} needs a header row and at least two rows of "
                       "t [s], V [m/s]")
    data = []
    for line, row in enumerate(rows[1:], start=2):
        if not row or all(not cell.strip() for cell in row):
            continue
        try:
            data.append((float(row[0]), float(row[1])))
        except (ValueError, IndexError):
            raise CliError(f"--speed-csv: {path} line {line}: expected two numbers "
                           f"t [s], V [m/s], got {','.join(row)!r}") from None
    t, V = np.array(data).T
    try:
        return PrescribedSpeed(t, V)
    except (ValueError, TypeError) as exc:
        raise CliError(f"--speed-csv: {path}: {exc}") from None


def _motion(args, cone: Cone):
    """The model.Motion of the options, or None for the constant speed."""
    if not (math.isfinite(args.z0) and args.z0 >= 0):
        raise CliError(f"--z0 must be a finite height >= 0 m, got {args.z0:g}")
    if args.gravity is not None and args.drop_mass is None:
        raise CliError("--gravity goes with --drop-mass")
    if args.drop_mass is not None:
        g = 9.81 if args.gravity is None else args.gravity
        try:
            motion = FreeDrop(args.drop_mass, g=g)
            motion.bind(cone, args.z0)
        except ValueError as exc:
            text = str(exc)
            flag = "--gravity" if text.startswith("g ") else "--drop-mass"
            raise CliError(f"{flag}: {text}") from None
        return motion
    if args.speed_csv is not None:
        return read_speed_csv(args.speed_csv)
    return None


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
        options = {"method": args.method, "da": args.da, "model": args.model}
    else:
        if not (1e-13 <= args.rtol < 0.1):
            raise CliError(f"--rtol must be in [1e-13, 0.1), got {args.rtol:g}")
        options = {"method": args.method, "rtol": args.rtol, "model": args.model}
    motion = _motion(args, cone)
    if motion is not None or args.z0 > 0:
        options.update(motion=motion, z0=args.z0)
    return options


# -------------------------------------------------------------------------------- run
def run(args: argparse.Namespace) -> int:
    """Run the case, write the CSV (and the figures), print a summary."""
    cone = cone_from_args(args)
    options = _check(args, cone)
    t_end = 3.0 * cone.T_sc if args.t_end is None else args.t_end
    motion = options.get("motion")
    if args.t_end is None and isinstance(motion, PrescribedSpeed):
        t_end = min(t_end, float(motion.samples[0][-1]))     # the samples end the run
    t = np.linspace(0.0, t_end, args.n_times)
    gauges = np.array(args.gauges, dtype=float)
    try:
        res = simulate(cone, args.n_modes, t_end=t_end, t_eval=t, **options)
    except ValueError as exc:           # a motion the solver cannot take (e.g. paper-rk4)
        raise CliError(str(exc)) from None
    except (WagnerBreakdown, SolverError) as exc:
        print(f"conefmu simulate: error: the run stopped: {exc}", file=sys.stderr)
        return 1

    w = res.w(gauges * cone.R)
    strains = res.strains(gauges * cone.R)
    table = [res.t, res.a, res.F, res.stage.astype(float)] + list(res.b.T)
    for k in range(len(gauges)):
        table.append(w[:, k])
        table += [strains[name][:, k] for name in GAUGE_STRAINS]
    moving = "motion" in options
    if moving:
        table += [res.V, res.z, res.acc, res.m_added]
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(csv_columns(args.n_modes, gauges, moving))
        for row in np.column_stack(table):
            writer.writerow([f"{row[0]:.12g}", *(f"{v:.12g}" for v in row[1:3]),
                             str(int(row[3])), *(f"{v:.12g}" for v in row[4:])])

    out = sys.stdout
    print(f"Cone: h = {cone.h:g} m, beta = {math.degrees(cone.beta):g} deg, V = {cone.V:g} m/s, "
          f"R = {cone.R:g} m; {args.model}, N = {args.n_modes}, method {args.method}", file=out)
    print(f"      T_sc = {cone.T_sc * 1e3:.4g} ms, rigid wetting time pi/4 T_sc = "
          f"{cone.T_impact * 1e3:.4g} ms", file=out)
    if moving:
        what = (f"free drop of M = {args.drop_mass:g} kg" if args.drop_mass is not None else
                f"prescribed speed from {args.speed_csv}" if args.speed_csv else
                "constant speed")
        print(f"      motion: {what}, z0 = {args.z0:g} m; body speed at t_end "
              f"{res.V[-1]:.6g} m/s", file=out)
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


