"""Host-side helpers to exercise an FMU built with :mod:`conefmu.fmi` (tests, benches).

* :func:`open_slave` -- fmpy ``FMU2Slave`` instantiated with a logger that records every
  message (fmpy's default logger only prints, and pythonfmu sends nothing unless
  ``loggingOn`` is true).
* :func:`set_values` -- set variables by name; :func:`free_instance` -- free once
  (fmpy's freeInstance twice on one instance aborts the host); :func:`rss_kib`.
* :func:`exit_stress` -- run many host processes that make the FMU fail and exit
  without freeing it (what fmpy does after an error), and count their exit codes.
  ``python tests/support/hosts.py stress FMU '{"mass": -1}' --runs 200 [--no-workaround]``
  runs the experiment from the shell.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from ctypes import byref
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Tuple, Union

import fmpy
from fmpy.fmi1 import calloc, free
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)
from fmpy.logging import addLoggerProxy

REPO_ROOT = Path(__file__).resolve().parents[2]


@dataclass
class LogRecord:
    status: int  # fmi2Status: 0 ok, 1 warning, 2 discard, 3 error, 4 fatal
    category: str
    message: str


@dataclass
class Slave:
    """An instantiated FMU plus what a test needs around it."""

    fmu: FMU2Slave
    model_description: object
    vr: Dict[str, int]
    logs: List[LogRecord] = field(default_factory=list)
    _callbacks: object = None  # keep the ctypes callbacks alive as long as the FMU

    def messages(self, min_status: int = 0) -> List[str]:
        return [r.message for r in self.logs if r.status >= min_status]


def open_slave(
    fmu_path: Union[str, Path],
    unzip_dir: Optional[Union[str, Path]] = None,
    instance_name: str = "instance",
    logging_on: bool = True,
) -> Slave:
    """Extract (unless ``unzip_dir`` is an extracted FMU) and instantiate a CS FMU."""
    md = fmpy.read_model_description(str(fmu_path))
    if unzip_dir is None:
        unzip_dir = fmpy.extract(str(fmu_path))
    slave = Slave(
        fmu=None, model_description=md, vr={v.name: v.valueReference for v in md.modelVariables}
    )

    def logger(_env, _instance, status, category, message):
        slave.logs.append(
            LogRecord(
                status,
                (category or b"").decode(errors="replace"),
                (message or b"").decode(errors="replace"),
            )
        )

    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(logger)
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    # The fmi2 logger is variadic; the native proxy does the printf formatting.
    addLoggerProxy(byref(callbacks))
    slave._callbacks = callbacks

    slave.fmu = FMU2Slave(
        guid=md.guid,
        unzipDirectory=str(unzip_dir),
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName=instance_name,
    )
    slave.fmu.instantiate(callbacks=callbacks, loggingOn=logging_on)
    return slave


def set_values(slave: Slave, values: Dict[str, Union[float, int, bool]]) -> None:
    """Set variables by name, dispatching on the declared type."""
    types = {v.name: v.type for v in slave.model_description.modelVariables}
    for name, value in values.items():
        vr = [slave.vr[name]]
        kind = types[name]
        if kind == "Real":
            slave.fmu.setReal(vr, [float(value)])
        elif kind == "Integer":
            slave.fmu.setInteger(vr, [int(value)])
        elif kind == "Boolean":
            slave.fmu.setBoolean(vr, [bool(value)])
        else:
            slave.fmu.setString(vr, [str(value)])


def free_instance(fmu: FMU2Slave) -> bool:
    """fmi2FreeInstance and unload the library, at most once per instance.

    fmpy's ``FMU2Slave.freeInstance`` passes the component pointer again on a second
    call: pythonfmu's ``fmi2FreeInstance`` then deletes an already deleted C++ object
    (glibc aborts the host: "free(): double free detected in tcache 2") and the library
    handle is ``dlclose``d twice.  The FMU cannot detect this (nothing of it is left to
    run), so the host must forget the pointer, as done here: afterwards
    ``fmu.component`` is None, and ``fmi2FreeInstance(NULL)`` is a no-op in pythonfmu as
    the standard requires.  Any other call on a freed instance is still undefined
    behaviour (pythonfmu dereferences the NULL component): drop the object.
    Returns True if this call freed the instance, False if it was already freed.
    """
    if getattr(fmu, "component", None) is None:
        return False
    try:
        fmu.freeInstance()
    finally:
        fmu.component = None
    return True


def rss_kib() -> int:
    """Resident set size of this process in KiB (VmRSS of /proc/self/status; Linux)."""
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise RuntimeError("VmRSS not found in /proc/self/status")


# --------------------------------------------------------------------------------------
# Exit-time crash stress test
# --------------------------------------------------------------------------------------


# The child host, kept minimal (sys, json, fmpy): every extra import shifts the heap
# layout at exit and, measured here, makes the abort rarer (~1 % instead of ~40 %).
_CHILD = """
import json, sys
import fmpy

start_values = json.loads(sys.argv[2])
messages = []

def logger(env, instance, status, category, message):
    if status >= 3:
        messages.append(message.decode(errors="replace"))

