"""`conefmu host-env`: the environment a non-Python FMI host needs to run this installation's
FMU.

A host with no Python in it (a C program like fmusim, cosim-cli, a program linking
libcosimc) loads the FMU's binary, which pythonfmu does not link against libpython: the
library must be preloaded (``LD_PRELOAD``), and of the minor version numpy's and scipy's
extension modules were built for.  The interpreter it starts is the base installation's,
not the virtual environment's (``sys.prefix`` is the base install; a venv is only found
from a ``python`` executable: the embedded interpreter looks for ``python3`` on ``PATH``, so
only where the venv is activated does it find the venv by itself), so the environment's
site-packages must be on ``PYTHONPATH``.  ``PYTHONHOME`` must not point at the venv (the
host aborts at start: the venv has no standard library).

    conefmu host-env            # prints export lines for a POSIX shell
    conefmu host-env --check    # ... and checks that an embedded interpreter imports scipy

:func:`host_environment` returns the variables, :func:`apply` a whole environment for a
subprocess; :func:`check` runs the check. Part of the command line, so the FMU does not ship
it (nothing here runs inside an FMU).
"""

from __future__ import annotations

import argparse
import os
import shlex
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import textwrap
from pathlib import Path

__all__ = ["HostEnvError", "libpython", "site_packages", "host_environment", "apply", "check",
           "add_arguments", "run", "HELP"]

HELP = ("print the environment (LD_PRELOAD, PYTHONPATH) a host without Python needs for the "
        "FMU; --check runs an embedded interpreter with it")

# The modules the FMU needs from the environment (everything else ships in resources/).
REQUIRED = ("numpy", "scipy", "scipy.integrate", "scipy.optimize", "scipy.special")


class HostEnvError(RuntimeError):
    """This Python cannot be embedded by a non-Python host as configured."""


def libpython() -> Path:
    """The shared libpython of the interpreter running this code (the venv's base)."""
    if not sys.platform.startswith("linux"):
        raise HostEnvError("conefmu host-env knows the Linux loader only (LD_PRELOAD)")
    if not sysconfig.get_config_var("Py_ENABLE_SHARED"):
        raise HostEnvError(
            f"{sys._base_executable} was built without a shared libpython "
            "(configure --enable-shared): a non-Python host cannot load it; use a Python "
            "built with it (e.g. pyenv: PYTHON_CONFIGURE_OPTS=--enable-shared)")
    libdir = Path(sysconfig.get_config_var("LIBDIR") or "")
    # INSTSONAME is the name the dynamic loader knows (libpython3.11.so.1.0); LDLIBRARY the
    # development symlink (libpython3.11.so), absent where only the runtime is installed.
    for name in (sysconfig.get_config_var("INSTSONAME"), sysconfig.get_config_var("LDLIBRARY")):
        if name and (libdir / name).is_file():
            return libdir / name
    raise HostEnvError(f"no libpython{sysconfig.get_python_version()}.so in {libdir}")


def site_packages() -> list[str]:
    """The site-packages of the running environment (venv or not), existing, in order."""
    paths = sysconfig.get_paths()
    found = []
    for key in ("purelib", "platlib"):
        path = paths.get(key)
        if path and os.path.isdir(path) and path not in found:
            found.append(path)
    return found


def host_environment(base: dict | None = None) -> dict:
    """{"LD_PRELOAD": ..., "PYTHONPATH": ...} for a non-Python host, given the environment
    `base` (default os.environ) whose LD_PRELOAD and PYTHONPATH entries are kept after ours.
    PYTHONHOME, which must be unset, is not in the result (see :func:`apply`)."""
    base = os.environ if base is None else base
    lib = str(libpython())
    preload = [lib] + [p for p in base.get("LD_PRELOAD", "").replace(" ", ":").split(":")
                       if p and p != lib]
    path = site_packages() + [p for p in base.get("PYTHONPATH", "").split(os.pathsep)
                              if p and p not in site_packages()]
    return {"LD_PRELOAD": ":".join(preload), "PYTHONPATH": os.pathsep.join(path)}


def apply(base: dict | None = None) -> dict:
    """A copy of `base` (default os.environ) set up for a non-Python host."""
    env = dict(os.environ if base is None else base)
    env.update(host_environment(env))
    env.pop("PYTHONHOME", None)
    return env


# A stand-in for the FMU's binary: like pythonfmu's library it does not link libpython and
# finds the C API in the preloaded one; it starts the interpreter as pythonfmu does.
_EMBED_C = r"""
#include <dlfcn.h>
#include <stdio.h>
int main(int argc, char** argv) {
    void (*init)(void) = (void (*)(void))dlsym(RTLD_DEFAULT, "Py_Initialize");
    int (*run)(const char*) = (int (*)(const char*))dlsym(RTLD_DEFAULT, "PyRun_SimpleString");
    int (*fin)(void) = (int (*)(void))dlsym(RTLD_DEFAULT, "Py_FinalizeEx");
    if (!init || !run || !fin) { printf("no libpython in the process\n"); return 3; }
    init();
    int rc = run(argv[1]);
    return (fin() < 0 || rc != 0) ? 4 : 0;
}
"""

