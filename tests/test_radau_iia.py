"""Radau IIA (model.integrate.radau.RadauIIA: "radau" of order 5, "radau9", "radau13", the
default).

Checked against things outside the code: Hairer & Wanner's published RADAU5 constants and
its matrices T, T^-1 (the 3-stage method with its "hairer" scaling), the collocation order
conditions, the observed
convergence order on a linear oscillator with its exact solution, and the water-entry
solution of the order-5 radau at a tight tolerance (another method on the same right-hand
side: a check of the integrators, not of the physics)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

import model
from model.core.cone import Cone
from model.dynamics.impact import Point
from model.integrate import METHODS
from model.integrate.radau import RadauIIA, radau_iia_coefficients


def test_three_stages_give_the_published_radau5_constants():
    k = radau_iia_coefficients(3)
    s6 = math.sqrt(6.0)
    np.testing.assert_allclose(k["nodes"], [(4 - s6) / 10, (4 + s6) / 10, 1.0], rtol=1e-14)
    # Hairer & Wanner, RADAU5: u1 = 1/gamma = 3 + 3^(2/3) - 3^(1/3), the complex pair
    # alpha +- i beta with alpha = 3 + (3^(1/3) - 3^(2/3))/2, beta = (3^(5/6) + 3^(7/6))/2
    assert abs(k["mu_real"] - (3 + 3 ** (2 / 3) - 3 ** (1 / 3))) < 1e-13
    alpha = 3 + 0.5 * (3 ** (1 / 3) - 3 ** (2 / 3))
    beta = 0.5 * (3 ** (5 / 6) + 3 ** (7 / 6))
    assert abs(k["mu_complex"][0] - complex(alpha, -beta)) < 1e-13
    np.testing.assert_allclose(k["error_weights"],
                               np.array([-13 - 7 * s6, -13 + 7 * s6, -1]) / 3, rtol=1e-13)
    # RADAU5's T and T^-1 (Hairer's radau5.f): the Newton iteration of the order-5 method
    # measures its convergence in these coordinates, which set its calibrated steps
    T = np.array([[0.09443876248897524, -0.14125529502095421, 0.03002919410514742],
                  [0.25021312296533332, 0.20412935229379994, -0.38294211275726192],
                  [1, 1, 0]])
    TI = np.array([[4.17871859155190428, 0.32768282076106237, 0.52337644549944951],
                   [-4.17871859155190428, -0.32768282076106237, 0.47662355450055044],
                   [0.50287263494578682, -2.57192694985560522, 0.59603920482822492]])
    h = radau_iia_coefficients(3, "hairer")
    mine = np.column_stack([h["V_real"], 2 * h["V_complex"][:, 0].real,
                            -2 * h["V_complex"][:, 0].imag])
    np.testing.assert_allclose(mine, T, rtol=0, atol=1e-14)
    np.testing.assert_allclose(h["VI_real"], TI[0], rtol=0, atol=1e-13)
    np.testing.assert_allclose(h["VI_complex"][0], TI[1] + 1j * TI[2], rtol=0, atol=1e-13)


@pytest.mark.parametrize("stages", [5, 7])
def test_nodes_weights_and_embedded_method_satisfy_their_order_conditions(stages):
    k = radau_iia_coefficients(stages)
    c = k["nodes"]
    assert c[-1] == 1.0 and np.all(np.diff(c) > 0) and c[0] > 0
    # b = last row of A; quadrature exact to degree 2s - 2 (order 2s - 1), not beyond
    # Rebuild A from the collocation definition with numpy's polynomial tools.
    A = np.array([[np.polynomial.Polynomial.fromroots(np.delete(c, j)).integ()(ci) /
                   np.polynomial.Polynomial.fromroots(np.delete(c, j))(c[j])
                   for j in range(stages)] for ci in c])
    b = A[-1]
    for q in range(1, 2 * stages):
        assert abs(b @ c ** (q - 1) - 1.0 / q) < 1e-12, q
    assert abs(b @ c ** (2 * stages - 1) - 1.0 / (2 * stages)) > 1e-10
    # the embedded method y^ = y0 + h (gamma0 f0 + sum b^_i f_i), gamma0 = 1/mu_real, behind
    # the error weights (E = mu_real A^-T (b^ - b)) has order `stages`
    b_hat = b + A.T @ (k["error_weights"] / k["mu_real"])
    for q in range(1, stages + 1):
        assert abs(b_hat @ c ** (q - 1) + (q == 1) / k["mu_real"] - 1.0 / q) < 1e-10, q
    # the eigenvalues of A^-1 used by the Newton iteration
    mu = np.linalg.eigvals(np.linalg.inv(A))
    assert np.min(np.abs(mu - k["mu_real"])) < 1e-9
    for m in k["mu_complex"]:
        assert np.min(np.abs(mu - m)) < 1e-9 and m.imag < 0


def test_stability_function_of_three_stages_is_the_23_pade_approximant():
    """R(z) = 1 + z b^T (I - z A)^-1 1 from the coefficients (b = last row of A) against
    the (2, 3) Pade approximant of e^z, Radau IIA(5)'s stability function in closed form
    (Hairer & Wanner IV.5); bench/radau_order.py tabulates |R(i theta) - e^(i theta)| with
    the same R, checked here against the closed form too."""
    import importlib.util
    spec = importlib.util.spec_from_file_location(
        "radau_order", Path(__file__).resolve().parents[1] / "bench" / "radau_order.py")
    radau_order = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(radau_order)
    A = radau_iia_coefficients(3)["A"]
    for theta in (0.5, 2.0, 5.0, 12.0):
        z = 1j * theta
        R = 1 + z * A[-1] @ np.linalg.solve(np.eye(3) - z * A, np.ones(3))
        pade = (1 + 2 * z / 5 + z**2 / 20) / (1 - 3 * z / 5 + 3 * z**2 / 20 - z**3 / 60)
        assert abs(R - pade) < 1e-13
        assert radau_order.oscillation_error(3, theta) == pytest.approx(
            abs(pade - np.exp(z)), rel=1e-10, abs=1e-15)


class Oscillator:
    """y' = L y on a in [0, 1], L with eigenvalues +- 30 i and -2 +- 5 i: the System protocol
    of model.integrate.base, with the exact solution expm(L a) y0."""

    size = 4

    def __init__(self):
        blocks = [np.array([[0.0, 30.0], [-30.0, 0.0]]), np.array([[-2.0, 5.0], [-5.0, -2.0]])]
        self.L = np.block([[blocks[0], np.zeros((2, 2))], [np.zeros((2, 2)), blocks[1]]])

    def rhs(self, a, Y):
        return Y @ self.L.T

    def point(self, a, y):
        return Point(a, np.array(y, float), a, 1.0, 1.0, self.L @ y, None)

    def jacobian(self, a, y):
        return self.L.copy()

    def typical_scales(self):
        return 1.0, 1.0


class Fixed(RadauIIA):
    """A fixed step h that accepts every converged step."""

    def step(self):
        self.h = self.fixed_h
        return super().step()

    def _attempt(self, h_, extrapolate):
        ok, Z, rate, err, err_norm, ZE, scale, n_iter, nfev = super()._attempt(h_, extrapolate)
        return ok, Z, rate, err, (0.0 if ok else err_norm), ZE, scale, n_iter, nfev


def _fixed_step_error(method, h):
    sys_ = Oscillator()
    y0 = np.array([1.0, 0.0, 0.5, -0.5])
    settings = METHODS[method].keywords
    st = Fixed(sys_, y0, rtol=1e-12, **settings)
    st.fixed_h = h
    while st.a < 1.0 - 1e-14:
        st.step()
    return np.abs(st.y - expm(sys_.L) @ y0).max()


@pytest.mark.parametrize("method, order", [("radau", 5), ("radau9", 9), ("radau13", 13)])
def test_observed_order_on_a_linear_oscillator(method, order):
    hs = {5: (1 / 40, 1 / 80), 9: (1 / 10, 1 / 20), 13: (1 / 5, 1 / 10)}[order]
    e1, e2 = (_fixed_step_error(method, h) for h in hs)
    observed = math.log2(e1 / e2)
    assert observed > order - 1.0, (e1, e2, observed)


@pytest.fixture(scope="module")
def reference():
    cone = Cone.case2(12.0)
    return cone, model.simulate(cone, 10, method="radau", rtol=1e-12)


@pytest.mark.parametrize("method", ["radau9", "radau13"])
def test_high_order_radau_matches_the_order_5_reference(reference, method):
    """radau9 and radau13 against the order-5 radau at a tight tolerance: a test of the
    integrators (all three step the code's own right-hand side), not of the physics, which
    tests/test_independent.py checks from the paper's equations."""
    cone, ref = reference
    res = model.simulate(cone, 10, method=method, rtol=1e-8)
    for key in ("F", "a"):
        y, y_ref = getattr(res, key), getattr(ref, key)
        err = np.abs(y - y_ref).max() / np.abs(y_ref).max()
        assert err < 2e-6, (key, err)
    x = 0.95 * cone.R
    s, s_ref = res.strains([x])["xx_outer"], ref.strains([x])["xx_outer"]
    assert np.abs(s - s_ref).max() / np.abs(s_ref).max() < 2e-6
    assert res.solver.nsteps < ref.solver.nsteps / 5


def test_default_is_radau13_and_its_state_restores_to_the_last_bit():
    """A state restored from its (deep-copied) snapshot repeats the run exactly; this failed
    while the constants were strided views (another BLAS path than their copies)."""
    assert model.DEFAULT_METHOD == "radau13"
    cone = Cone.case2(12.0)
    s = model.Solver(cone, 10)
    s.advance_to(0.5 * cone.T_sc)
    state = s.get_state()
    times = np.linspace(0.5, 1.5, 11) * cone.T_sc
    first = [s.advance_to(t).a for t in times]
    s.set_state(state)
    assert [s.advance_to(t).a for t in times] == first


@pytest.mark.parametrize("method, rtol", [("radau9", 1e-2), ("radau9", 1e-3),
                                          ("radau13", 1e-2), ("radau13", 1e-3)])
def test_loose_tolerance_does_not_thrash(method, rtol):
    """At loose tolerances the extrapolated Newton start of a long high-order step can put a
    stage past a' = 0; the step then restarts from y0 instead of being halved again and again
    (radau9 at 1e-2 here: 16 steps and 11 rejections, 75 and 67 without the restart; radau13
    before it: 114-131 steps and 211-261 rejections). radau13 now runs such an rtol at its
    max_rtol (next test)."""
    cone = Cone.case2(12.0)
    s = model.Solver(cone, 20, method=method, rtol=rtol)
    s.advance_to(3 * cone.T_sc)
    assert s.nsteps < 50 and s.stepper.nrejected < 40, (s.nsteps, s.stepper.nrejected)


def test_loose_rtol_runs_at_max_rtol():
    """radau13 runs an rtol looser than max_rtol = 1e-5 at 1e-5: on this calibration scene
    (T_im/T_1^(w) = 9) rtol 1e-3 as asked took 1017 steps and 725 rejections, most of them
    failed Newton iterations, where 1e-5 takes 74. The run at 1e-3 is now the run at 1e-5,
    step for step, and says what was asked."""
    cone = Cone(h=0.0016550433896220628, beta=0.10671084486688323, V=0.5456970310103568,
                R=0.128, E=1.2e11, rho_s=2700.0)
    runs = {}
    for rtol in (1e-3, 1e-5):
        s = model.Solver(cone, 20, method="radau13", rtol=rtol)
        s.advance_to(3 * cone.T_sc)
        runs[rtol] = s
    loose, tight = runs[1e-3], runs[1e-5]
    assert loose.stepper.rtol_requested == 1e-3 and loose.stepper.rtol == 1e-5
    assert loose.nsteps == tight.nsteps < 100
    np.testing.assert_array_equal(loose.stepper.y, tight.stepper.y)
    assert model.Solver(cone, 20, method="radau9", rtol=1e-3).stepper.rtol == 1e-3


def test_a_step_that_is_never_accepted_is_an_error_not_a_hang(monkeypatch):
    """A step control that grows h at every rejection (a fuzzed state with the exponent of
    the other sign did, with an input speed: the FMU's doStep never returned) ends in an
    ArithmeticError after radau.MAX_REJECTIONS rejections. The stand-in attempt converges
    with an error norm of 20 always (h x 1.06 per rejection), and stops the test itself if
    the stepper never does."""
    from model.integrate import radau
    solver = model.Solver(Cone.case1(), 6)
    solver.advance_to(0.3 * Cone.case1().T_sc)
    stepper = solver.stepper
    stepper.exponent = -stepper.exponent
    calls = []

    def attempt(h, extrapolate):
        calls.append(h)
        if len(calls) > 20 * radau.MAX_REJECTIONS:
            raise RuntimeError("the stepper looped on")
        n = len(stepper.y)
        Z = np.zeros((stepper.stages, n))
        err = np.full(n, 1e-3)
        return True, Z, 0.1, err, 20.0, np.zeros(n), np.ones(n), 1, 1

    monkeypatch.setattr(stepper, "_attempt", attempt)
    monkeypatch.setattr(stepper.sys, "rhs", lambda a, y: np.full_like(y, np.nan))
    with pytest.raises(ArithmeticError, match="no step accepted after 1000 rejections"):
        stepper.step()
    assert calls[-1] > calls[0]                   # h did grow: the guard, not the underflow
