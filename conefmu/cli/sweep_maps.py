"""The envelope maps of `conefmu sweep --plot DIR` (matplotlib, Agg): the peak strain over the
first two swept inputs, with the allowable contour, the Wagner-breakdown scenes hatched, the
regime lines T_im/T_1^(w) = 1 and 2 and the model chosen per scene; one map per value of the
other swept inputs. One swept input gives a line plot of the same things."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from model.analysis.sweep import COLUMNS, STRAIN_X_MIN
from model.core.wetdry import REGIME_THRESHOLDS

__all__ = ["plot_maps", "MARKERS"]

MARKERS = {"rigid": "o", "quasistatic": "s", "plate": "^", "shell": "D"}
_UNITS = {n: u for n, _, u, _ in COLUMNS}
_LABELS = {"h": "thickness h", "beta_deg": "deadrise angle", "V": "entry speed V",
           "R": "generator R", "E": "Young's modulus E", "rho_s": "shell density",
           "nu": "Poisson ratio", "rho": "liquid density", "material": "material"}


def _label(name: str) -> str:
    unit = _UNITS.get(name, "")
    return f"{_LABELS.get(name, name)} [{unit}]" if unit and unit != "1" else \
        _LABELS.get(name, name)


class _Axis:
    """Positions of a swept input's values on a plot axis (numbers, or categories)."""

    def __init__(self, name, values):
        self.name = name
        numeric = all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)
        self.values = sorted(set(values)) if numeric else list(dict.fromkeys(values))
        self.numeric = numeric
        v = np.array(self.values, dtype=float) if numeric else np.arange(len(self.values))
        self.log = numeric and v.min() > 0 and v.max() / v.min() > 20
        self.centres = v
        u = np.log(v) if self.log else v
        if len(u) > 1:
            mid = 0.5 * (u[1:] + u[:-1])
            edges = np.concatenate([[u[0] - (mid[0] - u[0])], mid, [u[-1] + (u[-1] - mid[-1])]])
        else:
            edges = np.array([u[0] - 0.5, u[0] + 0.5])
        self.edges = np.exp(edges) if self.log else edges

    def index(self, value) -> int:
        return self.values.index(value)

    def setup(self, ax, which: str):
        getattr(ax, f"set_{which}label")(_label(self.name))
        if self.log:
            getattr(ax, f"set_{which}scale")("log")
        if not self.numeric:
            getattr(ax, f"set_{which}ticks")(self.centres, [str(v) for v in self.values])
        getattr(ax, f"set_{which}lim")(self.edges[0], self.edges[-1])


def _figure():
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(8.0, 7.0), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _title(rows, fixed) -> str:
    r = rows[0]
    fid = "fidelity auto, tolerance " + f"{r['tolerance']:g}" if r["fidelity"] == "auto" \
        else f"model {r['fidelity']}"
    extra = ", ".join(f"{n} = {v:g}" if isinstance(v, float) else f"{n} = {v}"
                      for n, v in fixed)
    return (f"Peak tension-positive strain on x in [{STRAIN_X_MIN:g} R, R] ({fid})"
            + (f"\n{extra}" if extra else ""))


def _model_legend(ax, models, extra_handles):
    from matplotlib.lines import Line2D
    handles = [Line2D([], [], ls="none", marker=MARKERS[m], mfc="white", mec="black",
                      label=m) for m in MARKERS if m in models]
    ax.legend(handles=handles + extra_handles, loc="upper center", bbox_to_anchor=(0.5, -0.1),
              ncol=3, fontsize=8, frameon=False,
              title="markers: the model chosen per scene", title_fontsize=8)


def _map(rows, xa: _Axis, ya: _Axis, allowable, path, fixed):
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Rectangle
    nx, ny = len(xa.values), len(ya.values)
    eps = np.full((ny, nx), np.nan)
    ratio = np.full((ny, nx), np.nan)
    cells = {}
    for r in rows:
        i, j = xa.index(r[xa.name]), ya.index(r[ya.name])
        cells.setdefault((i, j), []).append(r)
        if r["eps_max"] is not None:
            eps[j, i] = np.fmax(eps[j, i], r["eps_max"] * 1e6)
        if r["time_ratio"] is not None:
            ratio[j, i] = r["time_ratio"]
    fig = _figure()
    ax = fig.subplots()
    if np.isfinite(eps).any():
        from matplotlib.colors import LogNorm
        finite = eps[np.isfinite(eps) & (eps > 0)]
        norm = LogNorm(finite.min(), finite.max()) \
            if finite.size and finite.max() > 20 * finite.min() else None
        mesh = ax.pcolormesh(xa.edges, ya.edges, np.ma.masked_invalid(eps), cmap="viridis",
                             shading="flat", norm=norm)
        fig.colorbar(mesh, ax=ax, label="peak strain [microstrain]")
    extra = []
    X, Y = np.meshgrid(xa.centres, ya.centres)
    if allowable is not None:
        lim = allowable * 1e6
        finite = eps[np.isfinite(eps)]
        if nx > 1 and ny > 1 and finite.size and finite.min() < lim < finite.max():
            cs = ax.contour(X, Y, eps, levels=[lim], colors="red", linewidths=2.0)
            ax.clabel(cs, fmt=lambda v: f"{v:.4g}", fontsize=8)
        above = int((finite > lim).sum())
        extra.append(Line2D([], [], color="red", lw=2,
                            label=f"allowable {lim:.4g} microstrain\n({above} of "
                                  f"{finite.size} scenes above)"))
    if nx > 1 and ny > 1 and np.isfinite(ratio).sum() >= 4:
        for level, style in zip(REGIME_THRESHOLDS, ("--", ":"), strict=True):
            finite = ratio[np.isfinite(ratio)]
            if finite.min() < level < finite.max():
                cs = ax.contour(X, Y, ratio, levels=[level], colors="white",
                                linestyles=style, linewidths=1.6)
                ax.clabel(cs, fmt=lambda v: f"T_im/T1w = {v:g}", fontsize=7)
            extra.append(Line2D([], [], color="0.3", ls=style,
                                label=f"T_im/T_1^(w) = {level:g}"))
    n_break = 0
    for (i, j), rs in cells.items():
        x0, x1 = xa.edges[i], xa.edges[i + 1]
        y0, y1 = ya.edges[j], ya.edges[j + 1]
        status = {r["status"] for r in rs}
        if "breakdown" in status:
            n_break += 1
            ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, facecolor="0.85",
                                   edgecolor="black", hatch="////", lw=0.5))
        elif status == {"failed"}:
            ax.plot(xa.centres[i], ya.centres[j], marker="x", color="red", ms=8)
        for r in rs:
            if r["status"] == "ok" and r["model"] in MARKERS:
                ax.plot(xa.centres[i], ya.centres[j], ls="none", marker=MARKERS[r["model"]],
                        mfc="white", mec="black", ms=5)
    if n_break:
        extra.append(Patch(facecolor="0.85", edgecolor="black", hatch="////",
                           label=f"Wagner breakdown ({n_break})"))
    if any(r["status"] == "failed" for r in rows):
        extra.append(Line2D([], [], ls="none", marker="x", color="red", label="failed"))
    xa.setup(ax, "x")
    ya.setup(ax, "y")
    _model_legend(ax, {r["model"] for r in rows if r["status"] == "ok"}, extra)
    ax.set_title(_title(rows, fixed), fontsize=9)
    fig.savefig(path, dpi=110)
    return str(path)


