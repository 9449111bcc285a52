"""Tests of Solver.sample, the batched output path of `simulate`: it must give what
[advance_to(t) for t in times] gives, whatever the grouping of the times into calls.

References: the one-time path advance_to (one time per call) on a fresh solver of the same
settings, and the Wagner condition (3.20) t = pi a / 4 + b.Q(a) evaluated here.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from model import Cone, Solver, SolverError, WagnerBreakdown

N = 10
FIELDS = ("a", "adot", "b", "bdot", "bddot", "F")
SETTINGS = {"radau": dict(method="radau", rtol=1e-6),
            "paper-rk4": dict(method="paper-rk4", da=1e-3),
            "RK45": dict(method="RK45", rtol=1e-6)}


@pytest.fixture(scope="module")
def cone() -> Cone:
    return Cone.case2(12.0)


def _boundaries(cone, settings):
    """A step end inside the impact stage and t*, in seconds, from a run of the same settings:
    times that fall exactly on a step boundary of a fresh run."""
    s = Solver(cone, N, **settings)
    s.advance_to(0.3 * cone.T_sc)
    t_step = s.t_step_end * cone.T_sc
    s.advance_to(2.0 * cone.T_sc)
    return t_step, s.t_star * cone.T_sc


def _times(cone, settings):
    """Impact and penetration stages, t = 0 twice, repeated times, a step end and t*."""
    T = cone.T_sc
    extra = [0.0, 0.0, 0.5 * T, 0.5 * T, 0.5 * T, 1.7 * T, 1.7 * T]
    if "method" in settings and settings.get("model", "shell") != "rigid":
        extra += list(_boundaries(cone, settings))
    return np.sort(np.concatenate([np.linspace(0.0, 2.5 * T, 53), extra]))


def _rel(new, ref, name) -> float:
    """max-norm difference of a field over the run relative to its largest |value|"""
    x = np.array([getattr(s, name) for s in new], dtype=float)
    y = np.array([getattr(s, name) for s in ref], dtype=float)
    scale = np.abs(y).max()
    return float(np.abs(x - y).max() / scale) if scale > 0 else float(np.abs(x).max())


CASES = [(m, "shell") for m in SETTINGS] + [("radau", "rigid")]


@pytest.mark.parametrize("method, model_name", CASES, ids=[f"{m}-{k}" for m, k in CASES])
def test_sample_equals_advance_to(cone, method, model_name):
    settings = dict(SETTINGS[method], model=model_name)
    times = _times(cone, settings)
    one = Solver(cone, N, **settings)
    ref = [one.advance_to(float(t)) for t in times]
    batched = Solver(cone, N, **settings)
    got = batched.sample(times)
    assert len(got) == len(times)
    assert [s.stage for s in got] == [s.stage for s in ref]
    assert set(s.stage for s in got) == {1, 2}               # both stages are sampled
    np.testing.assert_array_equal([s.t for s in got], [s.t for s in ref])
    for name in FIELDS:
        assert _rel(got, ref, name) <= 1e-12, name
    # the same steps: sampling does not change the stepping
    assert batched.nsteps == one.nsteps and batched.t_star == one.t_star
    assert batched.t_step_end == one.t_step_end


@pytest.mark.parametrize("method", list(SETTINGS))
def test_grouping_does_not_change_results(cone, method):
    """Two chunks, or one time per call, give what one call gives: bit for bit with the
    built-in steppers (each time is computed from its own values only); scipy's DenseOutput
    evaluates several abscissae with a matrix product, so to rounding there."""
    settings = SETTINGS[method]
    times = _times(cone, settings)
    whole = Solver(cone, N, **settings).sample(times)
    s = Solver(cone, N, **settings)
    k = int(np.searchsorted(times, 0.4 * cone.T_sc))          # a cut inside the impact stage
    chunks = s.sample(times[:k]) + s.sample(times[k:])
    s = Solver(cone, N, **settings)
    singles = [s.sample(times[i:i + 1])[0] for i in range(len(times))]
    for other in (chunks, singles):
        for name in FIELDS:
            x = np.array([getattr(o, name) for o in other])
            y = np.array([getattr(w, name) for w in whole])
            if method == "RK45":
                assert _rel(other, whole, name) <= 1e-14, name
            else:
                np.testing.assert_array_equal(x, y, err_msg=name)


@pytest.mark.parametrize("method", list(SETTINGS))
def test_sampled_wetted_radius_solves_the_wagner_condition(cone, method):
    """(3.20) at the returned a and b, t = pi a / 4 + b.Q(a), is the requested time to 1e-13
    at every impact-stage sample.

    A test of the sampler (the inversion of t(a) on the steps' dense output), not of the
    physics: b is the code's own. That the solution obeys the paper's (3.20) and (3.37) is
    checked by tests/test_independent.py (test_reference_keeps_wagner_condition and the
    integration from the paper's equations)."""
    solver = Solver(cone, N, **SETTINGS[method])
    times = np.linspace(0.0, 1.2 * cone.T_sc, 97)
    snaps = solver.sample(times)
    hydro = solver.tables.hydro
    impact = [s for s in snaps if s.stage == 1]
    assert len(impact) > 50
    for s in impact:
        d = s.dimless
        t = 0.25 * math.pi * d["a"] + float(d["b"] @ hydro.Q(d["a"]))
        assert abs(t - d["t"]) <= 1e-13, (d["t"], t)
        assert 0.0 <= d["a"] <= 1.0


def test_sample_checks_its_times_and_the_direction(cone):
    s = Solver(cone, N, rtol=1e-6)
    with pytest.raises(ValueError, match="sorted"):
        s.sample([0.0, 2e-3, 1e-3])
    with pytest.raises(ValueError, match="finite times >= 0"):
        s.sample([0.0, float("nan")])
    with pytest.raises(ValueError, match="finite times >= 0"):
        s.sample([-1e-3])
    with pytest.raises(ValueError, match="1-D"):
        s.sample([[0.0, 1e-3]])
    with pytest.raises(TypeError, match="real numbers"):
        s.sample(["0.1"])
    assert s.sample([]) == []
    s.sample([0.5 * cone.T_sc])
    with pytest.raises(ValueError, match="before the last step") as by_sample:
        s.sample([0.1 * cone.T_sc, 0.6 * cone.T_sc])
    with pytest.raises(ValueError, match="before the last step") as by_advance:
        s.advance_to(0.1 * cone.T_sc)
    assert str(by_sample.value) == str(by_advance.value)


def test_sample_breakdown_is_the_solver_failure(cone):
    """The shared stepping helper: WagnerBreakdown, status "failed", then SolverError."""
    bad = Cone.case1(h=0.5e-3, R=0.128, beta=math.radians(6.0), V=15.0)
    s = Solver(bad, N, model="plate")
    with pytest.raises(WagnerBreakdown, match="a/R ="):
        s.sample(np.linspace(0.0, 3.0, 31) * bad.T_sc)
    assert s.status == "failed" and "a/R" in s.message
    with pytest.raises(SolverError, match="failed earlier"):
        s.sample([3.0 * bad.T_sc])


@pytest.mark.parametrize("method", ["radau", "RK45"])
def test_step_y_many_is_the_dense_output(cone, method):
    """Step.y_many (Horner for polynomial steps, scipy's DenseOutput otherwise) and the
    stacked Step.y_each equal the step's polynomial (numpy's polyval) or scipy's own dense
    output at each point, clamped to the ends outside [a0, a1]."""
    from numpy.polynomial import polynomial as P

    from model.integrate import Step
    s = Solver(cone, N, **SETTINGS[method])
    steps = []
    for t in (0.2, 0.4, 0.6):
        s.advance_to(t * cone.T_sc)
        steps.append(s.step)

    def reference(step, x):
        if x <= step.a0:
            return step.y0
        if x >= step.a1:
            return step.y1
        if step.coef is not None:
            return P.polyval((x - step.a0) / (step.a1 - step.a0), step.coef)
        return step.dense(x)

    for step in steps:
        h = step.a1 - step.a0
        a = np.array([step.a0 - h, step.a0, step.a0 + 0.3 * h, step.a0 + 0.7 * h, step.a1,
                      step.a1 + h])
        got = step.y_many(a)
        ref = np.array([reference(step, x) for x in a])
        assert got.shape == (len(a), 2 * N)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-14 * np.abs(ref).max())
        np.testing.assert_array_equal(got[[0, 1]], [step.y0, step.y0])
        np.testing.assert_array_equal(got[[-2, -1]], [step.y1, step.y1])
    a = np.array([st.a0 + f * (st.a1 - st.a0) for st in steps for f in (0.0, 0.25, 0.9)])
    each = Step.y_each(steps, [0, 3, 6, 9])
    idx = np.array([0, 2, 4, 5, 7])
    one_by_one = np.array([steps[i // 3].y_many([a[i]])[0] for i in idx])
    if method == "radau":           # stacked Horner: the operations of y_many, point by point
        np.testing.assert_array_equal(each(idx, a[idx]), one_by_one)
    else:                           # DenseOutput: a matrix product over the abscissae
        np.testing.assert_allclose(each(idx, a[idx]), one_by_one, rtol=0,
                                   atol=1e-15 * np.abs(one_by_one).max())


def test_penetration_states_do_not_depend_on_the_batch(cone):
    s = Solver(cone, N, rtol=1e-6)
    s.advance_to(2.0 * cone.T_sc)
    pen = s.penetration
    t = np.linspace(pen.t_star, pen.t_star + 3.0, 7)
    many = pen.states(t)
    for k, tk in enumerate(t):
        for x, y in zip((m[k] for m in many), pen.states([tk]), strict=True):
            np.testing.assert_array_equal(x, y[0])
