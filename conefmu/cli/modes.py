"""`conefmu modes`: dry and wet natural frequencies, T_im / T_1^(w) and the regime; --plot
for the mode shapes of the paper's fig. 5.

    conefmu modes [--beta-deg 10] [--V 12] ... [--n-modes 20] [--count 4] [--plot fig5.png]
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

import model
from model import Cone
from model.core.wetdry import REGIME_THRESHOLDS

from ._common import CliError, add_cone_arguments, cone_from_args, positive_int

__all__ = ["add_arguments", "run", "plot_modes", "HELP"]

HELP = "dry and wet frequencies, T_im / T_1^(w) and the regime; --plot for fig. 5"
FIG5_MODES = (1, 2, 3, 10)          # the panels of the paper's fig. 5


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_cone_arguments(parser)
    parser.add_argument("--n-modes", type=positive_int, default=20, metavar="N",
                        help=f"number of plate modes psi_n in the expansion, 1..{model.N_MAX} "
                             "(default 20)")
    parser.add_argument("--count", type=positive_int, default=4, metavar="K",
                        help="number of frequencies to print (default 4)")
    parser.add_argument("--plot", metavar="FILE.png",
                        help="draw the mode shapes n = 1, 2, 3, 10 as in the paper's fig. 5: "
                             "plate psi_n (blue), dry W_n (black), wet W_n (red)")


def run(args: argparse.Namespace) -> int:
    """Dry and wet natural frequencies of the cone, their ratios, T_im / T_1^(w), the regime."""
    cone = cone_from_args(args)
    if args.n_modes > model.N_MAX:
        raise CliError(f"--n-modes must be at most {model.N_MAX}, got {args.n_modes}")
    if args.count > args.n_modes:
        raise CliError(f"--count ({args.count}) cannot exceed --n-modes ({args.n_modes})")
    tables = model.get_tables(args.n_modes, cone.nu)
    dry_basis = model.modal_basis(tables, cone.delta, 0.0)
    wet_basis = model.modal_basis(tables, cone.delta, cone.gamma)
    to_hz = cone.omega_scale / (2 * math.pi)
    dry = np.sqrt(dry_basis.mu[:args.count]) * to_hz
    wet = np.sqrt(wet_basis.mu[:args.count]) * to_hz
    ratio = math.sqrt(wet_basis.mu[0] / cone.alpha) / 8.0            # = model.time_ratio
    label = model.regime(ratio)
    low, high = REGIME_THRESHOLDS

    out = sys.stdout
    print(f"Cone: h = {cone.h:g} m, beta = {math.degrees(cone.beta):g} deg, V = {cone.V:g} m/s, "
          f"R = {cone.R:g} m,", file=out)
    print(f"      E = {cone.E:g} Pa, rho_s = {cone.rho_s:g} kg/m^3, nu = {cone.nu:g}, "
          f"rho = {cone.rho:g} kg/m^3", file=out)
    print(f"      delta = {cone.delta:.6g}, gamma = {cone.gamma:.6g}, alpha = {cone.alpha:.6g}; "
          f"N = {args.n_modes} plate modes", file=out)
    print(file=out)
    print(f"  {'n':>3}  {'dry [Hz]':>11}  {'wet [Hz]':>11}  {'wet/dry':>8}", file=out)
    for n, (fd, fw) in enumerate(zip(dry, wet, strict=True), start=1):
        print(f"  {n:>3}  {fd:11.2f}  {fw:11.2f}  {fw / fd:8.4f}", file=out)
    print(file=out)
    period = 1.0 / wet[0]
    print(f"T_im / T_1^(w) = {ratio:.4g}", file=out)
    print(f"  wetting time T_im = pi R sin(beta) / (4 V) = {cone.T_impact * 1e3:.4g} ms", file=out)
    print(f"  period of the first wet mode T_1^(w)      = {period * 1e3:.4g} ms", file=out)
    print(f"regime: {label}   (impulsive below {low:g}, quasi-static above {high:g}, "
          "dynamic between)", file=out)

    if args.plot:
        path = plot_modes(tables, cone, dry_basis, wet_basis, args.plot)
        print(f"mode shapes written to {path}", file=out)
    return 0


def _normalised(values: np.ndarray) -> np.ndarray:
    """Scale each row to max |.| = 1 with its largest excursion positive (fig. 5)."""
    peak = values[np.arange(values.shape[0]), np.abs(values).argmax(axis=1)]
    return values / peak[:, None]


def plot_modes(tables, cone: Cone, dry_basis, wet_basis, path: str) -> str:
    """The paper's fig. 5: psi_n, W_n^(d), W_n^(w) for n = 1, 2, 3, 10 (those <= N)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    r = np.linspace(0.0, 1.0, 801)
    modes = [n for n in FIG5_MODES if n <= tables.n_modes]
    psi = _normalised(tables.modes.psi(r))
    dry = dry_basis.shapes(tables, r)
    wet = wet_basis.shapes(tables, r)

    fig = Figure(figsize=(9.0, 6.5), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 2, sharex=True).ravel()
    for k, (ax, n) in enumerate(zip(axes, modes, strict=True)):
        ax.axhline(0.0, color="0.8", lw=0.8)
        ax.plot(r, psi[n - 1], color="tab:blue", lw=1.5, label=r"plate $\psi_n$")
        ax.plot(r, dry[n - 1], color="black", lw=1.5, label=r"dry $W_n^{(d)}$")
        ax.plot(r, wet[n - 1], color="tab:red", lw=1.5, label=r"wet $W_n^{(w)}$")
        ax.set_title(f"({'abcd'[k]}) n = {n}", loc="left")
        ax.set_xlim(0.0, 1.0)
        ax.set_ylim(-1.1, 1.1)
        ax.grid(alpha=0.3)
        if k >= 2 or len(modes) <= 2:
            ax.set_xlabel("r / R")
    for ax in axes[len(modes):]:
        ax.set_visible(False)
    axes[0].legend(loc="lower left", fontsize=9)
    fig.suptitle(rf"Mode shapes: $\beta$ = {math.degrees(cone.beta):g}$\degree$, "
                 rf"$\delta$ = {cone.delta:.5g}, $\gamma$ = {cone.gamma:.4g}, "
                 f"N = {tables.n_modes} plate modes")
    fig.savefig(path, dpi=110)
    return str(path)