error = None
try:
    # fmpy raises on the failing call and never frees the instance, so the FMU's
    # library is still loaded when this process exits.
    fmpy.simulate_fmu(sys.argv[1], start_values=start_values, logger=logger, debug_logging=True)
except Exception as exc:
    error = str(exc)
print(json.dumps({"error": error, "messages": messages}), flush=True)
"""


def _child_env(workaround: bool, tmp: str) -> Dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO_ROOT), env.get("PYTHONPATH", "")]).rstrip(
        os.pathsep
    )
    env["TMPDIR"] = tmp  # fmpy leaves its extraction directory behind after an error
    if workaround:
        env.pop("CONEFMU_NO_EXIT_WORKAROUND", None)
    else:
        env["CONEFMU_NO_EXIT_WORKAROUND"] = "1"
    return env


def exit_stress(
    fmu_path: Union[str, Path],
    start_values: Dict[str, float],
    runs: int,
    jobs: int = 0,
    workaround: bool = True,
    timeout: float = 120.0,
) -> Tuple[collections.Counter, List[dict]]:
    """Run ``runs`` child hosts; return (Counter of return codes, per-run details).

    Return code -6 is SIGABRT (glibc's "corrupted double-linked list" abort), -11
    SIGSEGV.  Whether the double release at exit hits a live heap bin depends on the
    heap layout, which shifts with the environment, the interpreter path and the
    directory listings Python reads at start-up; so the abort rate without the
    workaround varies from 0 to ~40 % between otherwise identical set-ups.  Use
    :func:`valgrind_exit_errors` for a deterministic check.
    """
    jobs = jobs or max(2, os.cpu_count() or 2)
    fmu_path = Path(fmu_path).resolve()  # the children run in a scratch directory
    # sys.executable as it is: its real path is the base interpreter, outside the virtual
    # environment (no fmpy there on a clean machine).
    cmd = [sys.executable, "-c", _CHILD, str(fmu_path), json.dumps(start_values)]
    with tempfile.TemporaryDirectory(prefix="conefmu_stress_") as tmp:
        env = _child_env(workaround, tmp)

        def one(_):
            proc = subprocess.run(
                cmd, env=env, cwd=tmp, capture_output=True, text=True, timeout=timeout
            )
            out = None
            for line in proc.stdout.splitlines():
                if line.startswith("{"):
                    out = json.loads(line)
            return dict(rc=proc.returncode, out=out, stderr=proc.stderr[-2000:])

        with ThreadPoolExecutor(max_workers=jobs) as pool:
            results = list(pool.map(one, range(runs)))
    return collections.Counter(r["rc"] for r in results), results


def valgrind_exit_errors(
    fmu_path: Union[str, Path],
    start_values: Dict[str, float],
    workaround: bool = True,
    timeout: float = 600.0,
) -> Tuple[List[str], str]:
    """Run one child host under valgrind; return (error reports involving the FMU, log).

    Without the workaround this deterministically reports the "Invalid read of size 4
    at finalizePythonInterpreter ... by _dl_fini" on a block freed by the exit
    handlers, whether or not glibc happens to abort.  Reports from the dynamic loader
    itself (glibc's own rpath strncmp false positives) are not returned.
    """
    fmu_path = Path(fmu_path).resolve()
    model_identifier = fmpy.read_model_description(str(fmu_path)).coSimulation.modelIdentifier
    with tempfile.TemporaryDirectory(prefix="conefmu_valgrind_") as tmp:
        log_file = Path(tmp, "valgrind.log")
        cmd = [
            "valgrind",
            "--error-exitcode=0",
            f"--log-file={log_file}",
            sys.executable,
            "-c",
            _CHILD,
            str(fmu_path),
            json.dumps(start_values),
        ]
        subprocess.run(
            cmd, env=_child_env(workaround, tmp), cwd=tmp, capture_output=True, timeout=timeout
        )
        log = log_file.read_text(errors="replace")
    blocks, current = [], []
    for line in log.splitlines():
        body = line.split("== ", 1)[-1] if line.startswith("==") else line
        if body.strip() == "" or line.rstrip().endswith("=="):
            if current:
                blocks.append("\n".join(current))
            current = []
        else:
            current.append(body)
    if current:
        blocks.append("\n".join(current))
    hits = [
        b
        for b in blocks
        if (b.startswith("Invalid") or "uninitialised" in b)
        and ("finalizePythonInterpreter" in b or f"{model_identifier}.so" in b)
    ]
    return hits, log


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python tests/support/hosts.py")
    sub = parser.add_subparsers(dest="cmd", required=True)
    stress = sub.add_parser("stress", help="count exit codes of many error-exit children")
    stress.add_argument("fmu")
    stress.add_argument("start_values")
    stress.add_argument("--runs", type=int, default=200)
    stress.add_argument("--jobs", type=int, default=0)
    stress.add_argument("--no-workaround", action="store_true")
    args = parser.parse_args(argv)
    codes, _ = exit_stress(
        args.fmu,
        json.loads(args.start_values),
        args.runs,
        args.jobs,
        workaround=not args.no_workaround,
    )
    print(json.dumps({str(k): v for k, v in sorted(codes.items())}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
