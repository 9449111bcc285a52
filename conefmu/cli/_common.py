"""What every subcommand shares: the cone's physical inputs as options (SI units, except the
deadrise angle, which people read in degrees), user errors, small argument types."""

from __future__ import annotations

import argparse
import math
import sys

from model import Cone
from model.core.cone import INPUTS

__all__ = ["CliError", "add_cone_arguments", "cone_from_args", "positive_int",
           "relative_differences", "write_pairs_csv", "overlay_plots",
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


# ------------------------------------------------- a run against its reference (demo, drop)
def relative_differences(pairs: dict) -> dict:
    """{name: max |run - reference| / max |reference|} of pairs {name: (run, reference)}."""
    import numpy as np
    return {k: float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))
            for k, (a, b) in pairs.items()}


def write_pairs_csv(path, t, pairs: dict, names: tuple, extra: dict | None = None) -> None:
    """A CSV of t, the `extra` columns {header: values}, then every run column and every
    reference column of `pairs`, headed "<names[0]> <key>" and "<names[1]> <key>"."""
    import csv
    extra = extra or {}
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t [s]", *extra] + [f"{names[0]} {k}" for k in pairs]
                   + [f"{names[1]} {k}" for k in pairs])
        for i in range(len(t)):
            w.writerow([f"{t[i]:.9g}"] + [v[i] for v in extra.values()]
                       + [f"{v[0][i]:.12g}" for v in pairs.values()]
                       + [f"{v[1][i]:.12g}" for v in pairs.values()])


def overlay_plots(out, t, pairs: dict, groups: dict, labels: tuple, title: str,
                  vline: float | None = None) -> None:
    """One PNG per {file name: [keys of pairs]} in `out`: each run (labels[0]) thick, its
    reference (labels[1]) dashed over it; strains in microstrain; a grey line at `vline` [s]."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ms = t * 1e3
    for fname, keys in groups.items():
        fig, ax = plt.subplots(figsize=(7, 4))
        for key in keys:
            run, ref = pairs[key]
            scale = 1e6 if "eps" in key else 1.0
            label = key.replace(" [1]", "")
            ax.plot(ms, run * scale, lw=2, alpha=0.6, label=f"{labels[0]} {label}")
            ax.plot(ms, ref * scale, "--", color="k", lw=0.8,
                    label=labels[1] if key == keys[0] else None)
        if vline is not None:
            ax.axvline(vline * 1e3, color="grey", lw=0.5)
        ax.set_xlabel("t [ms]")
        ax.set_ylabel("microstrain" if "gauge" in fname else keys[0])
        ax.set_title(title, fontsize=9)
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / fname, dpi=110)
        plt.close(fig)