_EMBED_PY = textwrap.dedent("""
    import importlib, sys
    for name in {modules!r}:
        importlib.import_module(name)
    import numpy, scipy
    print("embedded Python", sys.version.split()[0], "from", sys.prefix, "| numpy",
          numpy.__version__, "| scipy", scipy.__version__)
    print("FILES", numpy.__file__, scipy.__file__, sep="\\n")
""")


def _expected_files() -> tuple:
    """Where this environment's numpy and scipy are (found without importing them)."""
    import importlib.util
    return tuple(importlib.util.find_spec(name).origin for name in ("numpy", "scipy"))


def _check_files(output: str, where: str) -> str:
    """The part of `output` before FILES; HostEnvError if the host imported numpy or scipy
    from somewhere else than this environment (another installation on its sys.path)."""
    head, _, files = output.partition("FILES\n")
    got = tuple(files.split())
    want = _expected_files()
    for name, g, w in zip(("numpy", "scipy"), got, want, strict=False):
        if os.path.realpath(g) != os.path.realpath(w):
            raise HostEnvError(f"{where} imported {name} from {g}, not from this environment "
                               f"({w}): put this environment's site-packages first on "
                               "PYTHONPATH")
    return head.strip()


def _compiler():
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        path = name and shutil.which(name)
        if path:
            return path
    return None


def check(env: dict | None = None, timeout: float = 120.0) -> list[str]:
    """Check `env` (default :func:`apply`): returns what was verified, raises HostEnvError.

    With a C compiler, a small C program (no libpython linked, like the FMU's binary) starts
    the interpreter from the preloaded libpython and imports numpy and scipy in it; without
    one, the base interpreter (the one a host embeds) imports them with that PYTHONPATH.
    """
    env = apply() if env is None else env
    done = []
    lib = env["LD_PRELOAD"].split(":")[0]
    version = sysconfig.get_python_version()
    if not os.path.isfile(lib) or f"python{version}" not in os.path.basename(lib):
        raise HostEnvError(f"LD_PRELOAD={lib}: not the libpython{version} of {sys.executable}")
    done.append(f"LD_PRELOAD: {lib} (Python {version}, as the extension modules need)")
    if env.get("PYTHONHOME"):
        raise HostEnvError("PYTHONHOME is set: unset it (a host aborts when it is a venv)")
    code = _EMBED_PY.format(modules=REQUIRED)
    cc = _compiler()
    if cc is not None:
        with tempfile.TemporaryDirectory(prefix="conefmu-host-env-") as tmp:
            src, exe = Path(tmp, "embed.c"), Path(tmp, "embed")
            src.write_text(_EMBED_C)
            build = subprocess.run([cc, "-o", str(exe), str(src), "-ldl"],
                                   capture_output=True, text=True, timeout=timeout)
            if build.returncode != 0:
                cc = None                   # fall back to the interpreter check below
            else:
                run = subprocess.run([str(exe), code], env=env, capture_output=True,
                                     text=True, timeout=timeout)
                if run.returncode != 0:
                    raise HostEnvError(
                        f"a C program with this environment could not import "
                        f"{', '.join(REQUIRED)} (exit status {run.returncode}):\n"
                        + (run.stdout + run.stderr).strip()[-2000:])
                done.append(f"C host ({cc}): {_check_files(run.stdout, 'a C program')}")
    if cc is None:
        base = getattr(sys, "_base_executable", sys.executable)
        run = subprocess.run([base, "-c", code], env=env, capture_output=True, text=True,
                             timeout=timeout)
        if run.returncode != 0:
            raise HostEnvError(f"{base} with this PYTHONPATH could not import "
                               f"{', '.join(REQUIRED)}:\n" + run.stderr.strip()[-2000:])
        done.append(f"base interpreter {base} (no C compiler): "
                    f"{_check_files(run.stdout, base)}")
    return done


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--check", action="store_true",
                        help="also check that a non-Python program with this environment "
                             "imports numpy and scipy in an embedded interpreter")


def run(args: argparse.Namespace) -> int:
    try:
        env = host_environment()
    except HostEnvError as exc:
        print(f"conefmu host-env: error: {exc}", file=sys.stderr)
        return 1
    print("# the environment a non-Python FMI host (C program, cosim-cli, libcosimc) needs")
    print(f"# for the FMU with this Python ({sys.executable})")
    for key, value in env.items():
        print(f"export {key}={shlex.quote(value)}")
    print("unset PYTHONHOME")
    if args.check:
        try:
            for line in check():
                print(f"# ok: {line}")
        except HostEnvError as exc:
            print(f"conefmu host-env: check failed: {exc}", file=sys.stderr)
            return 1
    return 0