def _line(rows, xa: _Axis, allowable, path, fixed):
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    fig = _figure()
    ax = fig.subplots()
    ok = sorted((r for r in rows if r["eps_max"] is not None), key=lambda r: xa.index(r[xa.name]))
    xs = [xa.centres[xa.index(r[xa.name])] for r in ok]
    ax.plot(xs, [r["eps_max"] * 1e6 for r in ok], color="tab:blue", lw=1.2)
    for x, r in zip(xs, ok, strict=True):
        ax.plot(x, r["eps_max"] * 1e6, ls="none", marker=MARKERS.get(r["model"], "."),
                mfc="white", mec="black", ms=6)
    extra = []
    if allowable is not None:
        ax.axhline(allowable * 1e6, color="red", lw=2)
        extra.append(Line2D([], [], color="red", lw=2,
                            label=f"allowable {allowable * 1e6:.4g} microstrain"))
    breaks = [r for r in rows if r["status"] == "breakdown"]
    for r in breaks:
        i = xa.index(r[xa.name])
        ax.axvspan(xa.edges[i], xa.edges[i + 1], facecolor="0.85", edgecolor="black",
                   hatch="////", lw=0.5)
    if breaks:
        extra.append(Patch(facecolor="0.85", edgecolor="black", hatch="////",
                           label=f"Wagner breakdown ({len(breaks)})"))
    rated = sorted((r for r in rows if r["time_ratio"] is not None),
                   key=lambda r: xa.index(r[xa.name]))
    if xa.numeric and len(rated) > 1:
        x = np.array([r[xa.name] for r in rated], dtype=float)
        q = np.array([r["time_ratio"] for r in rated])
        for level, style in zip(REGIME_THRESHOLDS, ("--", ":"), strict=True):
            for k in range(len(x) - 1):
                if (q[k] - level) * (q[k + 1] - level) < 0:
                    xc = x[k] + (level - q[k]) * (x[k + 1] - x[k]) / (q[k + 1] - q[k])
                    ax.axvline(xc, color="0.3", ls=style)
            extra.append(Line2D([], [], color="0.3", ls=style,
                                label=f"T_im/T_1^(w) = {level:g}"))
    xa.setup(ax, "x")
    ax.set_ylabel("peak strain [microstrain]")
    ax.grid(alpha=0.3)
    _model_legend(ax, {r["model"] for r in rows if r["status"] == "ok"}, extra)
    ax.set_title(_title(rows, fixed), fontsize=9)
    fig.savefig(path, dpi=110)
    return str(path)


def _slug(fixed) -> str:
    if not fixed:
        return "envelope.png"
    parts = [f"{n}={v:g}" if isinstance(v, float) else f"{n}={v}" for n, v in fixed]
    return "envelope_" + "_".join(parts).replace("/", "-") + ".png"


def plot_maps(rows, swept, out_dir, allowable=None) -> list:
    """PNG files in out_dir: the envelope over the first two swept inputs `swept`
    [(name, values), ...] (one map per combination of the others), or a line plot for one;
    none without a swept input."""
    rows = list(rows)
    if not swept or not rows:
        return []
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    axes = [_Axis(n, v) for n, v in swept]
    main, rest = axes[:2], axes[2:]
    groups = {}
    for r in rows:
        groups.setdefault(tuple(r[a.name] for a in rest), []).append(r)
    files = []
    for key in sorted(groups, key=lambda k: tuple(a.index(v) for a, v in zip(rest, k,
                                                                              strict=True))):
        fixed = [(a.name, v) for a, v in zip(rest, key, strict=True)]
        path = out / _slug(fixed)
        if len(main) == 1:
            files.append(_line(groups[key], main[0], allowable, path, fixed))
        else:
            files.append(_map(groups[key], main[0], main[1], allowable, path, fixed))
    return files
