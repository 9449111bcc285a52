"""Fuzzing the FMU (issue 6, item 4), the quick CI subset of bench/fuzz_fmu.py.

60 random parameter sets (fixed seed, every third one invalid: NaN, +-inf, negative, zero,
outside the declared range, 1e300, 1e-300, h >= R) through fmpy in child processes of 15 sets:
no host crash, no hang, no NaN/inf output under an OK status, no invalid set accepted, and the
error message of a rejected invalid set names the parameter. The full campaign (500 sets) is
`python bench/fuzz_fmu.py`. A second test injects a crash, a hang and a NaN into the harness's
children to show that it would count them.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from conefmu.build import build

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "bench" / "fuzz_fmu.py"


@pytest.fixture(scope="module")
def fmu(tmp_path_factory):
    return build(tmp_path_factory.mktemp("fuzz_fmu"), n_max=20)


def run_fuzz(fmu, tmp_path, *args, env=None, timeout=600):
    out = tmp_path / "summary.json"
    proc = subprocess.run([sys.executable, str(SCRIPT), "--fmu", str(fmu), "--json", str(out),
                           *map(str, args)], capture_output=True, text=True, timeout=timeout,
                          env=env, cwd=tmp_path)
    summary = json.loads(out.read_text()) if out.exists() else None
    return proc, summary


def test_fuzz_60_sets(fmu, tmp_path):
    proc, s = run_fuzz(fmu, tmp_path, "--sets", 60, "--batch", 15, "--seed", 20240601)
    assert s is not None, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert proc.returncode == 0, proc.stdout[-3000:]
    assert s["failures"] == [] and s["missing"] == []
    assert (s["host_crashes"], s["child_failures"], s["hangs"]) == (0, 0, 0)
    assert s["nan_under_ok"] == 0
    assert s["invalid_accepted"] == 0
    assert s["kinds"]["invalid"] == 20
    counted = s["ok"] + s["init_errors"] + s["set_errors"] + s["discards"] + s["step_errors"]
    assert counted == 60
    assert s["per_kind"]["invalid"] == {"init_error": 20}
    assert s["invalid_message_without_name"] == []
    assert s["ok"] >= 30                       # the valid sets mostly run


def test_harness_counts_crashes_hangs_and_nans(fmu, tmp_path):
    env = dict(os.environ, FUZZ_FMU_INJECT="crash:1,hang:4,nan:3")
    proc, s = run_fuzz(fmu, tmp_path, "--sets", 7, "--batch", 7, "--timeout", 5, env=env)
    assert proc.returncode == 1
    assert (s["host_crashes"], s["hangs"], s["nan_under_ok"]) == (1, 1, 1)
    assert sorted(f["set"] for f in s["failures"]) == [1, 4]
    assert [f["rc"] for f in s["failures"] if f["set"] == 1] == [-11]       # SIGSEGV
    assert s["missing"] == []                  # the sets after a crash ran in a new child
    assert s["ok"] + s["init_errors"] + s["discards"] == 4
