"""Repeated instances in one process (issue 6, item 5, FMU part): memory stays flat.

Runs bench/fmu_cycles.py's child (a fresh process importing only fmpy) on the FMU:

* 1000 bare instantiate/free cycles (~3 s): from cycle 100 to 1000 RSS grows by at most
  2.5 MiB (2.8 kB per cycle). Measured: ~1.1 MiB (1.2 kB per cycle), all of it pythonfmu's
  findClass leaking a list of the class's MRO and 12 repr strings per instantiate, plus the
  sys.path string. Before conefmu/build.py bound the existing class on re-execution, the class
  re-created by every instantiate leaked 4.3-5 kB per cycle (3.7-4.3 MiB, and sys.path grew by
  one entry per cycle), which this bound and the exact checks below reject; RSS pages and
  malloc arenas make finer RSS bounds flaky.
* 200 cycles whose initialisation fails (fmi2Fatal) then free, and 60 cycles with a full
  run (init, 2 doSteps, all outputs, terminate): the same object-level checks, RSS growth
  below 2 MiB (measured: < 0.5 MiB). A leaked Solver (its 401 x 20 deflection operator alone
  is 64 kB) would add at least 3.75 MiB over 60 cycles.

Object-level checks, exact or nearly: the number of live slave classes and instances, the
reference count of the slave module's namespace and the length of sys.path stay constant;
gc-tracked objects grow by at most one per cycle (the leaked MRO list) plus a little slack.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import fmpy
import pytest

from conefmu.build import build

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("fmu_cycles", ROOT / "bench" / "fmu_cycles.py")
fmu_cycles = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(fmu_cycles)

MIB = 1024


@pytest.fixture(scope="module")
def unzipped(tmp_path_factory):
    fmu = build(tmp_path_factory.mktemp("cycles_fmu"), n_max=20)
    return fmpy.extract(str(fmu), unzipdir=str(tmp_path_factory.mktemp("cycles_x")))


def check_flat(report):
    s = report["samples"]
    first = s[0]
    for x in s:
        assert x["slave_instances"] == 0, x
        for key in ("slave_classes", "namespace_refs", "sys_path"):
            assert x[key] == first[key], (key, x, first)
    cycles = s[-1]["cycles"] - first["cycles"]
    assert s[-1]["gc_objects"] - first["gc_objects"] <= cycles + 50, s


def test_1000_instantiate_free_cycles(unzipped):
    r = fmu_cycles.measure(unzipped, "bare", cycles=1000, every=100)
    check_flat(r)
    assert r["samples"][-1]["cycles"] == 1000
    assert r["rss_growth_kib"] <= 2.5 * MIB, r["samples"]


@pytest.mark.parametrize("mode, cycles", [("fail", 200), ("run", 60)])
def test_failed_and_full_runs_do_not_leak(unzipped, mode, cycles):
    r = fmu_cycles.measure(unzipped, mode, cycles=cycles, every=cycles // 4)
    check_flat(r)
    growth = r["samples"][-1]["rss_kib"] - r["samples"][0]["rss_kib"]
    assert growth <= 2 * MIB, r["samples"]
