"""bench/work_precision.py is a bench (issue 15, item 4): what its charts claim (which method
is cheaper at a given error, the SUMMARY ratios against their targets) is CPU time, measured
by running it (`python bench/work_precision.py [--quick]`, docs/performance.md), not by a
test: the house rules forbid timed tests, and its quick mode took 42 s of CI to check only
that ratios were positive and fractions in [0, 1].

What a test can check without timing is that the SUMMARY keys are computed as the bench's
docstring defines them: "CPU at error 1e-6" is the cheapest CPU on a method's line whose
error is <= 1e-6, by log-log interpolation between neighbouring runs of its ladder, none if
the line never reaches it; a ratio is CPU(other) / CPU(default), none if either is missing.
The expected values below are worked out by hand from the definitions."""

from __future__ import annotations

import importlib.util
import math
import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wp():
    """The bench module, imported without leaving its one-BLAS-thread settings behind."""
    saved = dict(os.environ)
    try:
        spec = importlib.util.spec_from_file_location("work_precision",
                                                      ROOT / "bench" / "work_precision.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    finally:
        os.environ.clear()
        os.environ.update(saved)
    return module


def test_cost_at_interpolates_log_log_where_the_line_crosses_the_target(wp):
    # errors 1e-4, 1e-5, 1e-7 at CPU 1, 2, 8 s: 1e-6 lies between the last two, half way in
    # log(error) (log(1e-6/1e-5) / log(1e-7/1e-5) = 1/2), so at the geometric mean of 2 and 8
    line = [(1.0, 1e-4), (2.0, 1e-5), (8.0, 1e-7)]
    assert wp.cost_at(line, 1e-6) == pytest.approx(math.sqrt(2.0 * 8.0), rel=1e-12)
    # a run within the target counts at its own CPU if cheaper than any interpolation
    assert wp.cost_at([(1.0, 1e-4), (3.0, 1e-6)], 1e-6) == pytest.approx(3.0, rel=1e-14)
    assert wp.cost_at([(5.0, 1e-7), (1.0, 1e-3)], 1e-6) == pytest.approx(
        math.exp(math.log(5.0) + 0.25 * (math.log(1.0) - math.log(5.0))), rel=1e-12)


def test_cost_at_is_none_where_the_line_never_reaches_the_target(wp):
    assert wp.cost_at([(1.0, 1e-3), (2.0, 1e-4), (4.0, 2e-6)], 1e-6) == math.inf
    # failed runs (non-finite or zero error, no CPU) are not points of the line
    assert wp.cost_at([(1.0, math.nan), (2.0, 0.0), (0.0, 1e-8)], 1e-6) == math.inf


def test_a_ratio_is_other_over_default_and_none_when_either_is_missing(wp):
    assert wp._ratio(30.0, 1.5) == pytest.approx(20.0, rel=1e-15)
    assert wp._ratio(math.inf, 1.0) is None
    assert wp._ratio(1.0, math.inf) is None
    assert wp._ratio(1.0, 0.0) is None


def test_crossings_use_only_the_runs_that_finished(wp):
    ok = {"status": "ok"}
    panel = {"lines": {
        "radau13": [dict(ok, cpu=1.0, errors={"all": 1e-5}),
                    dict(ok, cpu=4.0, errors={"all": 1e-7})],
        "RK45": [dict(ok, cpu=2.0, errors={"all": 1e-5}),
                 {"status": "budget", "cpu": 0.5, "errors": {"all": 1e-9}}],
    }}
    got = wp.crossings(panel, "all")
    assert got["radau13"] == pytest.approx(2.0, rel=1e-12)        # sqrt(1 * 4)
    assert got["RK45"] == math.inf                                 # its 1e-9 run did not finish
