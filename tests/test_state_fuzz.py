"""Fuzzing restored solver states, the quick CI subset of bench/fuzz_state_data.py.

1 000 mutations of real states (fixed seed; one to three nodes changed: numbers to NaN,
inf, 0, huge, another type; arrays cut, grown, transposed, retyped, emptied; keys dropped
or added), each restored into a fresh solver and run for 5 steps in a child process: every
outcome is a refusal by the state's checks, a run, or the model's own error; no other
exception, no NaN or inf output, no child that dies or hangs. Then 500 mutations of
ConeFMU states through fmpy (the FMU's own state format decoded, mutated, encoded again,
fmi2DeSerializeFMUstate + fmi2SetFMUstate into a new instance, 5 doSteps): every refusal and
every failed step logs its reason, no exception of another kind, no NaN output under an OK
status, no host crash; and 300 of DropBody's states the same way. A test injects a crash
and a hang into the harness's children to show that it counts them, and one checks that
bench/fuzz_state_bytes.py (the byte format's coverage-guided fuzzer, run by hand with
atheris) frames its inputs as states `loads` reads.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from conefmu.build import build, build_body

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "bench" / "fuzz_state_data.py"


def run_fuzz(tmp_path, *args, env=None):
    out = tmp_path / "summary.json"
    proc = subprocess.run([sys.executable, str(SCRIPT), "--json", str(out), *map(str, args)],
                          capture_output=True, text=True, timeout=900, env=env, cwd=ROOT)
    return proc, json.loads(out.read_text()) if out.exists() else None


def test_fuzz_1000_restored_states(tmp_path):
    proc, s = run_fuzz(tmp_path, "--mutations", 1000, "--batch", 500, "--seed", 20261222)
    assert s is not None, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert s["failures"] == [], s["failures"][:5]
    assert proc.returncode == 0 and s["recorded"] == 1000
    counts = s["counts"]
    assert set(counts) <= {"refused", "ran", "run_error"}
    # the mutations reach past the checks: some states run, some fail in the model
    assert counts["refused"] > 500 and counts["ran"] > 50 and counts["run_error"] > 50


@pytest.fixture(scope="module")
def fmu(tmp_path_factory):
    return build(tmp_path_factory.mktemp("state_fuzz_fmu"), n_max=20)


def _fmu_campaign(tmp_path, fmu, mutations, min_refused, reasons):
    """A campaign of `mutations` through fmpy: no failure, everything recorded, at least
    `min_refused` refusals and 50 runs, and the refusals name what is wrong (`reasons`)."""
    proc, s = run_fuzz(tmp_path, "--fmu", fmu, "--mutations", mutations, "--batch",
                       mutations // 2, "--seed", 20261222)
    assert s is not None, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert s["failures"] == [], s["failures"][:5]
    assert proc.returncode == 0 and s["recorded"] == mutations
    counts = s["counts"]
    assert set(counts) <= {"refused", "ran", "run_error", "unencodable"}
    assert counts["refused"] > min_refused and counts["ran"] > 50
    said = " ".join(s["messages"])
    for words in reasons:
        assert words in said


def test_fuzz_500_fmu_states(fmu, tmp_path):
    # the refusals name a parameter, a variable, a part of the solver
    _fmu_campaign(tmp_path, fmu, 500, 250, ("parameter '", "FMU state refused: stepper",
                                            "FMU state: Real variable"))


def test_fuzz_300_drop_body_states(tmp_path_factory, tmp_path):
    """DropBody's states (the body of the coupled drop, in four scenes with inputs that change
    every step): every refusal names its reason, no crash, no NaN under an OK status."""
    body = build_body(tmp_path_factory.mktemp("state_fuzz_body"))
    _fmu_campaign(tmp_path, body, 300, 100, ("FMU state refused: body",
                                             "FMU state: Real variable", "parameter '"))


def test_harness_counts_crashes_and_hangs(tmp_path):
    env = dict(os.environ, FUZZ_STATE_INJECT="crash:2,hang:5")
    proc, s = run_fuzz(tmp_path, "--mutations", 8, "--batch", 8, "--timeout", 10, env=env)
    assert proc.returncode == 1
    failed = {r["i"]: r["outcome"] for r in s["failures"]}
    assert failed == {2: "child_died", 5: "hang"}
    assert s["recorded"] == 8                  # the batch went on after each


def test_the_byte_fuzzers_inputs_frame_valid_states(tmp_path):
    """bench/fuzz_state_bytes.py (run by hand, with atheris): its seeds, framed as the fuzzer
    frames every input (lengths and SHA-256 around header | payload), are states `loads`
    reads, so the fuzzer starts inside the format rather than at its checksum; and one byte
    changed in the header still frames a checksum-valid input (refused, if at all, by what
    the header says)."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("fuzz_state_bytes",
                                                  ROOT / "bench" / "fuzz_state_bytes.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    fmt = bench._format()
    bench._seeds(fmt, tmp_path)
    seeds = sorted(tmp_path.iterdir())
    assert len(seeds) == 3
    for seed in seeds:
        data = seed.read_bytes()
        k = int.from_bytes(data[:2], "little") % (len(data) - 1)
        meta, tree = fmt.loads(bench._frame(fmt, data[2:], k))
        assert meta == {"fmu": "ConeFMU"} and tree
        changed = bytearray(data)
        changed[10] ^= 0x01
        try:
            fmt.loads(bench._frame(fmt, bytes(changed[2:]), k))
        except fmt.StateError as exc:
            assert "checksum" not in str(exc)
