"""The `conefmu` command line.

    conefmu modes [--beta-deg 10] [--V 12] ... [--n-modes 20] [--count 4] [--plot fig5.png]

Subcommands are registered in SUBCOMMANDS: name -> (add_arguments(parser), run(args) -> exit
code, one-line help). To add one, write `add_<name>_arguments` and `cmd_<name>` and add an
entry; `add_cone_arguments` and `cone_from_args` give every subcommand the same physical
inputs (SI units, except the deadrise angle, which people read in degrees).
"""

from __future__ import annotations

import argparse
import math
import sys
import warnings
from collections.abc import Callable

import numpy as np

import model
from model import Cone

__all__ = ["SUBCOMMANDS", "add_cone_arguments", "build_parser", "cmd_modes", "cone_from_args",
           "main"]

FIG5_MODES = (1, 2, 3, 10)          # the panels of the paper's fig. 5


class CliError(Exception):
    """A user error: reported as `conefmu <command>: error: ...` with exit status 2."""


# ------------------------------------------------------------------ shared cone options
_CONE_OPTIONS = (
    # (flag, Cone field, unit, help)
    ("--h", "h", "m", "shell thickness"),
    ("--beta-deg", "beta", "deg", "deadrise angle, 0 < beta <= 30"),
    ("--V", "V", "m/s", "entry speed"),
    ("--R", "R", "m", "length of the cone generator"),
    ("--E", "E", "Pa", "Young's modulus of the shell"),
    ("--rho-s", "rho_s", "kg/m^3", "density of the shell"),
    ("--nu", "nu", "1", "Poisson ratio, 0 < nu < 0.5"),
    ("--rho", "rho", "kg/m^3", "density of the liquid"),
)


def add_cone_arguments(parser: argparse.ArgumentParser) -> None:
    """The physical inputs of model.Cone; defaults are the paper's case 2 (Cone())."""
    base = Cone()
    group = parser.add_argument_group("cone (defaults: the paper's case 2, steel, beta = 10 deg)")
    for flag, field, unit, text in _CONE_OPTIONS:
        default = getattr(base, field)
        if field == "beta":
            default = round(math.degrees(default), 12)
        group.add_argument(flag, dest=field, type=float, default=default,
                           metavar="DEG" if field == "beta" else field.upper(),
                           help=f"{text} [{unit}] (default {default:g})")


def cone_from_args(args: argparse.Namespace) -> Cone:
    """model.Cone from the options of add_cone_arguments; CliError names the bad option."""
    values = {field: getattr(args, field) for _, field, _, _ in _CONE_OPTIONS}
    beta_deg = values["beta"]
    values["beta"] = math.radians(beta_deg)
    try:
        return Cone(**values)
    except ValueError as exc:
        message = str(exc)
        field = message.split(" ", 1)[0]
        if field == "beta":
            raise CliError(f"--beta-deg must be in (0, 30] deg, got {beta_deg:g}") from None
        flag = next((f for f, name, _, _ in _CONE_OPTIONS if name == field), None)
        raise CliError(f"{flag}: {message}" if flag else message) from None


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


# ------------------------------------------------------------------------------- modes
def add_modes_arguments(parser: argparse.ArgumentParser) -> None:
    add_cone_arguments(parser)
    parser.add_argument("--n-modes", type=_positive_int, default=20, metavar="N",
                        help=f"number of plate modes psi_n in the expansion, 1..{model.N_MAX} "
                             "(default 20)")
    parser.add_argument("--count", type=_positive_int, default=4, metavar="K",
                        help="number of frequencies to print (default 4)")
    parser.add_argument("--plot", metavar="FILE.png",
                        help="draw the mode shapes n = 1, 2, 3, 10 as in the paper's fig. 5: "
                             "plate psi_n (blue), dry W_n (black), wet W_n (red)")


def cmd_modes(args: argparse.Namespace) -> int:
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
    low, high = model.wetdry.REGIME_THRESHOLDS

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


# --------------------------------------------------------------------------- the parser
SUBCOMMANDS: dict[str, tuple[Callable[[argparse.ArgumentParser], None],
                             Callable[[argparse.Namespace], int], str]] = {
    "modes": (add_modes_arguments, cmd_modes,
              "dry and wet frequencies, T_im / T_1^(w) and the regime; --plot for fig. 5"),
}


def _register_demo():
    from conefmu.demo import add_demo_arguments, cmd_demo
    text = ("build the FMU, run it through fmpy for case 2 at V = 12 m/s and compare with "
            "the model: out/demo.csv and plots")
    SUBCOMMANDS["demo"] = (add_demo_arguments, cmd_demo, text)


_register_demo()


def _register_simulate():
    from conefmu.cli_simulate import add_simulate_arguments, cmd_simulate
    text = ("run one water entry (default case 2, V = 12 m/s): CSV of t, a, F, b_n and gauge "
            "strains (out/simulate.csv); --plot DIR for the paper's figures 6-12")
    SUBCOMMANDS["simulate"] = (add_simulate_arguments, cmd_simulate, text)


_register_simulate()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="conefmu",
        description="Hydroelastic slamming of an elastic conical shell (Wagner theory, "
                    "normal modes).")
    parser.add_argument("--version", action="version", version=f"conefmu {model.__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (add_arguments, run, text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=text, description=text)
        add_arguments(p)
        p.set_defaults(_run=run, _parser=p)
    return parser


def _show_warning(message, category, filename, lineno, file=None, line=None):
    print(f"conefmu: warning: {message}", file=sys.stderr)


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    with warnings.catch_warnings():
        warnings.showwarning = _show_warning      # model's warnings without a traceback line
        try:
            return args._run(args)
        except CliError as exc:
            args._parser.error(str(exc))          # exits with status 2
    return 2


if __name__ == "__main__":
    sys.exit(main())
