"""ConeFMU instances stepped in parallel by libcosim's worker threads (issue 16, Tests also).

libcosim starts std::thread::hardware_concurrency() - 1 worker threads; on a 2-core machine
that is one, and every slave steps on it: parallel doSteps never happen in the other tests.
Here a preloaded stand-in (a C file compiled by the test, LD_PRELOAD) makes
hardware_concurrency() report 8 CPUs, so libcosim runs 7 workers; 2 and 4 ConeFMU instances
with different entry speeds, stepped together, must give bit for bit the outputs of each
instance run alone (150 steps of 0.1 ms, impact and penetration stage, every Real output
after every step). The child also records on how many threads the doSteps ran (at least 2
must be seen: the workers were used) and how many were in flight at once (reported; the
GIL is released in the Radau kernel and in BLAS, so they do overlap), both with the
thread-state keeper of conefmu/fmi/threads.py (kept states per worker thread, those of ended
threads reclaimed) and without it (CONEFMU_KEEP_THREAD_STATE=0).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest

from conefmu.build import build

SHIM = r"""
#include <stdlib.h>
/* std::thread::hardware_concurrency(), as libcosimc calls it (through the PLT) */
unsigned int _ZNSt6thread20hardware_concurrencyEv(void) {
    const char *s = getenv("CONEFMU_FAKE_CPUS");
    int n = s ? atoi(s) : 8;
    return n > 0 ? (unsigned int)n : 8u;
}
"""

CHILD = r"""
import ctypes, json, sys, threading
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimObserver import CosimObserver
from libcosimpy.CosimSlave import CosimLocalSlave

log_output_level(CosimLogLevel.ERROR)
fmu = sys.argv[1]
hc = ctypes.CDLL(None)._ZNSt6thread20hardware_concurrencyEv
hc.restype = ctypes.c_uint
SPEEDS = [12.0, 10.0, 8.0, 14.0]

def run(speeds, steps=150, step_ns=100_000):
    ex = CosimExecution.from_step_size(step_ns)
    idx = [ex.add_local_slave(CosimLocalSlave(fmu_path=fmu, instance_name=f"c{i}"))
           for i in range(len(speeds))]
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    variables = list(ex.slave_variables(idx[0]))
    vr = {v.name.decode(): v.reference for v in variables}
    outs = [v.reference for v in variables if v.causality == 2 and v.type == 0]  # Real outputs
    assert len(outs) == 53, len(outs)        # 50 before m_interface, F_rest_interface, P_fe
    for i, v in zip(idx, speeds):
        assert ex.real_initial_value(i, vr["V"], v)
    rows = [[] for _ in speeds]
    for _ in range(steps):
        assert ex.step(1)
        for j, i in enumerate(idx):
            rows[j].append(list(obs.last_real_values(i, outs)))
    return rows

alone = [run([v])[0] for v in SPEEDS]
import conefmu.fmi as F                 # the FMU's own copy, imported by the runs above
seen, lock, flight = set(), threading.Lock(), {"now": 0, "max": 0}
plain = F.FmiSlave.do_step

def do_step(self, t, h):
    with lock:
        flight["now"] += 1
        flight["max"] = max(flight["max"], flight["now"])
        seen.add(threading.get_native_id())
    try:
        return plain(self, t, h)
    finally:
        with lock:
            flight["now"] -= 1

F.FmiSlave.do_step = do_step
out = {"hardware_concurrency": hc(), "cases": {}}
for K in (2, 4):
    seen.clear()
    flight["max"] = 0
    rows = run(SPEEDS[:K])
    out["cases"][str(K)] = {"same": [rows[j] == alone[j] for j in range(K)],
                            "differ": rows[0] != rows[1], "threads": len(seen),
                            "max_in_flight": flight["max"]}
ts = F.THREAD_STATES
out["keeper"] = {"enabled": ts.enabled, "kept": ts.kept_total, "reclaimed": ts.reclaimed_total,
                 "left": ts.kept_states()}
print("RESULT " + json.dumps(out))
"""


def _compiler():
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    cc = _compiler()
    if cc is None:
        pytest.skip("no C compiler (cc, gcc, clang or $CC) for the hardware_concurrency stand-in")
    if not sys.platform.startswith("linux"):
        pytest.skip("LD_PRELOAD stand-in: Linux only")
    folder = tmp_path_factory.mktemp("parallel")
    (folder / "hc.c").write_text(SHIM)
    shim = folder / "libhc.so"
    subprocess.run([cc, "-shared", "-fPIC", "-O2", "-o", str(shim), str(folder / "hc.c")],
                   check=True, capture_output=True)
    return build(folder / "fmu", n_max=20), shim


@pytest.mark.parametrize("keep", ["1", "0"], ids=["thread-states-kept", "keeper-off"])
def test_parallel_instances_equal_single_runs(setup, keep):
    fmu, shim = setup
    env = dict(os.environ, LD_PRELOAD=str(shim), CONEFMU_FAKE_CPUS="8",
               CONEFMU_KEEP_THREAD_STATE=keep)
    proc = subprocess.run([sys.executable, "-c", CHILD, str(fmu)], capture_output=True,
                          text=True, timeout=600, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:] + proc.stdout[-2000:]
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    out = json.loads(line[len("RESULT "):])
    if out["hardware_concurrency"] != 8:
        pytest.skip("the LD_PRELOAD stand-in for hardware_concurrency had no effect")
    print(json.dumps(out))
    for K, case in out["cases"].items():
        assert all(case["same"]), f"{K} instances: {case}"
        assert case["differ"]                       # the instances really are different runs
        assert case["threads"] >= 2, f"{K} instances stepped on one thread only: {case}"
    keeper = out["keeper"]
    if keep == "1" and keeper["enabled"]:
        assert keeper["kept"] >= 2
        # only the states of the last execution's workers may be left (7 threads)
        assert keeper["left"] <= 7 and keeper["kept"] - keeper["reclaimed"] <= 7, keeper
    else:
        assert keeper["kept"] == 0
