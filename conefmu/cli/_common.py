"""What every subcommand shares: the cone's physical inputs as options (SI units, except the
deadrise angle, which people read in degrees), user errors, small argument types."""

from __future__ import annotations

import argparse
import math
import sys

from model import Cone
from model.core.cone import INPUTS

__all__ = ["CliError", "add_cone_arguments", "cone_from_args", "positive_int",
           "show_warning"]


class CliError(Exception):
    """A user error: reported as `conefmu <command>: error: ...` with exit status 2."""


# (flag, Cone field, unit, help) of each input of the cone (model.core.cone.INPUTS); beta
# is given in degrees
_CONE_OPTIONS = tuple(
    ("--beta-deg", name, "deg", f"{text}, 0 < beta <= 30") if name == "beta" else
    (f"--{name.replace('_', '-')}", name, unit,
     text + (f", {note}" if name == "nu" else ""))
    for name, unit, text, note in INPUTS)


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
