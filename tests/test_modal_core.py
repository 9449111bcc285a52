"""Tests of the modal core (issue 2): plate modes, added-mass tables, shell stiffness T,
dry and wet frequencies, the regime ratio, the table cache and `model.Cone`.

Every test compares against a value obtained independently of the code under test:

* figures printed in the paper (§2, §4, §4.1) and the checked figures of NOTES.md;
* an mpmath root of the plate dispersion relation (lambda_1 = 4.768309396...);
* `_RefModes`, a second evaluation of the plate modes psi_n (3.3)-(3.4) written here with
  plain, unscaled scipy Bessel functions, its own root bracketing and its own normalisation
  by adaptive quadrature (fine for n <= 20, where nothing overflows);
* adaptive quadrature (scipy.integrate.quad / quad_vec) of the definitions (3.2), (3.10a),
  (3.13), (3.15), (3.38a), (2.17)-(2.18), in place of the model's closed forms, Chebyshev
  tables and Gauss rules;
* the finite-element solution of (2.13)-(2.14) in tests/support/shell_fe.py, which does not
  use the psi_n basis.

The whole module runs on a fresh, temporary disk cache (CONEFMU_CACHE_DIR), so no table left
on disk by an older build can leak into the results.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
import os
import warnings

import mpmath
import numpy as np
import pytest
from scipy import integrate, optimize, special
from support.shell_fe import dry_eigenvalues

import model
from model import Cone, frequencies, get_tables, modal_basis, regime, time_ratio
from model.core.tables import clear_memory_cache
from model.core.cache import cache_dir
from model.core.hydro import HydroTables, _spherical_parts
from model.core.modes import PlateModes
from model.core.shell import ModeIntegrals, stiffness_T

DEG = math.pi / 180.0
TINY_BETA = 1e-9          # Cone needs beta > 0: the plate limit (case 2: delta ~ 1e-13)


pytestmark = pytest.mark.usefixtures("fresh_table_cache")


def _hz(cone: Cone, mu) -> np.ndarray:
    return np.sqrt(mu) * cone.omega_scale / (2.0 * math.pi)


def _rel(a, b) -> np.ndarray:
    return np.abs(np.asarray(a, float) / np.asarray(b, float) - 1.0)


# --------------------------------------------------------------------------------------------
# An independent evaluation of the plate modes psi_n, (3.3)-(3.4)
# --------------------------------------------------------------------------------------------
class _RefModes:
    """psi_n, psi_n' from unscaled scipy Bessel functions, n = 1..N (N <= 20).

    lambda_n: roots of det = g0 (-J1 - I1) + (J0 - I0) g1 (g = Y0 + 2/pi K0,
    g1 = Y1 + 2/pi K1, psi(1) = psi'(1) = 0) bracketed around (n + 1/2) pi; A_n from
    scipy.integrate.quad of (3.2)."""

    def __init__(self, n_modes: int):
        def det(lam):
            g0 = special.y0(lam) + 2 / np.pi * special.k0(lam)
            g1 = special.y1(lam) + 2 / np.pi * special.k1(lam)
            return g0 * (-special.j1(lam) - special.i1(lam)) \
                + (special.j0(lam) - special.i0(lam)) * g1

        guess = (np.arange(1, n_modes + 1) + 0.5) * np.pi
        self.lam = np.array([optimize.brentq(det, g - 0.6, g + 0.6, xtol=1e-14, rtol=1e-15)
                             for g in guess])
        lam = self.lam
        self.C = (special.y0(lam) + 2 / np.pi * special.k0(lam)) \
            / (special.j0(lam) - special.i0(lam))
        self.A = np.ones(n_modes)
        norm2 = integrate.quad_vec(lambda r: self.psi(r) ** 2 * r, 0.0, 1.0,
                                   epsabs=1e-15, epsrel=1e-13, limit=2000)[0]
        self.A = 1.0 / np.sqrt(norm2)

    def psi(self, r):
        """psi_n(r), shape (N, *r.shape)."""
        r = np.asarray(r, float)
        shape = (-1,) + (1,) * r.ndim
        z = self.lam.reshape(shape) * np.maximum(r, 1e-300)
        val = self.C.reshape(shape) * (special.j0(z) - special.i0(z)) \
            - special.y0(z) - 2 / np.pi * special.k0(z)
        return np.where(r > 0, self.A.reshape(shape) * val, 0.0)

    def dpsi(self, r):
        """psi_n'(r), shape (N, *r.shape)."""
        r = np.asarray(r, float)
        shape = (-1,) + (1,) * r.ndim
        lam = self.lam.reshape(shape)
        z = lam * np.maximum(r, 1e-300)
        val = self.C.reshape(shape) * (-special.j1(z) - special.i1(z)) \
            + special.y1(z) + 2 / np.pi * special.k1(z)
        return np.where(r > 0, self.A.reshape(shape) * lam * val, 0.0)


@pytest.fixture(scope="module")
def tables20():
    return get_tables(20, 0.3)


@pytest.fixture(scope="module")
def ref20():
    return _RefModes(20)


# --------------------------------------------------------------------------------------------
# Paper §2: the dimensionless parameters
# --------------------------------------------------------------------------------------------
def test_section2_parameters_case2_at_V2():
    """delta = 3730.9445, gamma = 12.74, c_p = 5172.2, eps = 8.33e-6, alpha = 0.5412 (paper;
    NOTES: alpha computes to 0.54149, unexplained, so 0.1 %), alpha gamma = 6.895."""
    c = Cone.case2(V=2.0)
    assert c.delta == pytest.approx(3730.9445, rel=2e-8)
    assert c.gamma == pytest.approx(12.74, abs=0.005)
    assert c.c_p == pytest.approx(5172.2, abs=0.05)
    assert c.eps == pytest.approx(8.33e-6, abs=0.005e-6)
    assert c.alpha == pytest.approx(0.5412, rel=1e-3)
    assert c.alpha == pytest.approx(0.54149, abs=5e-6)
    assert c.alpha * c.gamma == pytest.approx(6.895, rel=1e-3)


def test_section4_parameters_case1():
    """Case 1 (Scolan 2004): delta = 965.3."""
    assert Cone.case1().delta == pytest.approx(965.3, abs=0.05)


# --------------------------------------------------------------------------------------------
# Paper §4.1: dry and wet frequencies
# --------------------------------------------------------------------------------------------
def test_dry_frequencies_case2_vs_paper():
    """§4.1: 247.25 / 336.2 / 479 Hz at beta = 10 deg and 141.5 Hz at 5 deg, within 0.1 %."""
    f10 = frequencies(Cone(), wet=False, count=3)
    assert np.all(_rel(f10, [247.25, 336.2, 479.0]) < 1e-3), f10
    f5 = frequencies(Cone(beta=5 * DEG), wet=False, count=1)
    assert _rel(f5[0], 141.5) < 1e-3, f5


def test_dry_frequencies_case2_vs_abaqus():
    """§4.1: ABAQUS (Malenica et al. 2022) 247 / 334.6 / 475.9 Hz at beta = 10 deg, 1 %."""
    f = frequencies(Cone(), wet=False, count=3)
    assert np.all(_rel(f, [247.0, 334.6, 475.9]) < 1e-2), f


def test_frequencies_are_ascending_hz_arrays():
    f = frequencies(Cone(), wet=True, count=4)
    assert isinstance(f, np.ndarray) and f.shape == (4,)
    assert np.all(np.diff(f) > 0) and np.all(f > 0)
    assert np.all(f < frequencies(Cone(), wet=False, count=4))   # added mass lowers them


def test_mean_wet_dry_ratios_vs_paper():
    """§4.1: mean of omega_n^(w) / omega_n^(d) over 0 <= beta <= 15 deg (1 deg steps, beta = 0
    taken as a tiny beta) = 0.396 / 0.55 / 0.624 / 0.683, within 0.5 %."""
    ratios = []
    for beta_deg in range(16):
        cone = Cone(beta=max(beta_deg * DEG, TINY_BETA))
        ratios.append(frequencies(cone, wet=True) / frequencies(cone, wet=False))
    mean = np.mean(ratios, axis=0)
    assert np.all(_rel(mean, [0.396, 0.55, 0.624, 0.683]) < 5e-3), mean


@pytest.mark.parametrize("cone, expected, label", [
    (Cone.case1(), 0.558, "impulsive"),
    (Cone.case2(V=12.0), 1.13, "dynamic"),
    (Cone.case2(V=6.0), 2.26, "quasi-static"),
], ids=["case1", "case2-V12", "case2-V6"])
def test_time_ratio_and_regime_vs_paper(cone, expected, label):
    """§4: T_im / T_1^(w) = 0.558 (case 1), 1.13 (case 2, V = 12), 2.26 (case 2, V = 6) within
    0.5 %, and the regimes the paper names for them."""
    ratio = time_ratio(cone)
    assert _rel(ratio, expected) < 5e-3, ratio
    assert regime(ratio) == label


def test_time_ratio_definition():
    """(3.26): T_im = pi R sin(beta) / (4 V) over the period 2 pi / omega_1^(w) in seconds."""
    cone = Cone.case2(V=6.0)
    period = 1.0 / frequencies(cone, wet=True, count=1)[0]
    t_im = math.pi * cone.R * math.sin(cone.beta) / (4.0 * cone.V)
    assert time_ratio(cone) == pytest.approx(t_im / period, rel=1e-12)


@pytest.mark.parametrize("beta_deg", [5.0, 10.0, 15.0])
def test_dry_frequencies_vs_finite_elements(beta_deg):
    """First 4 dry frequencies vs the finite-element solution of (2.13)-(2.14), gamma = 0,
    built without the psi_n basis (tests/support/shell_fe.py): within 0.5 %."""
    cone = Cone(beta=beta_deg * DEG)
    fe = _hz(cone, dry_eigenvalues(cone.delta, cone.nu, 4))
    f = frequencies(cone, wet=False, count=4)
    assert np.all(_rel(f, fe) < 5e-3), (f, fe)


@pytest.mark.parametrize("beta_deg", [5.0, 10.0, 15.0])
def test_truncation_N20_vs_N30(beta_deg):
    """The first 4 dry and wet frequencies change by less than 0.1 % from N = 20 to N = 30."""
    cone = Cone(beta=beta_deg * DEG)
    for wet in (False, True):
        f20 = frequencies(cone, n_modes=20, wet=wet, count=4)
        f30 = frequencies(cone, n_modes=30, wet=wet, count=4)
        assert np.all(_rel(f20, f30) < 1e-3), (wet, f20, f30)


# --------------------------------------------------------------------------------------------
# Plate limit and the modes
# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def mpmath_lambdas():
    """lambda_1..6 as mpmath roots (30 digits) of the determinant of psi(1) = psi'(1) = 0."""
    return _mpmath_lambdas(6)


def _mpmath_lambdas(count: int):
    mpmath.mp.dps = 30

    def det(lam):
        g0 = mpmath.bessely(0, lam) + 2 / mpmath.pi * mpmath.besselk(0, lam)
        g1 = mpmath.bessely(1, lam) + 2 / mpmath.pi * mpmath.besselk(1, lam)
        return g0 * (-mpmath.besselj(1, lam) - mpmath.besseli(1, lam)) \
            + (mpmath.besselj(0, lam) - mpmath.besseli(0, lam)) * g1

    return np.array([float(mpmath.findroot(det, (n + 0.5) * math.pi + 0.05))
                     for n in range(1, count + 1)])


def test_plate_lambda_1(mpmath_lambdas):
    """lambda_1 = 4.768309 (NOTES, 1e-6) and 4.768309396 (mpmath determinant solve); and
    lambda_1..6 vs mpmath roots computed here to 1e-13."""
    lam = get_tables(20).modes.lam
    assert abs(lam[0] - 4.768309) < 1e-6
    assert abs(lam[0] - 4.768309396) < 1e-9
    assert np.all(_rel(lam[:6], mpmath_lambdas) < 1e-13), (lam[:6], mpmath_lambdas)


def test_plate_lambdas_vs_independent_roots(ref20):
    """lambda_1..20 vs the roots of the unscaled determinant bracketed at (n + 1/2) pi."""
    assert np.all(_rel(get_tables(20).modes.lam, ref20.lam) < 1e-13)


def test_plate_limit_dry_eigenvalues_are_lambda4(mpmath_lambdas):
    """delta -> 0 (beta = 1e-9 rad): the dry eigenvalues are lambda_n^4 (mpmath lambdas), and
    the finite-element solution at delta = 0 gives the same lambda_n."""
    cone = Cone(beta=TINY_BETA)
    lam = mpmath_lambdas
    mu = modal_basis(get_tables(20, cone.nu), cone.delta).mu[:6]
    assert np.all(_rel(mu, lam**4) < 1e-12), (mu, lam**4)
    fe = dry_eigenvalues(0.0, cone.nu, 4) ** 0.25
    assert np.all(_rel(fe, lam[:4]) < 1e-4), (fe, lam[:4])


def test_plate_frequency_56_64_hz():
    """NOTES: the clamped plate of case 2 has 56.64 Hz (the paper's 56.5 is rounded)."""
    f = frequencies(Cone(beta=TINY_BETA), wet=False, count=1)[0]
    assert f == pytest.approx(56.64, abs=0.005)


def test_modes_vs_independent_bessel_evaluation(ref20):
    """psi_n and psi_n' (n = 1..20) vs _RefModes on [0, 1]: 1e-10 of max |psi_n|, max |psi_n'|."""
    modes = get_tables(20).modes
    r = np.linspace(0.0, 1.0, 2001)
    for mine, ref in ((modes.psi(r), ref20.psi(r)), (modes.psi(r, 1), ref20.dpsi(r))):
        scale = np.abs(ref).max(axis=1, keepdims=True)
        assert np.abs(mine - ref).max() / scale.min() < 1e-10
        assert np.all(np.abs(mine - ref) / scale < 1e-10)


def test_mode_second_derivative_by_differences():
    """psi_n'' vs central differences of psi_n' (away from r = 0, where psi'' ~ log r)."""
    modes = get_tables(20).modes
    r = np.linspace(0.01, 0.99, 97)
    h = 1e-5
    fd = (modes.psi(r + h, 1) - modes.psi(r - h, 1)) / (2 * h)
    d2 = modes.psi(r, 2)
    assert np.all(np.abs(d2 - fd) / np.abs(d2).max(axis=1, keepdims=True) < 1e-6)


def test_orthonormality_N100():
    """(3.2) for N = 100: max |G - I| <= 1e-10, with G from a rule unlike PlateModes.radial_rule
    (substitution r = s^2, 200 uniform panels in s, 24-point Gauss), and scipy.integrate.quad
    on a few pairs of modes."""
    modes = get_tables(100).modes
    x, w = np.polynomial.legendre.leggauss(24)
    edges = np.linspace(0.0, 1.0, 201)
    s = (edges[:-1, None] + 0.5 * np.diff(edges)[:, None] * (x + 1.0)).ravel()
    ws = (0.5 * np.diff(edges)[:, None] * w).ravel()
    r, wr = s**2, ws * 2.0 * s                      # dr = 2 s ds
    psi = modes.psi(r)
    gram = (psi * (r * wr)) @ psi.T
    assert np.abs(gram - np.eye(100)).max() <= 1e-10

    for n, m in [(1, 1), (1, 2), (37, 38), (99, 100), (100, 100), (1, 100)]:
        pair = PlateModes(2, lam=modes.lam[[n - 1, m - 1]], amplitude=modes.A[[n - 1, m - 1]])
        lam = max(pair.lam)
        pts = np.linspace(0.0, 1.0, int(lam // 3) + 2)[1:-1]
        val = integrate.quad(lambda r, p=pair: np.prod(p.psi(r)) * r, 0.0, 1.0,
                             points=pts, limit=500, epsabs=1e-14, epsrel=1e-13)[0]
        assert abs(val - (n == m)) <= 1e-10, (n, m, val)


# --------------------------------------------------------------------------------------------
# Hydrodynamic tables: Q, Q', S, f at arbitrary a
# --------------------------------------------------------------------------------------------
# Errors are measured in the max norm of each function: |table(a) - reference(a)| divided by
# max over 0 <= a <= 1 of |function| (one scale per mode n, or per element (n, m) of S).
# A plain relative error is meaningless at the zeros of these oscillating functions.
RNG_A = np.sort(np.concatenate([np.random.default_rng(20240602).uniform(0.0, 1.0, 5),
                                [0.00731, 1.0]]))
DENSE_A = np.linspace(0.0, 1.0, 4001)


def _max_norm_error(table, ref, scale):
    return float((np.abs(table - ref) / scale).max())


def test_Q_and_dQ_vs_quadrature_of_definitions(tables20, ref20):
    """Q_n(a) = int_0^{pi/2} psi_n(a sin t) sin t dt (3.13) and Q_n'(a) = int psi_n'(a sin t)
    sin^2 t dt (3.38a), by quad_vec of _RefModes (a fully numerical theta-quadrature, no closed
    forms), at random a: error <= 1e-8 of max_a |Q_n|, max_a |Q_n'|."""
    hydro = tables20.hydro
    q_scale = np.abs(hydro.Q(DENSE_A)).max(axis=0)
    dq_scale = np.abs(hydro.dQ(DENSE_A)).max(axis=0)
    for a in RNG_A:
        q_ref = integrate.quad_vec(lambda t, a=a: ref20.psi(a * np.sin(t)) * np.sin(t),
                                   0.0, np.pi / 2, epsabs=1e-14, epsrel=1e-12, limit=500)[0]
        dq_ref = integrate.quad_vec(lambda t, a=a: ref20.dpsi(a * np.sin(t)) * np.sin(t) ** 2,
                                    0.0, np.pi / 2, epsabs=1e-13, epsrel=1e-12, limit=500)[0]
        assert _max_norm_error(hydro.Q(a), q_ref, q_scale) <= 1e-8, a
        assert _max_norm_error(hydro.dQ(a), dq_ref, dq_scale) <= 1e-8, a
        q, dq, _, _ = hydro.at(a)
        assert _max_norm_error(q, q_ref, q_scale) <= 1e-8, a
        assert _max_norm_error(dq, dq_ref, dq_scale) <= 1e-8, a


def test_Q_closed_form_parts_vs_theta_quadrature(tables20):
    """The J0, I0 (and J1, I1) parts of Q_n, Q_n' that the model takes in closed form
    (C_n [j0 - i0], C_n [j1 + i1]) vs quad of C_n [J0 - I0](lambda xi sin t) sin t and
    C_n [J1 + I1](lambda xi sin t) sin^2 t: 1e-10 of max |C_n I0(lambda_n)| = |C_n| I0(lambda_n)."""
    modes = tables20.modes
    xi = np.array([0.013, 0.2, 0.5, 0.77, 1.0])
    p0, p1 = _spherical_parts(modes, xi)
    for k, x in enumerate(xi):
        z = modes.lam * x
        ref0 = integrate.quad_vec(
            lambda t, z=z: modes.C * (special.j0(z * np.sin(t)) - special.i0(z * np.sin(t)))
            * np.sin(t), 0.0, np.pi / 2, epsabs=0, epsrel=1e-13)[0]
        ref1 = integrate.quad_vec(
            lambda t, z=z: modes.C * (special.j1(z * np.sin(t)) + special.i1(z * np.sin(t)))
            * np.sin(t) ** 2, 0.0, np.pi / 2, epsabs=0, epsrel=1e-13)[0]
        scale = np.abs(modes.C) * special.i0(modes.lam)
        assert np.all(np.abs(p0[:, k] - ref0) / scale < 1e-10)
        assert np.all(np.abs(p1[:, k] - ref1) / scale < 1e-10)


_T256, _W256 = np.polynomial.legendre.leggauss(256)


def _Q_fixed_rule(ref, x):
    """Q_n(x) of (3.13) with a plain 256-point Gauss-Legendre rule in theta, shape (N,)."""
    t, w = 0.25 * np.pi * (_T256 + 1.0), 0.25 * np.pi * _W256
    x = np.asarray(x, float)
    vals = ref.psi(x[..., None] * np.sin(t)) * np.sin(t)
    return vals @ w


def test_S_vs_quadrature_of_definition(tables20, ref20):
    """S_nm(a) = (2/pi) int_0^a x^2 Q_n Q_m dx (3.15) by quad_vec (Q_n from _RefModes with a
    256-point theta rule), at random a: error <= 1e-8 of max_a |S_nm(a)| per element.
    Also S symmetric and S'(a) = (2/pi) a^2 Q Q^T (3.38b)."""
    hydro = tables20.hydro
    assert np.abs(_Q_fixed_rule(ref20, 0.4321) - hydro.Q(0.4321)).max() < 1e-10

    def integrand(x):
        q = _Q_fixed_rule(ref20, x)
        return (2 / np.pi) * x * x * np.outer(q, q)

    S_dense = np.array([hydro.S(a) for a in np.linspace(0.0, 1.0, 501)])
    scale = np.maximum(np.abs(S_dense).max(axis=0), 1e-300)
    S_ref = np.zeros((20, 20))
    lower = 0.0
    for a in RNG_A:                                  # ascending: accumulate segment by segment
        S_ref = S_ref + integrate.quad_vec(integrand, lower, a, epsabs=1e-14, epsrel=1e-12,
                                           limit=500)[0]
        lower = a
        S = hydro.S(a)
        assert np.array_equal(S, S.T) or np.abs(S - S.T).max() < 1e-15
        assert _max_norm_error(S, S_ref, scale) <= 1e-8, a
        q = hydro.Q(a)
        assert np.allclose(hydro.dS(a), (2 / np.pi) * a * a * np.outer(q, q), rtol=0, atol=1e-15)
    assert np.abs(hydro.S1 - hydro.S(1.0)).max() == 0.0


def test_f_vs_quadrature_of_definition(tables20, ref20):
    """f_n(a) = int_0^a phi_0 psi_n r dr (3.10a), phi_0 = -(2/pi) sqrt(a^2 - r^2) (3.14b), by
    scipy.integrate.quad with the algebraic weight sqrt(a - r), at random a: error <= 1e-8 of
    max_a |f_n(a)|. Also f'(a) = -(2/pi) a^2 Q(a) (3.36) by central differences."""
    hydro = tables20.hydro
    scale = np.abs(np.array([hydro.f(a) for a in np.linspace(0.0, 1.0, 1001)])).max(axis=0)
    for a in RNG_A[[0, 2, 4, 6]]:
        ref = np.empty(20)
        for n in range(20):
            ref[n] = integrate.quad(
                lambda r, a=a, n=n: -(2 / np.pi) * np.sqrt(a + r) * ref20.psi(r)[n] * r, 0.0, a,
                weight="alg", wvar=(0.0, 0.5), epsabs=1e-13, epsrel=1e-12, limit=500)[0]
        assert _max_norm_error(hydro.f(a), ref, scale) <= 1e-8, a
    a, h = 0.6180339, 1e-5
    fd = (hydro.f(a + h) - hydro.f(a - h)) / (2 * h)
    assert np.abs(fd + (2 / np.pi) * a * a * hydro.Q(a)).max() < 1e-8


def test_rigid_phi0_and_table_edges(tables20):
    """Q_n(0) = Q_n'(0) = 0 (to 1e-8 of the max norm: Q' ~ a log a at 0) and S(0) = f(0) = 0;
    phi_0 of (3.14b)."""
    hydro = tables20.hydro
    q, dq, S, f = hydro.at(0.0)
    scale = np.abs(hydro.Q(DENSE_A)).max(axis=0), np.abs(hydro.dQ(DENSE_A)).max(axis=0)
    assert np.all(np.abs(q) <= 1e-8 * scale[0]) and np.all(np.abs(dq) <= 1e-8 * scale[1])
    assert np.abs(S).max() == 0.0 and np.abs(f).max() == 0.0
    r = np.array([0.0, 0.3, 0.59])
    assert np.allclose(hydro.phi(r, 0.6)[0], -(2 / np.pi) * np.sqrt(0.36 - r**2),
                       rtol=0, atol=1e-15)


# --------------------------------------------------------------------------------------------
# Shell stiffness T (3.18) and the tangential displacement u (2.17)-(2.18)
# --------------------------------------------------------------------------------------------
def test_T_symmetric_and_D(tables20):
    T = tables20.T
    assert T.shape == (20, 20)
    assert np.array_equal(T, T.T)
    assert np.all(np.linalg.eigvalsh(T) > -1e-10)   # a membrane energy: positive semidefinite
    assert np.array_equal(np.diag(tables20.K(0.0)), tables20.modes.lam**4)


class _CumulativeQuad:
    """x -> (int_0^x f, int_0^x f / s^2) by scipy.integrate.quad, reusing the nearest value
    already computed below x (int_0^x = int_0^xk + int_xk^x), so that an outer quadrature
    over x does not integrate from 0 every time."""

    def __init__(self, f):
        self.f = f
        self.xs, self.vals = [0.0], [(0.0, 0.0)]

    def __call__(self, x):
        k = bisect.bisect_right(self.xs, x) - 1
        lo, (i0, i1) = self.xs[k], self.vals[k]
        if x > lo:
            opts = {"epsabs": 1e-15, "epsrel": 1e-13, "limit": 200}
            i0 += integrate.quad(self.f, lo, x, **opts)[0]
            i1 += integrate.quad(lambda s: self.f(s) / (s * s), lo, x, **opts)[0]
            self.xs.insert(k + 1, x)
            self.vals.insert(k + 1, (i0, i1))
        return i0, i1


def test_T_by_direct_projection(tables20):
    """For random w = sum b_n psi_n (n <= 5): u from (2.17)-(2.18) by scipy.integrate.quad,
    u_x by central differences, then int_0^1 psi_m (w + nu x u_x + u) / x dx by quad_vec for
    m = 1..8, against (T b)_m: within 1e-7 of max_m |(T b)_m|."""
    nu = 0.3
    K, M = 5, 8
    full = tables20.modes
    sub = PlateModes(K, lam=full.lam[:K], amplitude=full.A[:K])
    test = PlateModes(M, lam=full.lam[:M], amplitude=full.A[:M])
    b = np.random.default_rng(7).normal(size=K)

    def w(s):
        return float(b @ sub.psi(s))

    integrals = _CumulativeQuad(w)
    I0_1, I1_1 = integrals(1.0)
    C = -(1 - nu) / 2 * I1_1 + (1 + nu) / 2 * I0_1                          # (2.18)

    def u(x):                                                                # (2.17)
        i0, i1 = integrals(x)
        return C * x + (1 - nu) / 2 * x * i1 - (1 + nu) / (2 * x) * i0

    def membrane(x):
        """(w + nu x u_x + u)(x) / x."""
        h = 1e-4 * min(x, 1.0 - x)
        u_x = (u(x + h) - u(x - h)) / (2 * h)
        return (w(x) + nu * x * u_x + u(x)) / x

    proj = integrate.quad_vec(lambda x: test.psi(x) * membrane(x), 0.0, 1.0,
                              epsabs=1e-11, epsrel=1e-9, limit=200)[0]
    Tb = tables20.T[:M, :K] @ b
    assert np.abs(proj - Tb).max() / np.abs(Tb).max() < 1e-7, (proj, Tb)


@pytest.fixture(scope="module")
def mode_integrals_setup(tables20):
    return tables20.modes, 0.3


def test_u_edge_conditions(mode_integrals_setup):
    """u(1) = 0 and u(x) -> 0 as x -> 0 (2.15a) for every mode's U_n."""
    modes, nu = mode_integrals_setup
    x = np.linspace(0.001, 1.0, 100)
    scale = np.abs(ModeIntegrals(modes, nu, x).u()).max(axis=1)
    at_one = ModeIntegrals(modes, nu, [1.0]).u()[:, 0]
    assert np.all(np.abs(at_one) / scale < 1e-12)
    near_zero = ModeIntegrals(modes, nu, [1e-7, 1e-9]).u()
    assert np.all(np.abs(near_zero[:, 0]) / scale < 1e-4)
    assert np.all(np.abs(near_zero[:, 1]) / scale < 1e-6)


def test_u_satisfies_214_with_eps_0(mode_integrals_setup):
    """u_xx + u_x/x - u/x^2 + (nu x w_x - w)/x^2 = 0 (2.14, eps = 0) for each U_n with
    w = psi_n, by central differences (h = 1e-5) of du() at interior points: residual <= 1e-6
    of max_x |(nu x w_x - w)/x^2| over 0.05 <= x <= 1; and du() vs central differences of u()
    within 1e-6 of max_x |U_n'|. (Scales are per mode and global in x: U_n has zeros.)"""
    modes, nu = mode_integrals_setup
    grid = ModeIntegrals(modes, nu, np.linspace(0.05, 1.0, 150))
    force_scale = np.abs((nu * grid.x * grid.dpsi - grid.psi) / grid.x**2).max(axis=1)
    du_scale = np.abs(grid.du()).max(axis=1)
    h = 1e-5
    for x0 in (0.07, 0.31, 0.55, 0.83, 0.97):
        mi = ModeIntegrals(modes, nu, [x0 - h, x0, x0 + h])
        U, dU = mi.u(), mi.du()
        u, u_x = U[:, 1], dU[:, 1]
        assert np.all(np.abs((U[:, 2] - U[:, 0]) / (2 * h) - u_x) <= 1e-6 * du_scale), x0
        u_xx = (dU[:, 2] - dU[:, 0]) / (2 * h)
        w, w_x = mi.psi[:, 1], mi.dpsi[:, 1]
        residual = u_xx + u_x / x0 - u / x0**2 + (nu * x0 * w_x - w) / x0**2
        assert np.all(np.abs(residual) <= 1e-6 * force_scale), (x0, residual / force_scale)


def test_mode_integrals_reject_bad_positions(mode_integrals_setup):
    modes, nu = mode_integrals_setup
    for bad in ([0.0], [1.5], [-0.1], [float("nan")]):
        with pytest.raises(ValueError):
            ModeIntegrals(modes, nu, bad)


# --------------------------------------------------------------------------------------------
# Caching
# --------------------------------------------------------------------------------------------
def test_get_tables_returns_the_same_object():
    assert get_tables(20, 0.3) is get_tables(20, 0.3)
    assert get_tables(20, 0.3) is get_tables(20.0, 0.3)
    assert get_tables(20, 0.3) is not get_tables(20, 0.25)
    assert get_tables(20, 0.3).hydro is get_tables(20, 0.25).hydro   # hydro depends on N only


def test_point_sets_shared_read_only_and_bounded():
    """Tables.psi / mode_integrals remember point sets (gauges, the w_max grid) per Tables:
    the values are those of a fresh evaluation, a caller cannot write into the shared
    arrays, other points are not confused with them, and at most POINT_SETS are kept."""
    tables = get_tables(12, 0.3)
    x = np.linspace(0.05, 1.0, 7)
    psi = tables.psi(x)
    assert tables.psi(x.copy()) is psi
    np.testing.assert_array_equal(psi, tables.modes.psi(x))
    with pytest.raises(ValueError):
        psi[0, 0] = 1.0
    np.testing.assert_array_equal(tables.psi(x[:3]), tables.modes.psi(x[:3]))
    mi = tables.mode_integrals([0.95])
    assert tables.mode_integrals(np.array([0.95])) is mi
    fresh = ModeIntegrals(tables.modes, 0.3, [0.95]).strain_operators(0.1)
    for key, op in mi.strain_operators(0.1).items():
        np.testing.assert_array_equal(op, fresh[key])
    with pytest.raises(ValueError):
        tables.mode_integrals([1.5])
    for k in range(tables.POINT_SETS + 5):
        tables.psi(np.array([0.01 * (k + 1)]))
    assert len(tables._points) <= tables.POINT_SETS


def _reference_arrays(n_modes=12, nu=0.3):
    """lam, S(1), T built directly, bypassing every cache."""
    modes = PlateModes(n_modes)
    return modes.lam, HydroTables(modes).S1, stiffness_T(modes, nu)


def _assert_correct(tables, ref):
    lam, S1, T = ref
    np.testing.assert_allclose(tables.modes.lam, lam, rtol=1e-15)
    np.testing.assert_allclose(tables.hydro.S1, S1, rtol=0, atol=1e-14)
    np.testing.assert_allclose(tables.T, T, rtol=0, atol=1e-12 * np.abs(T).max())


def test_disk_cache_file_created_and_reused(tmp_path, monkeypatch):
    monkeypatch.setenv("CONEFMU_CACHE_DIR", str(tmp_path))
    clear_memory_cache()
    ref = _reference_arrays()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        t1 = get_tables(12, 0.3)
    folder = cache_dir()
    assert folder.parent == tmp_path and folder.name == model.__version__
    files = sorted(p.name for p in folder.iterdir())
    from model.core.cache import TABLE_FORMAT
    assert files == [f"hydro-N12-{TABLE_FORMAT}.npz", f"shell-N12-nu0.3-{TABLE_FORMAT}.npz"], files
    _assert_correct(t1, ref)
    clear_memory_cache()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        t2 = get_tables(12, 0.3)                     # from disk
    assert t2 is not t1
    _assert_correct(t2, ref)
    clear_memory_cache()


@pytest.mark.parametrize("damage", ["garbage", "truncated", "empty"])
def test_corrupt_cache_file_rebuilt_with_warning(tmp_path, monkeypatch, damage):
    monkeypatch.setenv("CONEFMU_CACHE_DIR", str(tmp_path))
    clear_memory_cache()
    ref = _reference_arrays()
    get_tables(12, 0.3)
    for path in cache_dir().glob("*.npz"):
        data = path.read_bytes()
        path.write_bytes({"garbage": b"not a zip file at all" * 10,
                          "truncated": data[: len(data) // 2],
                          "empty": b""}[damage])
    clear_memory_cache()
    with pytest.warns(RuntimeWarning, match="unreadable"):
        tables = get_tables(12, 0.3)
    _assert_correct(tables, ref)
    clear_memory_cache()
    with warnings.catch_warnings():                  # the rebuilt files are good again
        warnings.simplefilter("error")
        _assert_correct(get_tables(12, 0.3), ref)
    clear_memory_cache()


def test_unwritable_cache_dir_still_gives_tables(tmp_path, monkeypatch):
    """A cache folder that cannot be created or written: warning, and correct tables. (A plain
    file in the way works even as root, for whom chmod 0o555 does not stop writes.)"""
    blocker = tmp_path / "a-file"
    blocker.write_text("in the way")
    monkeypatch.setenv("CONEFMU_CACHE_DIR", str(blocker / "cache"))
    clear_memory_cache()
    ref = _reference_arrays()
    with pytest.warns(RuntimeWarning, match="cannot write"):
        tables = get_tables(12, 0.3)
    _assert_correct(tables, ref)
    clear_memory_cache()


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0,
                    reason="root ignores directory permissions")
def test_read_only_cache_dir_still_gives_tables(tmp_path, monkeypatch):
    monkeypatch.setenv("CONEFMU_CACHE_DIR", str(tmp_path))
    cache_dir().mkdir(parents=True)
    cache_dir().chmod(0o555)
    clear_memory_cache()
    try:
        ref = _reference_arrays()
        with pytest.warns(RuntimeWarning, match="cannot write"):
            tables = get_tables(12, 0.3)
        _assert_correct(tables, ref)
    finally:
        cache_dir().chmod(0o755)
        clear_memory_cache()


def test_get_tables_validates_arguments():
    for bad in (0, -3, 2.5, model.N_MAX + 1):
        with pytest.raises(ValueError, match="n_modes"):
            get_tables(bad)
    for bad in (0.0, 0.5, -0.1, float("nan")):
        with pytest.raises(ValueError, match="nu"):
            get_tables(20, bad)


# --------------------------------------------------------------------------------------------
# Cone: validation, presets, scales
# --------------------------------------------------------------------------------------------
_BAD = [("h", v) for v in (0.0, -0.01, math.nan, math.inf)] \
    + [("beta", v) for v in (0.0, -0.1, math.nan, 30.001 * DEG, 10.0)] \
    + [("V", v) for v in (0.0, -1.0, math.nan)] \
    + [("R", v) for v in (0.0, -1.0, math.nan)] \
    + [("E", v) for v in (0.0, -2e11, math.nan)] \
    + [("rho_s", v) for v in (0.0, -1.0, math.nan)] \
    + [("rho", v) for v in (0.0, -1.0, math.nan)] \
    + [("nu", v) for v in (0.0, 0.5, -0.2, 0.7, math.nan)]


@pytest.mark.parametrize("name, value", _BAD, ids=[f"{n}={v:g}" for n, v in _BAD])
def test_cone_rejects_invalid_inputs(name, value):
    with pytest.raises(ValueError, match=rf"^{name} ") as info:
        Cone(**{name: value})
    message = str(info.value)
    assert any(rng in message for rng in ("> 0", "(0, 0.5)", "30] deg")), message


@pytest.mark.parametrize("h, R", [(1.0, 1.0), (2.0, 1.0), (0.2, 0.1)])
def test_cone_rejects_h_not_below_R(h, R):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(ValueError, match=r"^h .*R"):
            Cone(h=h, R=R)


def test_cone_accepts_beta_30_deg():
    with pytest.warns(UserWarning, match="20 deg"):
        assert Cone(beta=30 * DEG).beta == pytest.approx(30 * DEG)


def test_cone_presets():
    c2 = Cone()
    assert (c2.h, c2.beta, c2.V, c2.R, c2.E, c2.rho_s, c2.nu, c2.rho) == \
        (0.01, pytest.approx(10 * DEG, rel=1e-15), 12.0, 1.0, 2.1e11, 7850.0, 0.3, 1000.0)
    assert Cone.case2() == c2
    assert Cone.case2(V=6.0) == Cone(V=6.0)
    c1 = Cone.case1()
    assert (c1.h, c1.beta, c1.V, c1.R, c1.E, c1.rho_s, c1.nu, c1.rho) == \
        (1.5e-3, pytest.approx(6 * DEG, rel=1e-15), 8.28, 0.128, 1.2e11, 2700.0, 0.3, 1000.0)
    assert Cone.case1(V=5.0).V == 5.0 and Cone.case1(V=5.0).R == 0.128
    with pytest.raises(dataclasses.FrozenInstanceError):
        c2.V = 3.0                                     # frozen


def test_cone_scales():
    """Scales of (2.9)-(2.10), (2.19) and the force scale rho V^2 R^2 / sin(beta) (NOTES
    erratum 1, not the printed rho V^2 R^2 of (3.44)); checked on case 1 (R != 1)."""
    c = Cone.case1()
    sb = math.sin(c.beta)
    assert c.F_scale == pytest.approx(c.rho * c.V**2 * c.R**2 / sb, rel=1e-14)
    assert c.F_scale / (c.rho * c.V**2 * c.R**2) == pytest.approx(1 / sb, rel=1e-14)
    assert c.p_scale == pytest.approx(c.rho * c.V**2 / sb, rel=1e-14)
    assert c.T_sc == pytest.approx(c.R * sb / c.V, rel=1e-14)
    assert c.w_scale == pytest.approx(c.R * sb, rel=1e-14)
    assert c.u_scale == pytest.approx(c.R * sb * math.tan(c.beta), rel=1e-14)
    assert c.strain_scale == pytest.approx(c.h * sb / (2 * c.R), rel=1e-14)
    assert c.D == pytest.approx(c.E * c.h**3 / (12 * (1 - c.nu**2)), rel=1e-14)
    assert c.T_impact == pytest.approx(math.pi * c.R * sb / (4 * c.V), rel=1e-14)
    # omega_n = sqrt(mu_n / alpha) / T_sc, i.e. alpha = (omega_scale T_sc)^-2 (§3.2)
    assert c.alpha == pytest.approx((c.omega_scale * c.T_sc) ** -2, rel=1e-12)
