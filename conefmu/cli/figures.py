"""The equivalents of the paper's figures 6-12 (and the force) from a `simulate` run, for
`conefmu simulate --plot DIR`."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from model import rigid_cone, simulate

__all__ = ["plot_figures"]

SNAPSHOT_A = tuple(round(0.1 * j, 1) for j in range(1, 10))    # a/R of figs 7-9, 11-12 (< 1)
STRAIN_A = (0.3, 0.6, 0.9)                                      # fig. 9
PRESSURE_A = (0.2, 0.4, 0.6, 0.8, 1.0)                          # figs 11-12
HISTORY_X = (0.5, 0.75)                                         # fig. 10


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


def _frame(ax, xlabel, ylabel=None, xlim=1.0, title=None, legend=None, zero=True, **title_kw):
    """What every panel has: a grey line at 0 (not with zero=False; under the lines drawn after
    it), the labels, the title with `title_kw`, x from 0 to `xlim` and a light grid; with
    `legend` (ax.legend's keywords) the legend of the lines plotted so far, so call this after
    the last labelled one."""
    if zero:
        ax.axhline(0.0, color="0.8", lw=0.8)
    if title is not None:
        ax.set_title(title, **title_kw)
    ax.set_xlabel(xlabel)
    if ylabel is not None:
        ax.set_ylabel(ylabel)
    ax.set_xlim(0, xlim)
    ax.grid(alpha=0.3)
    if legend is not None:
        ax.legend(**legend)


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

    def save(fig, name, extra=""):
        fig.suptitle(_title(res, extra), fontsize=10)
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
    _frame(ax, "t [ms]", "a [mm]", ms[-1], "(a) radius of the wetted part", zero=False,
           legend=dict(loc="lower right", fontsize=8), loc="left")
    mark_star(ax)
    for n, ax in zip((1, 2, 3), (axes[0, 1], axes[1, 0], axes[1, 1]), strict=True):
        if n <= res.n_modes:
            ax.plot(ms, res.b[:, n - 1] * 1e3, color="tab:red", lw=1.4)
        _frame(ax, "t [ms]", f"$b_{n}$ [mm]", ms[-1],
               f"({'abcd'[n]}) modal amplitude $b_{n}(t)$", loc="left")
        mark_star(ax)                       # after _frame: t* over the zero line, as before
    save(fig, "fig06_wetted_radius_and_modes.png", r"; dotted line: end of impact stage $t_*$")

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
    _frame(ax, "x / R", "w [mm]", title="normal deflection during the impact stage at "
           "a = 0.1 R ... 1.0 R (wetted part blue, dry part red)", fontsize=9)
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
        _frame(ax, "x / R", r"strain [$\mu\varepsilon$]", title=title,
               legend=dict(fontsize=7, ncol=2), loc="left", fontsize=10)
    save(fig, "fig09_strain_distributions.png", "; strains are singular at the tip x = 0")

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
            _frame(ax, r"t / $T_{sc}$" + f"  ($T_{{sc}}$ = {T_sc * 1e3:.3g} ms)",
                   r"strain [$\mu\varepsilon$]", tt[-1],
                   f"({'abcd'[2 * row + col]}) x = {xg:g} R: {parts[0]} / {parts[1]}",
                   legend=dict(fontsize=7), loc="left", fontsize=10)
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
        _frame(ax, "r / R", r"p / ($\rho V^2 / \sin\beta$)",
               title=f"a = {a_now:.3f} R" + (" (end of impact stage)" if a == 1 else ""),
               loc="left", fontsize=10)
    axes[0, 0].legend(fontsize=7)
    ax = axes[1, 2]
    low, high = 0.0, 0.0
    for a_now, r, d in diffs:
        ax.plot(r, d, lw=1.2, label=f"a = {a_now:.2f} R")
        inside = r < 0.9 * a_now
        low, high = min(low, d[inside].min()), max(high, d[inside].max())
    span = high - low
    ax.set_ylim(low - 0.5 * span, high + 0.5 * span)
    _frame(ax, "r / R", title="elastic - rigid pressure", legend=dict(fontsize=7), loc="left",
           fontsize=10)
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
    _frame(ax, "t [ms]", "F [kN]", ms[-1], "hydrodynamic force", legend=dict(fontsize=8),
           fontsize=10)
    save(fig, "force.png")
    return files
