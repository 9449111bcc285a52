"""The `conefmu` command line: a thin argparse layer over `model` and the FMU.

Subcommands are the modules of this package listed in SUBCOMMANDS; each has
`add_arguments(parser)`, `run(args) -> exit code` and a one-line `HELP`. To add one, write
the module and add its name here; `_common` gives every subcommand the same physical inputs.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import warnings

import model

from ._common import CliError, show_warning

__all__ = ["SUBCOMMANDS", "build_parser", "main"]

SUBCOMMANDS = ("modes", "simulate", "sweep", "demo", "drop", "host-env")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="conefmu",
        description="Hydroelastic slamming of an elastic conical shell (Wagner theory, "
                    "normal modes).")
    parser.add_argument("--version", action="version", version=f"conefmu {model.__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in SUBCOMMANDS:
        module = importlib.import_module(f"{__name__}.{name.replace('-', '_')}")
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run, _parser=p)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    with warnings.catch_warnings():
        warnings.showwarning = show_warning       # model's warnings without a traceback line
        try:
            return args._run(args)
        except CliError as exc:
            args._parser.error(str(exc))          # exits with status 2
    return 2


if __name__ == "__main__":
    sys.exit(main())
