"""Property tests (issue 6, item 2): across physical ranges, `simulate` either raises a documented
error or returns finite results that satisfy the model's invariants.

Cones are drawn from realistic ranges: R 0.1-3 m, h/R 1e-3-0.06 (membrane-dominated thin shells
to thick ones past the thin-shell warning), beta 2-25 deg (past the Wagner warning), V 0.5-30
m/s, E 1-250 GPa (polymers and composites to steel), rho_s 900-8000 kg/m^3, nu 0.2-0.45, sea or
fresh water; N in 3..12 keeps each run short. The flexible end (thin, soft, fast) is where the
Wagner condition (3.37) can fail: that must be a `WagnerBreakdown`, never a silent curve.

Invariants checked on every successful run:
* a(0) = 0, a increases strictly during the impact stage, a < R before t* and a = R from t* on
  (stage 2 exactly when t >= t*), and the Wagner condition t = pi a / 4 + b.Q(a) (3.20) holds;
* w = w_x = 0 at both edges x = 0 and x = R (exactly, from the mode derivatives, and by finite
  differences of Result.w);
* the penetration-stage energy E = 1/2 b'^T M b' + b^T K b / (2 alpha) is constant;
* a second identical run gives bit-identical results.

The examples are derandomized (the same cases each run, no example database) so that CI is
reproducible; set CONEFMU_PROPERTY_EXAMPLES=200 to explore more, with fresh random draws.

An example that ends in a documented error checks nothing of the invariants, so each test
counts its examples and requires a minimum share of completed runs (MIN_COMPLETED, below the
share measured on the derandomized draws with a stated margin): a change that made every
run break down (or fail) fails the test instead of passing it vacuously.
"""

from __future__ import annotations

import math
import os
import warnings
from collections import Counter

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from model import Cone, SolverError, WagnerBreakdown, simulate
from model.core import tables as tables_module

DEG = math.pi / 180.0
_EXPLORE = os.environ.get("CONEFMU_PROPERTY_EXAMPLES")
N_EXAMPLES = int(_EXPLORE) if _EXPLORE else 25       # about 0.4 s of CPU per run


# Completed share measured on the derandomized examples (2026-12-22): 19 of 25 shell runs
# (0.76; the rest WagnerBreakdown), 20 of 25 plate, quasi-static and rigid runs (0.80), 8 of
# 10 grid runs (0.80). The minimum is about two thirds of each, a margin for other draws
# (CONEFMU_PROPERTY_EXAMPLES) and for a change of the breakdown boundary.
MIN_COMPLETED = {"shell": 0.5, "models": 0.55, "grid": 0.5}


def _require_share(outcomes: Counter, minimum: float, what: str) -> None:
    n = sum(outcomes.values())
    done = outcomes["finite results"]
    assert n >= 5, f"{what}: only {n} examples ran"
    assert done >= minimum * n, (f"{what}: only {done} of {n} examples completed "
                                 f"({dict(outcomes)}), fewer than the minimum share {minimum}")


def _settings(fraction: float = 1.0):
    return settings(max_examples=max(5, int(N_EXAMPLES * fraction)), deadline=None,
                    derandomize=not _EXPLORE, database=None,
                    suppress_health_check=[HealthCheck.too_slow])


