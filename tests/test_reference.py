"""The library against the committed reference trajectories (tests/reference/, written by
tests/reference/make_reference.py at a validated commit, see cases.json).

Tolerance: 1e-7 of each column's largest value. The same code reproduces the files exactly
and the numpy fallback of the Radau kernel to 4e-13 (measured 2026-12-17); another machine's
BLAS may change a step decision, which moves a result by the integration error at rtol 1e-9,
at most 4e-8 of the peaks on strain and force (docs/performance.md). A change of the physics
of 0.1 % on any output is 1e4 times the tolerance."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent / "reference"))
import make_reference as ref  # noqa: E402

TOLERANCE = 1e-7


@pytest.mark.parametrize("name", sorted(ref.CASES))
def test_library_reproduces_the_reference(name):
    want = ref.load(name)
    got = ref.compute(name)
    assert set(want) == set(ref.columns())
    np.testing.assert_array_equal(got["t"], want["t"])
    bad = []
    for c in ref.columns():
        scale = np.abs(want[c]).max()
        err = np.abs(got[c] - want[c]).max()
        if not err <= TOLERANCE * scale:
            bad.append(f"{c}: {err:.3g} of {scale:.3g}")
    assert not bad, f"{name}: " + "; ".join(bad)


def test_reference_cases_exercise_both_stages_and_all_regimes():
    """The files hold what the FMU and library tests rely on: both stages, and impulsive,
    dynamic and quasi-static impacts (T_im/T_1^(w) 0.56, 0.82, 1.13, 2.26)."""
    import model
    regimes = set()
    for name in ref.CASES:
        data = ref.load(name)
        assert set(np.unique(data["stage"])) == {1.0, 2.0}, name
        regimes.add(model.regime(model.time_ratio(ref.cone_of(name))))
    assert regimes == {"impulsive", "dynamic", "quasi-static"}
