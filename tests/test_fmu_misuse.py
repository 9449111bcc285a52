"""FMU misuse (issue 6, item 3): calls out of sequence give an error status and a log line,
never a crash.

pythonfmu 0.7.0's C++ wrapper has no FMI state machine: it forwards every call to Python,
so doStep after fmi2Terminate or setting a fixed parameter after initialisation used to run
silently. `conefmu.fmi.FmiSlave` now tracks the FMI 2.0 state and rejects such calls with a
logged SlaveError; pythonfmu maps every Python exception to fmi2Fatal (it has no path to
fmi2Error), so "error status" here means 4, logged at status 3 (our message) and 4
(pythonfmu's "Fatal py exception encountered").

All cases run on separate instances in ONE child process (tests/fmu_misuse_child.py, ~3 s),
which also frees every failed instance and then runs a fresh one: a crash anywhere would show
as a negative return code. Freeing twice is the host's bug (pythonfmu deletes the C++ component
before any FMU code can notice; glibc aborts): only the safe pattern -- forget the pointer,
`tests/support/hosts.py`'s `free_instance` -- is tested; `raw_double_free` in the child shows the
abort when run by hand.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import fmpy
import pytest

from conefmu.build import build
from support.hosts import free_instance, open_slave

HERE = Path(__file__).resolve().parent
FATAL = 4
OK = 0

# case -> (status of each call in order, phrases that must appear in the error log lines)
EXPECT = {
    "step_before_init": ([FATAL], ["fmi2DoStep called in state instantiated",
                                   "fmi2EnterInitializationMode"]),
    "step_in_initialization_mode": ([OK, OK, FATAL], ["fmi2DoStep called in state "
                                                      "initializationMode"]),
    "step_zero": ([OK, OK, OK, FATAL], ["communication step size must be > 0, got 0.0"]),
    "step_negative": ([OK, OK, OK, FATAL], ["communication step size must be > 0, got -"]),
    "step_nan": ([OK, OK, OK, FATAL], ["communication step size must be > 0, got nan"]),
    "step_skips_ahead": ([OK, OK, OK, OK, FATAL], ["last communication point"]),
    "step_goes_back": ([OK, OK, OK, OK, OK, FATAL], ["doStep starts at t = 0.0 s",
                                                     "last communication point"]),
    "fixed_parameter_after_init": ([OK, OK, OK, OK, FATAL, FATAL, FATAL],
                                   ["parameter 'h' has variability fixed",
                                    "parameter 'N' has variability fixed",
                                    "parameter 'gauge1.x_rel' has variability fixed",
                                    "cannot be set after initialisation"]),
    "set_output": ([FATAL], ["output 'a' cannot be set"]),
    "terminate_then_step": ([OK, OK, OK, OK, OK, FATAL, FATAL],
                            ["fmi2DoStep called in state terminated",
                             "parameter 'V' cannot be set after fmi2Terminate"]),
    "terminate_then_reset": ([OK] * 10, []),
    "state_restores_phase": ([OK] * 10, []),
    "calls_after_fatal": ([OK, OK, FATAL, FATAL, FATAL], ["parameter 'h'", "outside its range",
                                                          "fmi2DoStep called in state"]),
    "enter_initialization_twice": ([OK, OK, OK, FATAL], ["fmi2EnterInitializationMode called "
                                                         "in state stepComplete"]),
    "free_twice": ([OK] * 5, []),
}


@pytest.fixture(scope="module")
def unzipped(tmp_path_factory):
    fmu = build(tmp_path_factory.mktemp("misuse_fmu"), n_max=20)
    return fmpy.extract(str(fmu), unzipdir=str(tmp_path_factory.mktemp("misuse_x")))


@pytest.fixture(scope="module")
def child(unzipped):
    """All misuse cases in one child host: (return code, {case: report}, stderr)."""
    proc = subprocess.run([sys.executable, str(HERE / "fmu_misuse_child.py"), str(unzipped)],
                          capture_output=True, text=True, timeout=300, cwd=HERE)
    lines = [json.loads(s) for s in proc.stdout.splitlines() if s.startswith("{")]
    return proc.returncode, {r["name"]: r for r in lines}, proc.stderr


def test_child_host_survives_all_misuse(child):
    """No crash: exit code 0, every case reported, then a fresh instance runs fine."""
    code, out, stderr = child
    assert code == 0, f"child host died with {code} (negative = signal):\n{stderr[-3000:]}"
    assert set(EXPECT) | {"alive"} == set(out)
    alive = out["alive"]
    assert all(status == OK for _, status in alive["calls"])
    assert math.isfinite(alive["F"]) and alive["F"] > 0 and 0 < alive["a"]


@pytest.mark.parametrize("case", sorted(EXPECT))
def test_misuse_gives_error_status_and_log_line(child, case):
    _, out, _ = child
    statuses, phrases = EXPECT[case]
    report = out[case]
    assert [s for _, s in report["calls"]] == statuses, report["calls"]
    errors = [m for s, m in report["logs"] if s >= 3]
    if FATAL in statuses:
        # one line with our message (status 3) + pythonfmu's generic one per failed call
        assert len(errors) == 2 * statuses.count(FATAL), errors
        assert sum("Fatal py exception encountered" in m for m in errors) == \
            statuses.count(FATAL)
    else:
        assert errors == []
    text = "\n".join(errors)
    for phrase in phrases:
        assert phrase in text, f"{case}: {phrase!r} not in {text!r}"


def test_rejected_values_are_not_taken(child):
    _, out, _ = child
    assert out["fixed_parameter_after_init"]["unchanged"] is True
    assert math.isfinite(out["terminate_then_step"]["a_after_terminate"])   # getters allowed
    assert out["terminate_then_reset"]["a"] > 0
    assert out["state_restores_phase"]["same"] is True


def test_free_twice_is_safe_when_the_host_forgets_the_pointer(child, unzipped):
    """fmi_testing.free_instance frees once; the second call is a no-op (in the child and
    here in-process)."""
    _, out, _ = child
    assert out["free_twice"]["freed"] == [True, False]
    slave = open_slave(unzipped, unzip_dir=unzipped, instance_name="free-twice")
    assert free_instance(slave.fmu) is True
    assert slave.fmu.component is None
    assert free_instance(slave.fmu) is False
