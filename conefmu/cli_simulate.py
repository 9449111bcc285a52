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
from model import Cone, SolverError, WagnerBreakdown, rigid_cone, simulate

__all__ = ["add_simulate_arguments", "cmd_simulate", "csv_columns", "plot_figures",
           "DEFAULT_GAUGES", "GAUGE_STRAINS"]

DEFAULT_GAUGES = (0.25, 0.5, 0.75, 0.95)
GAUGE_STRAINS = ("xx_inner", "xx_outer", "tt_inner", "tt_outer")
SNAPSHOT_A = tuple(round(0.1 * j, 1) for j in range(1, 10))    # a/R of figs 7-9, 11-12 (< 1)
STRAIN_A = (0.3, 0.6, 0.9)                                      # fig. 9
PRESSURE_A = (0.2, 0.4, 0.6, 0.8, 1.0)                          # figs 11-12
HISTORY_X = (0.5, 0.75)                                         # fig. 10


# ------------------------------------------------------------------------------ options
def add_simulate_arguments(parser: argparse.ArgumentParser) -> None:
    from conefmu.cli import _positive_int, add_cone_arguments

    add_cone_arguments(parser)
    run = parser.add_argument_group("solver")
    run.add_argument("--n-modes", type=_positive_int, default=20, metavar="N",
                     help=f"number of plate modes, 1..{model.N_MAX} (default 20)")
    run.add_argument("--method", choices=sorted(model.METHODS), default=model.DEFAULT_METHOD,
                     help=f"impact-stage integrator (default {model.DEFAULT_METHOD}); "
                          "'paper-rk4' is the paper's fixed-step RK4 in a")
    run.add_argument("--rtol", type=float, default=model.integrators.DEFAULT_RTOL,
                     help="relative tolerance of the error-controlled methods (default 1e-9)")
    run.add_argument("--da", type=float, default=1e-4,
                     help="step in a/R of paper-rk4 (default 1e-4)")
    run.add_argument("--model", choices=model.solver.MODELS, default="shell",
                     help="'shell' (the conical shell, default), 'plate' (Scolan's plate, "
                          "delta = 0), or the references of model.Solver where available "
                          "('quasistatic': rigid-cone load on the static shell; 'rigid')")
    out = parser.add_argument_group("output")
    out.add_argument("--t-end", type=float, default=None, metavar="T",
                     help="end time [s] (default 3 T_sc = 3 R sin(beta) / V)")
    out.add_argument("--n-times", type=_positive_int, default=601, metavar="K",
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
    from conefmu.cli import CliError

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
def cmd_simulate(args: argparse.Namespace) -> int:
    """Run the case, write the CSV (and the figures), print a summary."""
    from conefmu.cli import cone_from_args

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
        files = plot_figures(res, args.plot, options)
        print(f"wrote {len(files)} figures in {args.plot}/: "
              + ", ".join(Path(f).name for f in files), file=out)
    return 0


# ------------------------------------------------------------------------------ figures
def _snapshots(res, targets, options):
    """A Result at the instants where a(t) = target R (targets < 1, impact stage), found by
    Newton's method on t with a'(t) from the solver: the labels are a/R to about 1e-9."""
    cone, n_modes = res.cone, res.n_modes
    targets = np.asarray(sorted(targets), float)
    impact = res.stage == 1
    # first guess: t(a) interpolated from the output grid (a(t*) = R)
    t_known = np.append(res.t[impact], res.t_star)
    a_known = np.append(res.a[impact], cone.R) / cone.R
    t = np.interp(targets, a_known, t_known)
    snap = None
    for _ in range(4):
        t = np.clip(np.sort(t), 0.0, res.t_star * (1 - 1e-12))
        snap = simulate(cone, n_modes, t_eval=t, **options)
        gap = targets - snap.a / cone.R
        if np.abs(gap).max() < 1e-9:
            break
        t = t + gap * cone.R / np.maximum(snap.adot, 1e-300)
    return snap


def _figure(nrows, ncols, size):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axes


def _title(res, extra=""):
    cone = res.cone
    label = {"shell": "conical shell", "plate": "plate (delta = 0)",
             "quasistatic": "quasi-static shell", "rigid": "rigid cone"}.get(res.solver.model,
                                                                               res.solver.model)
    return (f"{label}: h = {cone.h * 1e3:g} mm, beta = {math.degrees(cone.beta):g} deg, "
            f"V = {cone.V:g} m/s, R = {cone.R:g} m, N = {res.n_modes}" + extra)


def plot_figures(res, directory, options) -> list[str]:
    """PNGs equivalent to the paper's figures 6-12 (and the force) from a run `res`."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    files = []
    has_star = res.t_star is not None and res.t_star <= res.t[-1]

    def save(fig, name):
        path = directory / name
        fig.savefig(path, dpi=110)
        files.append(str(path))

    cone = res.cone
    ms = res.t * 1e3
    T_sc = cone.T_sc

    def mark_star(ax, scale=1e3):
        if has_star:
            ax.axvline(res.t_star * scale, color="0.6", lw=0.8, ls=":")

    # fig. 6: a(t) with the rigid cone, b_1..b_3(t)
    fig, axes = _figure(2, 2, (10, 7))
    ax = axes[0, 0]
    rigid = rigid_cone(cone, res.t)
    ax.plot(ms, res.a * 1e3, color="tab:red", lw=1.6, label="elastic")
    ax.plot(ms, rigid["a"] * 1e3, "k--", lw=1.0, label=r"rigid cone $4Vt/(\pi\sin\beta)$")
    ax.set_ylabel("a [mm]")
    ax.set_title("(a) radius of the wetted part", loc="left")
    ax.legend(loc="lower right", fontsize=8)
    for n, ax in zip((1, 2, 3), (axes[0, 1], axes[1, 0], axes[1, 1]), strict=True):
        if n <= res.n_modes:
            ax.plot(ms, res.b[:, n - 1] * 1e3, color="tab:red", lw=1.4)
        ax.axhline(0.0, color="0.8", lw=0.8)
        ax.set_ylabel(f"$b_{n}$ [mm]")
        ax.set_title(f"({'abcd'[n]}) modal amplitude $b_{n}(t)$", loc="left")
    for ax in axes.ravel():
        mark_star(ax)
        ax.set_xlabel("t [ms]")
        ax.set_xlim(0, ms[-1])
        ax.grid(alpha=0.3)
    fig.suptitle(_title(res, r"; dotted line: end of impact stage $t_*$"), fontsize=10)
    save(fig, "fig06_wetted_radius_and_modes.png")

    if not has_star:
        return files                                 # snapshots need the whole impact stage

    # snapshots at given a (impact stage) and at t* (a = R)
    targets = sorted(set(SNAPSHOT_A) | set(STRAIN_A) | {a for a in PRESSURE_A if a < 1})
    snap = _snapshots(res, targets, options)
    index = {a: i for i, a in enumerate(targets)}
    end = simulate(cone, res.n_modes, t_eval=[res.t_star * (1 - 1e-9), res.t_star], **options)

    # figs. 7-8: deflection at a = 0.1 .. 1.0 R, wetted part blue, dry part red
    fig, axes = _figure(1, 1, (8, 5))
    ax = axes[0, 0]
    x = np.linspace(0.0, 1.0, 501)
    for a in SNAPSHOT_A + (1.0,):
        if a < 1:
            w = snap.w(x * cone.R)[index[a]] * 1e3
        else:
            w = end.w(x * cone.R)[1] * 1e3
        wet = x <= a
        ax.plot(x[wet], w[wet], color="tab:blue", lw=1.3)
        ax.plot(x[~wet], w[~wet], color="tab:red", lw=1.3)
        k = np.argmax(np.abs(w))
        ax.annotate(f"{a:.1f}", (x[k], w[k]), fontsize=7, color="0.3",
                    textcoords="offset points", xytext=(0, 3), ha="center")
    ax.axhline(0.0, color="0.8", lw=0.8)
    ax.set_xlabel("x / R")
    ax.set_ylabel("w [mm]")
    ax.set_xlim(0, 1)
    ax.grid(alpha=0.3)
    ax.set_title("normal deflection during the impact stage at a = 0.1 R ... 1.0 R "
                 "(wetted part blue, dry part red)", fontsize=9)
    fig.suptitle(_title(res), fontsize=10)
    save(fig, "fig07_08_deflection.png")

    # fig. 9: strain distributions at a = 0.3, 0.6, 0.9
    fig, axes = _figure(2, 2, (11, 8))
    x = np.linspace(0.02, 1.0, 246)
    s = snap.strains(x * cone.R)
    colors = dict(zip(STRAIN_A, ("tab:blue", "tab:green", "tab:red"), strict=True))
    panels = ((axes[0, 0], "xx", ("membrane", "bending"), "(a) radial: membrane, bending"),
              (axes[0, 1], "tt", ("membrane", "bending"), "(b) azimuthal: membrane, bending"),
              (axes[1, 0], "xx", ("inner", "outer"), "(c) radial: inner (-), outer (+)"),
              (axes[1, 1], "tt", ("inner", "outer"), "(d) azimuthal: inner (-), outer (+)"))
    for ax, d, parts, title in panels:
        for a in STRAIN_A:
            for part, ls in zip(parts, ("-", "--"), strict=True):
                ax.plot(x, s[f"{d}_{part}"][index[a]] * 1e6, color=colors[a], ls=ls, lw=1.2,
                        label=f"{part}, a = {a:.1f} R")
        ax.axhline(0.0, color="0.8", lw=0.8)
        ax.set_title(title, loc="left", fontsize=10)
        ax.set_xlabel("x / R")
        ax.set_ylabel(r"strain [$\mu\varepsilon$]")
        ax.set_xlim(0, 1)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
    fig.suptitle(_title(res, "; strains are singular at the tip x = 0"), fontsize=10)
    save(fig, "fig09_strain_distributions.png")

    # fig. 10: strain time histories at x = 0.5 R and 0.75 R
    fig, axes = _figure(2, 2, (11, 8))
    xs = np.array(HISTORY_X) * cone.R
    s = res.strains(xs)
    tt = res.t / T_sc
    styles = {"xx": "tab:blue", "tt": "tab:red"}
    for col, xg in enumerate(HISTORY_X):
        for row, parts in enumerate((("membrane", "bending"), ("inner", "outer"))):
            ax = axes[row, col]
            for d, color in styles.items():
                for part, ls in zip(parts, ("-", "--"), strict=True):
                    ax.plot(tt, s[f"{d}_{part}"][:, col] * 1e6, color=color, ls=ls, lw=1.1,
                            label=f"{'radial' if d == 'xx' else 'azimuthal'} {part}")
            mark_star(ax, 1.0 / T_sc)
            ax.axhline(0.0, color="0.8", lw=0.8)
            ax.set_title(f"({'abcd'[2 * row + col]}) x = {xg:g} R: {parts[0]} / {parts[1]}",
                         loc="left", fontsize=10)
            ax.set_xlabel(r"t / $T_{sc}$" + f"  ($T_{{sc}}$ = {T_sc * 1e3:.3g} ms)")
            ax.set_ylabel(r"strain [$\mu\varepsilon$]")
            ax.set_xlim(0, tt[-1])
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    fig.suptitle(_title(res), fontsize=10)
    save(fig, "fig10_strain_histories.png")

    # figs. 11-12: pressure distributions, elastic (3.41), series (3.33), rigid (3.43)
    fig, axes = _figure(2, 3, (13, 7.5))
    p_sc = cone.p_scale
    diffs = []
    for ax, a in zip(axes.ravel()[:len(PRESSURE_A)], PRESSURE_A, strict=True):
        if a < 1:
            run, i, a_now = snap, index[a], snap.a[index[a]] / cone.R
        else:
            run, i, a_now = end, 0, end.a[0] / cone.R
        # the wetted part up to 0.995 a (the pressure is square-root singular at r = a), then
        # the dry part (model.Result.pressure gives p = 0 there during the impact stage)
        parts = [a_now * np.sin(np.linspace(0.0, math.asin(0.995), 400))]
        if a_now < 0.999:
            parts.append(np.linspace(a_now, 1.0, 120)[1:])
        top, bottom = 0.0, 0.0
        for k, r in enumerate(parts):
            improved = run.pressure(r * cone.R, "improved")[i] / p_sc
            series = run.pressure(r * cone.R, "series")[i] / p_sc
            rigid_p = run.pressure(r * cone.R, "rigid")[i] / p_sc
            first = k == 0
            ax.plot(r, improved, color="tab:red", lw=1.4, label="elastic (3.41)" if first else None)
            ax.plot(r, series, color="tab:green", lw=1.1, label="series (3.33)" if first else None)
            ax.plot(r, rigid_p, color="black", lw=1.1, label="rigid cone (3.43)" if first else None)
            ax.plot(r, improved - rigid_p, color="tab:blue", lw=1.1,
                    label="elastic - rigid" if first else None)
            if first:
                inside = r < 0.9 * a_now
                top = 2.5 * max(np.abs(improved[inside]).max(), np.abs(rigid_p[inside]).max())
                bottom = min(series.min(), (improved - rigid_p)[inside].min())
                diffs.append((a_now, r, improved - rigid_p))
        ax.set_ylim(min(-0.1 * top, 1.2 * bottom), top)
        ax.axhline(0.0, color="0.8", lw=0.8)
        ax.set_title(f"a = {a_now:.3f} R" + (" (end of impact stage)" if a == 1 else ""),
                     loc="left", fontsize=10)
        ax.set_xlabel("r / R")
        ax.set_ylabel(r"p / ($\rho V^2 / \sin\beta$)")
        ax.set_xlim(0, 1)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    ax = axes[1, 2]
    low, high = 0.0, 0.0
    for a_now, r, d in diffs:
        ax.plot(r, d, lw=1.2, label=f"a = {a_now:.2f} R")
        inside = r < 0.9 * a_now
        low, high = min(low, d[inside].min()), max(high, d[inside].max())
    span = high - low
    ax.set_ylim(low - 0.5 * span, high + 0.5 * span)
    ax.axhline(0.0, color="0.8", lw=0.8)
    ax.set_title("elastic - rigid pressure", loc="left", fontsize=10)
    ax.set_xlabel("r / R")
    ax.set_xlim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.suptitle(_title(res), fontsize=10)
    save(fig, "fig11_12_pressure.png")

    # force: exact, series (3.44), rigid cone
    fig, axes = _figure(1, 1, (8, 5))
    ax = axes[0, 0]
    ax.plot(ms, res.F / 1e3, color="tab:red", lw=1.6,
            label=r"exact $2\pi(aB + \sum \ddot b_n f_n)$")
    ax.plot(ms, res.F_series / 1e3, color="tab:green", lw=1.0, ls="--", label="series (3.44)")
    ax.plot(ms, rigid["F"] / 1e3, "k--", lw=1.0,
            label=r"rigid cone $16\rho V^2a^2/(\pi\sin\beta)$")
    mark_star(ax)
    ax.axhline(0.0, color="0.8", lw=0.8)
    ax.set_xlabel("t [ms]")
    ax.set_ylabel("F [kN]")
    ax.set_xlim(0, ms[-1])
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("hydrodynamic force", fontsize=10)
    fig.suptitle(_title(res), fontsize=10)
    save(fig, "force.png")
    return files
