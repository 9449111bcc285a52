"""`conefmu host-env` (issue 16, item 4): the environment a host without Python needs."""

from __future__ import annotations

import os
import shlex

import pytest

from conefmu.cli import host_env, main


@pytest.fixture(autouse=True)
def _needs_shared_libpython():
    try:
        host_env.libpython()
    except host_env.HostEnvError as exc:
        pytest.skip(str(exc))


def test_prints_exports_for_this_environment(capsys):
    assert main(["host-env"]) == 0
    out = capsys.readouterr().out
    exports = dict(line[len("export "):].split("=", 1) for line in out.splitlines()
                   if line.startswith("export "))
    preload = shlex.split(exports["LD_PRELOAD"])[0].split(":")[0]
    assert os.path.isfile(preload) and "libpython3." in preload
    paths = shlex.split(exports["PYTHONPATH"])[0].split(os.pathsep)
    import numpy
    assert any(numpy.__file__.startswith(p) for p in paths)
    assert "unset PYTHONHOME" in out


def _shadowing(tmp_path, package, body, subpackages=()):
    """A directory with a package `package` (source `body`) that hides this environment's."""
    root = tmp_path / package
    root.mkdir(parents=True)
    (root / "__init__.py").write_text(body)
    for sub in subpackages:
        (root / f"{sub}.py").write_text("")
    return str(tmp_path)


def test_check_passes_and_catches_a_broken_environment(tmp_path):
    assert host_env.check()                      # C program, or the base interpreter
    # Broken on purpose by a PYTHONPATH entry in front of the environment's site-packages:
    # emptying PYTHONPATH does not break it where the venv's bin/ is first on PATH (an
    # activated venv, as in CI), since the embedded interpreter then finds the venv's
    # pyvenv.cfg from the program name "python3" on PATH.
    env = host_env.apply()
    broken = _shadowing(tmp_path / "a", "numpy", "raise ImportError('a broken numpy')\n")
    env["PYTHONPATH"] = os.pathsep.join([broken, env["PYTHONPATH"]])
    with pytest.raises(host_env.HostEnvError, match="could not import"):
        host_env.check(env)
    other = _shadowing(tmp_path / "b", "scipy", "__version__ = '0.0'\n",   # imports, elsewhere
                       ("integrate", "optimize", "special"))
    env["PYTHONPATH"] = os.pathsep.join([other, host_env.apply()["PYTHONPATH"]])
    with pytest.raises(host_env.HostEnvError, match="not from this environment"):
        host_env.check(env)
    with pytest.raises(host_env.HostEnvError, match="PYTHONHOME"):
        host_env.check(dict(host_env.apply(), PYTHONHOME="/somewhere"))


def test_keeps_the_callers_preload_and_path_after_its_own():
    env = host_env.host_environment({"LD_PRELOAD": "/x/liba.so", "PYTHONPATH": "/y"})
    assert env["LD_PRELOAD"].split(":")[1:] == ["/x/liba.so"]
    assert env["PYTHONPATH"].split(os.pathsep)[-1] == "/y"
