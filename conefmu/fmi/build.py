"""Building an FMU with pythonfmu, shipping whole Python packages as resources."""

from __future__ import annotations

from pathlib import Path
from typing import Iterable, Union

__all__ = ["build_fmu"]

_RESOURCES_FIRST = """\
import os as _conefmu_os, sys as _conefmu_sys
_conefmu_res = _conefmu_os.path.dirname(_conefmu_os.path.abspath(__file__))
if _conefmu_sys.path[:1] != [_conefmu_res]:
    _conefmu_sys.path.insert(0, _conefmu_res)
# Every fmi2Instantiate adds resources/ to sys.path once more before re-executing this
# file: drop the later copies (no comprehension: this runs with separate locals).
_conefmu_i = 1
while _conefmu_i < len(_conefmu_sys.path):
    _conefmu_p = _conefmu_sys.path[_conefmu_i]
    if (isinstance(_conefmu_p, str) and _conefmu_p
            and _conefmu_os.path.abspath(_conefmu_p) == _conefmu_res):
        del _conefmu_sys.path[_conefmu_i]
    else:
        _conefmu_i += 1
"""


def build_fmu(script: Union[str, Path], dest: Union[str, Path],
              packages: Iterable[Union[str, Path]] = (), files: Iterable[Union[str, Path]] = (),
              exclude: Iterable[str] = (), **options) -> Path:
    """Build an FMU with pythonfmu, shipping whole Python packages as resources.

    ``packages`` are directories copied (without ``__pycache__``) next to the slave
    script inside ``resources/``, which pythonfmu puts first on ``sys.path``; so the
    FMU runs in a Python that has only numpy/scipy installed. ``exclude`` names files and
    folders of those packages that stay out, as paths relative to the folder holding the
    package ("conefmu/cli"). ``options`` are pythonfmu's (e.g.
    ``canGetAndSetFMUstate=False``). Returns the FMU path.
    """
    import shutil
    import tempfile

    from pythonfmu.builder import FmuBuilder

    with tempfile.TemporaryDirectory(prefix="conefmu_stage_") as stage:
        project_files = [Path(f) for f in files]
        for pkg in packages:
            pkg = Path(pkg)
            target = Path(stage) / pkg.name
            # pythonfmu special-cases a project dir equal to the script's parent, and
            # would copy __pycache__ and stale .pyc; stage a clean copy instead.
            shutil.copytree(pkg, target, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
            for rel in exclude:
                left_out = Path(stage) / rel
                if left_out.is_dir():
                    shutil.rmtree(left_out)
                elif left_out.exists():
                    left_out.unlink()
            project_files.append(target)
        # pythonfmu puts resources/ on sys.path after site-packages, so a host with another
        # copy of these packages installed would run that copy: the staged script first moves
        # its own folder (resources/) to the front.
        staged = Path(stage) / Path(script).name
        staged.write_text(_RESOURCES_FIRST + Path(script).read_text())
        return Path(FmuBuilder.build_FMU(staged, dest=dest, project_files=project_files,
                                         **options))