@pytest.fixture(scope="module", autouse=True)
def _fresh_disk_cache(tmp_path_factory):
    """Every nu drawn builds its own stiffness table: keep them out of the user's cache."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("CONEFMU_CACHE_DIR", str(tmp_path_factory.mktemp("conefmu-cache")))
        tables_module._tables.cache_clear()
        tables_module._hydro.cache_clear()
        yield
        tables_module._tables.cache_clear()
        tables_module._hydro.cache_clear()


def _log_uniform(lo: float, hi: float):
    return st.floats(math.log10(lo), math.log10(hi)).map(lambda e: min(max(10.0 ** e, lo), hi))


@st.composite
def cones(draw) -> Cone:
    R = draw(_log_uniform(0.1, 3.0))
    h = R * draw(_log_uniform(1e-3, 0.06))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)      # beta > 20 deg, h/R > 0.05
        return Cone(h=h, beta=draw(st.floats(2.0, 25.0)) * DEG, V=draw(_log_uniform(0.5, 30.0)),
                    R=R, E=draw(_log_uniform(1e9, 2.5e11)), rho_s=draw(st.floats(900.0, 8000.0)),
                    nu=draw(st.floats(0.2, 0.45)), rho=draw(st.floats(998.0, 1030.0)))


n_modes = st.integers(3, 12)


def _times(cone: Cone) -> np.ndarray:
    """0 to 4 T_sc: past t* (pi/4 T_sc for a rigid cone, later for an elastic one)."""
    return np.linspace(0.0, 4.0 * cone.T_sc, 49)


def _run(cone: Cone, N: int, outcomes: Counter):
    """A Result, or None after checking that the failure is a documented one; the outcome is
    counted in `outcomes`."""
    try:
        res = simulate(cone, n_modes=N, t_eval=_times(cone))
    except WagnerBreakdown as exc:
        _outcome(outcomes, "WagnerBreakdown")
        assert 0.0 <= exc.a < 1.0 and "Wagner condition" in str(exc), exc
        return None
    except SolverError as exc:
        _outcome(outcomes, "SolverError")
        assert str(exc), "SolverError without a message"
        return None
    _outcome(outcomes, "finite results")
    return res


def _outcome(outcomes: Counter, what: str) -> None:
    event(what)
    outcomes[what] += 1


def _fields(res) -> dict:
    R = res.cone.R
    gauges = np.array([0.25, 0.5, 0.95]) * R
    out = {"a": res.a, "adot": res.adot, "b": res.b, "bdot": res.bdot, "F": res.F,
           "w": res.w(np.linspace(0.0, R, 101)), "p": res.pressure(np.array([0.0, 0.5, 0.9]) * R)}
    out.update({f"strain_{k}": v for k, v in res.strains(gauges).items()})
    return out


# --------------------------------------------------------------------------------------------
def test_physical_inputs_give_documented_error_or_valid_results():
    outcomes = Counter()

    @_settings()
    @given(cone=cones(), N=n_modes)
    def check(cone, N):
        res = _run(cone, N, outcomes)
        if res is None:
            return
        fields = _fields(res)
        for name, value in fields.items():
            assert np.all(np.isfinite(value)), f"non-finite {name} for {cone}, N = {N}"
        _check_wetted_radius(res)
        _check_edges(res)
        _check_energy(res)
        again = _fields(simulate(cone, n_modes=N, t_eval=_times(cone)))
        for name, value in fields.items():
            assert np.array_equal(value, again[name]), f"{name} differs on a second run"

    check()
    _require_share(outcomes, MIN_COMPLETED["shell"], "shell runs")


def _check_wetted_radius(res):
    cone, R = res.cone, res.cone.R
    assert res.t_star is not None, "t* not reached by 4 T_sc"
    t_star = res.t_star
    assert math.isfinite(t_star) and t_star > 0
    impact = res.stage == 1
    np.testing.assert_array_equal(impact, res.t < t_star)
    assert res.a[0] == 0.0
    assert np.all(res.a[impact] < R) and np.all(res.a[~impact] == R)
    assert np.all(np.diff(res.a[impact]) > 0), "a(t) not increasing in the impact stage"
    assert np.all(np.diff(res.a) >= 0)
    # Wagner condition (3.20), dimensionless: t = pi a / 4 + b . Q(a) on the impact stage
    d = [s.dimless for s in res.snapshots if s.stage == 1]
    a = np.array([x["a"] for x in d])
    b = np.array([x["b"] for x in d])
    t = np.array([x["t"] for x in d])
    Q = res.tables.hydro.Q(a)
    np.testing.assert_allclose(math.pi / 4 * a + (b * Q).sum(axis=1), t, rtol=0, atol=1e-9)
    # a -> R at t*: just before t* (inside the last step) a < R, at t* a = R
    solver = res.solver
    tau_star = t_star / cone.T_sc
    tau = max(solver.t_step_start, tau_star * (1 - 1e-9))
    before = solver.advance_to(tau * cone.T_sc)
    assert before.stage == 1 and 0.999 * R < before.a < R, (before.stage, before.a / R)
    at = solver.advance_to(t_star)                         # t* itself, to rounding
    assert at.a == pytest.approx(R, rel=1e-12)
    after = solver.advance_to(t_star * (1 + 1e-12))
    assert after.stage == 2 and after.a == R


def _check_edges(res):
    R = res.cone.R
    w_all = res.w(np.linspace(0.0, R, 401))
    w_max = np.abs(w_all).max()
    if w_max == 0.0:
        return
    w_edges = res.w(np.array([0.0, R]))
    assert np.abs(w_edges).max() <= 1e-12 * w_max, np.abs(w_edges).max() / w_max
    # exact slope from the mode derivatives psi_n'(r): dw/dx = sum b_n psi_n'(x/R) / R
    slope = res.b @ res.tables.modes.psi(np.array([0.0, 1.0]), 1) / R
    assert np.abs(slope).max() <= 1e-10 * w_max / R, np.abs(slope).max() * R / w_max
    # finite differences of Result.w: O(dx) at x = R, O(dx log dx) at x = 0
    dx = 1e-7 * R
    w = res.w(np.array([0.0, dx, R - dx, R]))
    fd = np.stack([(w[:, 1] - w[:, 0]) / dx, (w[:, 3] - w[:, 2]) / dx], axis=1)
    assert np.abs(fd).max() <= 1e-2 * w_max / R, np.abs(fd).max() * R / w_max


def _check_energy(res):
    snaps = [s for s in res.snapshots if s.stage == 2]
    assert len(snaps) >= 2, "too few samples in the penetration stage"
    pen = res.solver.penetration
    tables, d0 = res.tables, snaps[0].dimless
    M = tables.M(d0["gamma"])                                # I + gamma S(1)
    K = tables.K(res.solver.delta)                           # D + delta T
    alpha = res.solver.alpha
    E_pen = np.array([pen.energy(s.dimless["b"], s.dimless["bdot"]) for s in snaps])
    E_own = np.array([0.5 * s.dimless["bdot"] @ M @ s.dimless["bdot"]
                      + s.dimless["b"] @ K @ s.dimless["b"] / (2 * alpha) for s in snaps])
    assert np.all(E_pen > 0)
    np.testing.assert_allclose(E_own, E_pen, rtol=1e-12)
    drift = np.abs(E_pen - E_pen[0]).max() / E_pen[0]
    assert drift < 1e-10, drift


# --------------------------------------------------------------------------------------------
def test_other_models_give_documented_error_or_finite_results():
    """Scolan's plate (delta = 0, the flexible extreme) and the closed forms."""
    outcomes = Counter()

    @_settings()
    @given(cone=cones(), N=n_modes,
           model_name=st.sampled_from(["plate", "quasistatic", "rigid"]))
    def check(cone, N, model_name):
        try:
            res = simulate(cone, n_modes=N, t_eval=_times(cone), model=model_name)
        except (WagnerBreakdown, SolverError) as exc:
            _outcome(outcomes, type(exc).__name__)
            assert model_name == "plate"
            return
        _outcome(outcomes, "finite results")
        for name, value in _fields(res).items():
            assert np.all(np.isfinite(value)), f"non-finite {name} ({model_name})"
        assert np.all(np.diff(res.a) >= 0) and np.all(res.a[res.stage == 2] == cone.R)
        if res.t_star is None:
            # a very flexible plate can be pushed away nearly as fast as it enters: a creeps
            assert model_name == "plate" and np.all(res.stage == 1) and np.all(res.a < cone.R)
        else:
            assert res.t_star > 0
            np.testing.assert_array_equal(res.stage == 1, res.t < res.t_star)

    check()
    _require_share(outcomes, MIN_COMPLETED["models"], "plate, quasi-static and rigid runs")


def test_output_grid_does_not_change_results():
    """The steps depend on the error control only: a coarse grid gives the fine grid's values
    at the shared times (what lets the FMU's communication step be anything)."""
    outcomes = Counter()

    @_settings(0.4)
    @given(cone=cones(), N=n_modes)
    def check(cone, N):
        fine = np.linspace(0.0, 2.0 * cone.T_sc, 41)
        try:
            res_fine = simulate(cone, n_modes=N, t_eval=fine)
        except (WagnerBreakdown, SolverError) as exc:
            _outcome(outcomes, type(exc).__name__)
            with pytest.raises((WagnerBreakdown, SolverError)):
                simulate(cone, n_modes=N, t_eval=fine[::8])
            return
        _outcome(outcomes, "finite results")
        res_coarse = simulate(cone, n_modes=N, t_eval=fine[::8])
        for name in ("a", "b", "bdot", "F"):
            np.testing.assert_array_equal(getattr(res_coarse, name),
                                          getattr(res_fine, name)[::8], err_msg=name)

    check()
    _require_share(outcomes, MIN_COMPLETED["grid"], "output grid runs")

