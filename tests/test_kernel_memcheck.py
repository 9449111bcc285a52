"""The compiled kernel under valgrind's memcheck: no read or write out of bounds, no use of
an uninitialised value, in runs that take every entry point of radau_kernel.c (the Radau
attempt, the stage tables, the end points and the output states; N = 7 and 8, radau9 and
radau13, so the four-wide blocks' edges too) at constant speed, in a
free drop, with a prescribed speed that grows its pieces, and with an input speed whose
buffers move, restored and deep-copied on the way with the original dropped (which read
freed memory before f851849).

valgrind judges the kernel's memory, not the code: an error whose stack passes through the
kernel's library fails the test, whatever else valgrind reports about CPython and the
dynamic loader (their own noise under PYTHONMALLOC=malloc).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from model.integrate import kernel

ROOT = Path(__file__).resolve().parents[1]

pytestmark = [
    pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind not installed"),
    pytest.mark.skipif(not kernel.available(), reason="no C compiler on this machine"),
]

RUN = r"""
import copy, gc, numpy as np, model
from model.dynamics.motion import InputSpeed, FreeDrop, PrescribedSpeed
from model.integrate import kernel
assert kernel.available()
cone = model.Cone.case1()
T = cone.T_sc
# N = 7 and radau9 (3 systems, 5 stages) for the kernel's edge tiles and left-over solves
for mo, N, method in ((None, 8, "radau13"), (None, 7, "radau9"), (FreeDrop(5.0), 7, "radau13"),
                      (PrescribedSpeed(lambda t: cone.V * (1 - 30 * t)), 8, "radau13")):
    s = model.Solver(cone, N, z0=1e-4, method=method,
                     **({} if mo is None else {"motion": mo}))
    for t in np.linspace(1e-5, 1.5 * T, 25):
        s.advance_to(t)
    assert s.stepper.backend.name == "compiled"
    s.states(np.linspace(1.6 * T, 2.4 * T, 7))
s = model.Solver(cone, 8, motion=InputSpeed(), z0=1e-4)
h = T / 60
for k in range(60):
    s.motion.extend(k * h, (k + 1) * h, cone.V)
    s.advance_to((k + 1) * h)
    if k == 30:
        state, other = s.get_state_data(), copy.deepcopy(s)
s.set_state_data(state)
del s
gc.collect()
for k in range(31, 50):
    other.motion.extend(k * h, (k + 1) * h, cone.V)
    other.advance_to((k + 1) * h)
print("RUN-COMPLETE")
"""

_ERROR = re.compile(r"^==\d+== (Invalid (read|write|free)|Use of uninitialised|Conditional "
                    r"jump or move depends on uninitialised|Syscall param)", re.M)


def kernel_errors(log: str) -> list:
    """valgrind's error reports (each up to the next blank report line) whose stack passes
    through the kernel's library."""
    blocks = re.split(r"^==\d+== $", log, flags=re.M)
    return [b.strip() for b in blocks if _ERROR.search(b) and "radau_kernel" in b]


def test_kernel_errors_finds_a_report_through_the_kernel():
    """The filter itself, on a report of valgrind's shape: one through the kernel is found,
    one through CPython alone is not."""
    log = ("==7== \n==7== Invalid read of size 8\n==7==    at 0x4: speed_at (in /c/radau_kernel"
           "-ab.so)\n==7==    by 0x5: radau_attempt (in /c/radau_kernel-ab.so)\n==7== \n"
           "==7== Use of uninitialised value of size 8\n==7==    at 0x6: subtype_traverse "
           "(typeobject.c:1201)\n==7== \n")
    found = kernel_errors(log)
    assert len(found) == 1 and "speed_at" in found[0]


def test_the_kernel_makes_no_memory_error():
    env = {**os.environ, "PYTHONMALLOC": "malloc", "OPENBLAS_NUM_THREADS": "1",
           "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    done = subprocess.run(["valgrind", "--error-limit=no", "--num-callers=40", sys.executable,
                           "-c", RUN], capture_output=True, text=True, env=env, timeout=600,
                          cwd=ROOT)
    assert "RUN-COMPLETE" in done.stdout, done.stderr[-3000:]
    errors = kernel_errors(done.stderr)
    assert not errors, "\n\n".join(errors[:5])
