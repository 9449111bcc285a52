"""What every subcommand shares: the cone's physical inputs as options (SI units, except the
deadrise angle, which people read in degrees), user errors, small argument types."""

from __future__ import annotations

import argparse
import math
import sys

from model import Cone

__all__ = ["CliError", "add_cone_arguments", "cone_from_args", "positive_int",
           "show_warning"]


class CliError(Exception):
    """A user error: reported as `conefmu <command>: error: ...` with exit status 2."""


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


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value




def show_warning(message, category, filename, lineno, file=None, line=None):
    """warnings.showwarning for the CLI: the model's warnings without a traceback line."""
    print(f"conefmu: warning: {message}", file=sys.stderr)
