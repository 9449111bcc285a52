"""Build and run the C hosts of tests/support/csrc (fmi_host.c, cosim_host.c) as subprocesses.

Used by tests/test_c_hosts.py, tests/test_host_errors.py, bench/c_host_exit.py and
bench/host_errors.py.  Each host runs with the environment of
`conefmu.cli.host_env.apply()` (`conefmu host-env`: libpython preloaded, this environment's
site-packages on PYTHONPATH), a table cache of its own (cold: a new empty folder per run;
warm: one folder shared by the runs) and reports through its stdout (see the C sources).
"""

from __future__ import annotations

import collections
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

HERE = Path(__file__).resolve().parent / "csrc"
REPO = HERE.parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from conefmu.cli import host_env  # noqa: E402


def compiler():
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        path = name and shutil.which(name)
        if path:
            return path
    return None


def libcosimc_dir():
    """The folder of libcosimc.so in the installed libcosimpy wheel, or None.  Found without
    importing libcosimpy: a test process with libcosimc loaded would count as a libcosim
    host (conefmu.fmi.hosts.host_ends_process_on_init_error)."""
    import importlib.util
    spec = importlib.util.find_spec("libcosimpy")
    if spec is None or not spec.submodule_search_locations:
        return None
    folder = Path(list(spec.submodule_search_locations)[0]).resolve() / "libcosimc"
    return folder if (folder / "libcosimc.so").is_file() else None


class BuildError(RuntimeError):
    pass


def build(name: str, out_dir) -> Path:
    """Compile tests/support/csrc/<name>.c into out_dir; returns the executable."""
    cc = compiler()
    if cc is None:
        raise BuildError("no C compiler ($CC, cc, gcc or clang)")
    out = Path(out_dir) / name
    cmd = [cc, "-O1", "-g", "-o", str(out), str(HERE / f"{name}.c")]
    if name == "cosim_host":
        lib = libcosimc_dir()
        if lib is None:
            raise BuildError("no libcosimc.so (libcosimpy not installed)")
        cmd += [f"-L{lib}", "-lcosimc", f"-Wl,-rpath,{lib}", "-lm"]
    else:
        cmd += ["-ldl", "-lpthread", "-lm"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    if done.returncode != 0:
        raise BuildError(f"{' '.join(cmd)}:\n{done.stderr[-3000:]}")
    return out


@dataclass
class Run:
    returncode: int
    stdout: str
    stderr: str
    seconds: float
    outputs: dict = field(default_factory=dict)     # {instance: {name: value}}
    fails: list = field(default_factory=list)       # FAIL lines, without "FAIL "
    logs: list = field(default_factory=list)        # LOG lines (fmi_host), without "LOG "

    @property
    def abnormal(self) -> bool:
        """Killed by a signal (abort, segfault) or an exit status the host never returns."""
        return self.returncode < 0 or self.returncode not in (0, 2)

    def describe(self) -> str:
        rc = self.returncode
        what = f"signal {signal.Signals(-rc).name}" if rc < 0 else f"exit status {rc}"
        return f"{what}; stderr: {self.stderr[-1500:]!r}; stdout tail: {self.stdout[-800:]!r}"


_OUT = re.compile(r"^OUT (\S+) (\S+) (\S+)$")


def parse(proc, seconds) -> Run:
    run = Run(proc.returncode, proc.stdout, proc.stderr, seconds)
    for line in proc.stdout.splitlines():
        m = _OUT.match(line)
        if m:
            value = m.group(3)
            run.outputs.setdefault(m.group(1), {})[m.group(2)] = (
                float(value) if any(c in value for c in ".eEn") else int(value))
        elif line.startswith("FAIL "):
            run.fails.append(line[5:])
        elif line.startswith("LOG "):
            run.logs.append(line[4:])
    return run


def run_host(exe, args, cache_dir, env=None, timeout=120.0) -> Run:
    env = dict(host_env.apply() if env is None else env)
    env["CONEFMU_CACHE_DIR"] = str(cache_dir)
    t0 = time.perf_counter()
    proc = subprocess.run([str(exe), *map(str, args)], env=env, capture_output=True,
                          text=True, timeout=timeout, cwd=str(cache_dir))
    return parse(proc, time.perf_counter() - t0)


def seed_kernel(source, target) -> int:
    """Copy the compiled Radau kernel(s) of cache `source` into cache `target`, and nothing
    else: the tables stay cold (their build imports scipy.optimize and scipy.integrate,
    which is what the exit crash needs) but no run pays the compiler (~1 s).  Returns the
    number of files copied."""
    copied = 0
    for lib in Path(source).glob("*/radau_kernel-*.so"):
        dest = Path(target) / lib.parent.name
        dest.mkdir(parents=True, exist_ok=True)
        shutil.copy2(lib, dest / lib.name)
        copied += 1
    return copied


def run_many(exe, args, runs: int, cold: bool, workdir, env=None, jobs: int = 1,
             kernel_from=None):
    """`runs` runs; cold: an empty table cache per run (holding only the compiled kernel of
    cache `kernel_from`, if given: see seed_kernel), else one shared cache (primed by a first
    run that is not counted).  Returns the list of Run."""
    workdir = Path(workdir)
    shared = workdir / "warm-cache"
    if not cold and not shared.exists():
        shared.mkdir(parents=True)
        run_host(exe, args, shared, env)          # prime it; may itself crash without a fix

    def one(k):
        if cold:
            cache = Path(tempfile.mkdtemp(prefix=f"cold{k}-", dir=workdir))
            if kernel_from is not None:
                seed_kernel(kernel_from, cache)
            try:
                return run_host(exe, args, cache, env)
            finally:
                shutil.rmtree(cache, ignore_errors=True)
        return run_host(exe, args, shared, env)

    if jobs <= 1:
        return [one(k) for k in range(runs)]
    from concurrent.futures import ThreadPoolExecutor
    with ThreadPoolExecutor(jobs) as pool:
        return list(pool.map(one, range(runs)))


def summary(results) -> dict:
    return dict(collections.Counter(r.returncode for r in results))
