"""Entry motion (issue 13): prescribed speed and free drop, against independent references.

* limits: FreeDrop(mass -> oo, g = 0) and a constant PrescribedSpeed are the paper's
  constant-speed entry (shell and rigid);
* the rigid cone's free drop with g = 0 against the closed form of momentum conservation,
  (M + m_a) V = M V0 with a = 4 z / (pi sin beta), hence M z + k z^4 / 4 = M V0 t, and its
  peak deceleration where m_a = 2 M / 7;
* a very stiff shell in free drop tends to that rigid closed form;
* the impulse balance M (V(t) - V0) + P_e(t) = M g t - int F dt for the elastic cone, with
  P_e integrated here from the plate modes (not the code's moment formula);
* a prescribed variable speed against an integration in time t written here from the
  equations (docs/physics.md (M6)-(M9)), not the code's integration in a;
* first contact from a height z0, the penetration stage's energy, convergence in N and rtol,
  bad inputs and a receding body.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate

import model
from model import Cone, FreeDrop, PrescribedSpeed

CASE1 = Cone.case1()


def _rel(x, y):
    x, y = np.asarray(x, float), np.asarray(y, float)
    return float(np.abs(x - y).max() / np.abs(y).max())


# ------------------------------------------------------------------------------- limits
@pytest.mark.parametrize("kind", ["shell", "rigid"])
@pytest.mark.parametrize("motion", [FreeDrop(1e12, g=0.0),
                                    PrescribedSpeed([-1.0, 1.0], [CASE1.V, CASE1.V])],
                         ids=["free-drop-1e12kg", "prescribed-constant"])
def test_limits_reproduce_the_constant_speed_entry(kind, motion):
    """Measured: 2e-9 or better on every output (the t-unknown of the motion systems is
    integrated, t(a) of the constant-speed one exact; 1e-11 for the rigid model); asserted
    1e-6 as the issue asks."""
    t = np.linspace(0.0, 3 * CASE1.T_sc, 301)
    ref = model.simulate(CASE1, 20, t_eval=t, model=kind)
    got = model.simulate(CASE1, 20, t_eval=t, model=kind, motion=motion)
    for name in ("a", "F", "V", "z"):
        assert _rel(getattr(got, name), getattr(ref, name)) < 1e-6, name
    if kind == "shell":
        x = np.array([0.5, 0.95]) * CASE1.R
        assert _rel(got.w(x), ref.w(x)) < 1e-6
        for name in ("xx_outer", "tt_inner"):
            assert _rel(got.strains(x)[name], ref.strains(x)[name]) < 1e-6, name
    np.testing.assert_allclose(ref.V, CASE1.V, rtol=0, atol=1e-12)


# ------------------------------------------------------------------ rigid closed forms
def _rigid_free_drop_closed_form(cone, M, t):
    """g = 0: (M + m_a(z)) V = M V0, m_a = 4 rho a^3 / 3 = k z^3 with a = 4 z/(pi sin beta),
    so M z + k z^4 / 4 = M V0 t (z by Newton's method), V = M V0 / (M + k z^3),
    F = -M dV/dt = 3 k z^2 V^3 M V0 ... written as F = 3 k z^2 V^2 M / (M + k z^3)."""
    k = 4 * cone.rho / 3 * (4 / (math.pi * math.sin(cone.beta)))**3
    z = np.array(t, float) * cone.V
    for _ in range(50):
        z -= (M * z + k * z**4 / 4 - M * cone.V * np.asarray(t)) / (M + k * z**3)
    V = M * cone.V / (M + k * z**3)
    F = 3 * k * z**2 * V**2 * M / (M + k * z**3)
    return z, V, F, k


def test_rigid_free_drop_is_momentum_conservation():
    M = 5.0
    T = CASE1.T_sc
    t = np.linspace(0.02, 0.85, 12) * T
    res = model.simulate(CASE1, 8, t_eval=t, model="rigid", motion=FreeDrop(M, g=0.0))
    assert np.all(res.stage == 1)
    z, V, F, k = _rigid_free_drop_closed_form(CASE1, M, t)
    assert _rel(res.z, z) < 1e-6 and _rel(res.V, V) < 1e-6 and _rel(res.F, F) < 1e-6
    np.testing.assert_allclose(res.a, 4 * z / (math.pi * math.sin(CASE1.beta)), rtol=1e-6)
    np.testing.assert_allclose(res.m_added, k * z**3, rtol=1e-6)        # 4 rho a^3 / 3


def test_peak_deceleration_where_the_added_mass_is_two_sevenths_of_the_mass():
    """dF/dz = 0 for F = 3 k z^2 V^2 M/(M + k z^3), V = M V0/(M + k z^3): with u = k z^3/M,
    F ~ z^2 / (1 + u)^3 and d/dz ln F = 2/z - 9 k z^2/(M + k z^3) = 0 gives u = 2/7, so the
    deceleration (F = -M dV/dt) peaks where m_a = 2M/7 and V = 7 V0 / 9."""
    M = 5.0
    t = np.linspace(0.0, 1.0, 4001) * CASE1.T_sc
    res = model.simulate(CASE1, 8, t_eval=t, model="rigid", motion=FreeDrop(M, g=0.0))
    i = int(np.argmax(-res.acc))
    assert 0 < i < len(t) - 1                                  # an interior maximum
    assert abs(res.m_added[i] / M - 2 / 7) < 2e-3              # the sampling's resolution
    assert abs(res.V[i] / CASE1.V - 7 / 9) < 1e-3
    np.testing.assert_allclose(res.F, -M * res.acc, rtol=1e-9, atol=1e-9 * res.F.max())


def test_a_stiff_shell_falls_like_the_rigid_cone():
    """The elastic free drop with E x 1e3 and x 1e4: the impact stage's deviation from the
    rigid closed form falls like alpha ~ 1/E (measured 6.2e-4 and 6.2e-5: a ratio of 10 per
    decade of E)."""
    M = 5.0
    t = np.linspace(0.05, 0.8, 16) * CASE1.T_sc
    z, V, F, _ = _rigid_free_drop_closed_form(CASE1, M, t)
    dev = []
    for factor in (1e3, 1e4):
        stiff = CASE1.replace(E=CASE1.E * factor)
        res = model.simulate(stiff, 12, t_eval=t, motion=FreeDrop(M, g=0.0), rtol=1e-10)
        dev.append(max(_rel(res.V, V), _rel(res.F, F)))
    assert dev[1] < 1e-4 and 7 < dev[0] / dev[1] < 14, dev


def test_a_stiff_shell_deflects_like_the_quasistatic_cone():
    """A light body (1 kg, decelerated at up to 570 g) dropped with E x 1e2 and x 1e3: the
    elastic shell's deflection tends to the quasi-static one (rigid-cone load with its
    added-mass pressure and the shell's d'Alembert load on the static shell) like 1/E
    (measured 3.5e-3 and 3.4e-4). The shell's inertia alone moves the quasi-static w by 12 %
    of its amplitude here, so each load term is checked by an independent code path (the
    dynamic modal system against the static solve). And a frame braked at 2000 m/s2 since
    before contact: the shell, in equilibrium with that load at contact, carries none of it
    afterwards in either model."""
    M = 1.0
    t = np.linspace(0.05, 0.95, 10) * CASE1.T_impact
    x = np.array([0.3, 0.6]) * CASE1.R
    for motion in (FreeDrop(M, g=0.0), _braking(CASE1, 2000.0)):
        dev = []
        for factor in (1e2, 1e3):
            stiff = CASE1.replace(E=CASE1.E * factor)
            qs = model.simulate(stiff, 12, t_eval=t, model="quasistatic", motion=motion)
            sh = model.simulate(stiff, 12, t_eval=t, motion=motion, rtol=1e-10)
            wq = qs.w(x)
            dev.append(np.abs(sh.w(x) - wq).max() / np.abs(wq).max())
        assert dev[1] < 1e-3 and 7 < dev[0] / dev[1] < 14, (motion, dev)


# --------------------------------------------------------------------- impulse balance
def _psi_moments_by_quadrature(tables):
    """int_0^1 psi_n r dr by Gauss-Legendre quadrature of the plate modes."""
    r, w = np.polynomial.legendre.leggauss(400)
    r = 0.5 * (r + 1.0)
    return (tables.modes.psi(r) * (0.5 * w * r)).sum(axis=1)


@pytest.mark.parametrize("cone, M", [(CASE1, 5.0), (Cone.case2(12.0), 1500.0)],
                         ids=["case1-5kg", "case2-1500kg"])
def test_impulse_balance_of_the_elastic_free_drop(cone, M):
    """M (V - V0) + P_e = M g t - int_0^t F dt through both stages, P_e = -rho_s h int w_t dS
    from the modes by quadrature; int F dt by Simpson's rule on each stage (the force drops
    at t*, so the grid stops just before it and starts again just after). Measured 5.4e-9
    (case 1) and 2.2e-9 (case 2) of M V0, about the quadrature's error; asserted 1e-7. P_e
    itself reaches 1.7e-2 and 8e-3 of M V0 (M = 5 and 1500 kg): kept, not negligible."""
    g = 9.81
    first = model.Solver(cone, 12, motion=FreeDrop(M, g=g), rtol=1e-10)
    first.advance_to(1.5 * cone.T_sc)
    t_star = first.t_star * cone.T_sc
    t = np.concatenate([np.linspace(0.0, t_star * (1 - 1e-12), 3001),
                        np.linspace(t_star * (1 + 1e-12), 3 * cone.T_sc, 3001)])
    res = model.simulate(cone, 12, t_eval=t, motion=FreeDrop(M, g=g), rtol=1e-10)
    assert np.all(res.stage[:3001] == 1) and np.all(res.stage[3001:] == 2)
    P = _psi_moments_by_quadrature(res.tables)
    P_e = -cone.rho_s * cone.h * 2 * np.pi * cone.R**2 * (res.bdot @ P)
    impact = integrate.cumulative_simpson(res.F[:3001], x=t[:3001], initial=0.0)
    after = integrate.cumulative_simpson(res.F[3001:], x=t[3001:], initial=0.0)
    impulse = np.concatenate([impact, impact[-1] + after])
    lhs = M * (res.V - cone.V) + P_e
    rhs = M * g * t - impulse
    assert np.abs(lhs - rhs).max() < 1e-7 * M * cone.V
    np.testing.assert_allclose(res.P_e, P_e, rtol=1e-10, atol=1e-14)
    # the shell's elastic momentum is not negligible against the body's change of momentum
    assert np.abs(P_e).max() > 1e-3 * M * cone.V


def test_momentum_of_water_and_shell_is_the_impulse_of_the_force():
    """States.P_fe = P_f + P_e (loads.momentum, the iterated coupling's impulse): at constant
    speed its change less the shell's P_e (from quadrature moments of psi_n, M18) is the
    impulse of the force, int F dt by Simpson's rule on the pressure-integrated F (3.44),
    through both stages (F = dP_f/dt, M12); in a free drop M V + P_fe = M V0 + M g t (M34)
    with V from the solver's own momentum variables (M19). Measured 1.1e-9 of max P_fe
    (P_e 2.5 % of it) and 5e-16 of M V0; a factor 1.05 on any of the three terms of
    loads.momentum fails both."""
    cone, N, g, M = CASE1, 12, 9.81, 5.0
    first = model.Solver(cone, N, rtol=1e-10)
    first.advance_to(1.5 * cone.T_sc)
    t_star = first.t_star * cone.T_sc
    t = np.concatenate([np.linspace(0.0, t_star * (1 - 1e-12), 3001),
                        np.linspace(t_star * (1 + 1e-12), 2 * cone.T_sc, 3001)])
    s = model.Solver(cone, N, rtol=1e-10).states(t)
    P = _psi_moments_by_quadrature(model.get_tables(N, cone.nu))
    P_e = -cone.rho_s * cone.h * 2 * np.pi * cone.R**2 * (s.bdot @ P)
    impact = integrate.cumulative_simpson(s.F[:3001], x=t[:3001], initial=0.0)
    after = integrate.cumulative_simpson(s.F[3001:], x=t[3001:], initial=0.0)
    impulse = np.concatenate([impact, impact[-1] + after])
    scale = np.abs(s.P_fe).max()
    assert np.abs(s.P_fe - P_e - impulse).max() < 1e-7 * scale
    assert np.abs(P_e).max() > 1e-3 * scale              # the shell's part is tested too
    drop = model.Solver(cone, N, motion=FreeDrop(M, g=g)).states(t)
    total = M * drop.V + drop.P_fe - M * (cone.V + g * t)
    assert np.abs(total).max() < 1e-12 * M * cone.V


# ------------------------------------------------------ prescribed speed, independently
def _integrate_in_time(cone, N, vfun, vdfun, t_eval):
    """(b, q, a) in t from (M6), (M7) and (M9): db/dt = M^-1 (q - gamma v f(a)),
    dq/dt = -K b / alpha + (v' - v'(0)) P (the shell at rest and unloaded at contact, t = 0:
    it carries the change of the frame's acceleration), da/dt = (v - Q.b') / (pi/4 + Q'.b);
    then a = 1 and db/dt = M(1)^-1 (q - gamma v f(1)). Returns a(t), b(t), z(t)."""
    tab = model.get_tables(N, cone.nu)
    K = tab.K(cone.delta) / cone.alpha
    P = _psi_moments_by_quadrature(tab)
    g = cone.gamma

    def parts(a, y, t):
        b, q = y[:N], y[N:2 * N]
        Q, dQ, S, f = tab.hydro.at(min(a, 1.0))
        bdot = np.linalg.solve(np.eye(N) + g * S, q - g * vfun(t) * f)
        return b, bdot, Q, dQ

    def impact(t, y):
        a = y[-1]
        b, bdot, Q, dQ = parts(a, y, t)
        adot = (vfun(t) - Q @ bdot) / (np.pi / 4 + dQ @ b)
        return np.concatenate([bdot, -K @ b + (vdfun(t) - vdfun(0.0)) * P, [adot]])

    def full(t, y):
        return y[-1] - 1.0
    full.terminal, full.direction = True, 1
    y0 = np.zeros(2 * N + 1)
    first = integrate.solve_ivp(impact, (0.0, t_eval[-1]), y0, method="DOP853", rtol=1e-12,
                                atol=1e-14, dense_output=True, events=full)
    t_star = first.t_events[0][0]

    def wet(t, y):
        b, bdot, _, _ = parts(1.0, y, t)
        return np.concatenate([bdot, -K @ b + (vdfun(t) - vdfun(0.0)) * P, [0.0]])
    second = integrate.solve_ivp(wet, (t_star, t_eval[-1]), first.y[:, -1], method="DOP853",
                                 rtol=1e-12, atol=1e-14, dense_output=True)
    Y = np.array([(first if tk <= t_star else second).sol(tk) for tk in t_eval])
    return Y[:, -1], Y[:, :N], t_star


def test_prescribed_variable_speed_against_an_integration_in_time():
    """V(t) = V0 (1 - 0.25 sin 1.5 t / T_sc), given as a callable with its derivative and as
    samples (cubic spline): a, b and t* against the integration in t above. Measured 3e-12
    (callable, Hermite pieces of T_sc/200) and 5e-10 (200 samples); asserted 1e-6."""
    cone, N = CASE1, 8
    T, V0 = cone.T_sc, cone.V

    def v(t):
        return 1.0 - 0.25 * math.sin(1.5 * t)

    def vd(t):
        return -0.375 * math.cos(1.5 * t)
    tau = np.linspace(0.0, 2.5, 101)
    a_ref, b_ref, t_star = _integrate_in_time(cone, N, v, vd, tau)
    samples = np.linspace(-0.5, 3.0, 200) * T
    motions = {"callable": PrescribedSpeed(lambda t: V0 * v(t / T),
                                           dVdt=lambda t: V0 / T * vd(t / T)),
               "samples": PrescribedSpeed(samples, V0 * np.array([v(s / T) for s in samples]))}
    for label, motion in motions.items():
        res = model.simulate(cone, N, t_eval=tau * T, motion=motion, rtol=1e-11)
        assert abs(res.t_star / T - t_star) < 1e-6 * t_star, label
        assert np.abs(res.a / cone.R - a_ref).max() < 1e-6, label
        assert _rel(res.b / cone.w_scale, b_ref) < 1e-6, label
        np.testing.assert_allclose(res.V / V0, [v(x) for x in tau], rtol=1e-6)
        # the depth: Wagner's condition (M8) before t*, the speed's integral after
        Z = tau - (0.25 / 1.5) * (1.0 - np.cos(1.5 * tau))
        np.testing.assert_allclose(res.z / (V0 * T), Z, rtol=0, atol=1e-6, err_msg=label)


def test_prescribed_samples_reach_the_surface_at_the_closed_form_time():
    """A linear speed V0 - c t given by samples, from z0 above the surface: contact where
    V0 t - c t^2 / 2 = z0, nothing on the shell before, and the depth after it is the
    speed's integral through the impact and penetration stages."""
    cone, z0, c = CASE1, 1e-3, 300.0
    V0, T = cone.V, cone.T_sc
    t_c = (V0 - math.sqrt(V0**2 - 2 * c * z0)) / c
    samples = np.linspace(0.0, 3.0 * T, 7)
    motion = PrescribedSpeed(samples, V0 - c * samples)
    t = np.sort(np.concatenate([np.linspace(0.0, 3.0 * T, 61), [t_c]]))
    res = model.simulate(cone, 6, t_eval=t, motion=motion, z0=z0, rtol=1e-10)
    air = t < t_c
    assert np.all(res.a[air] == 0) and np.all(res.b[air] == 0) and np.all(res.a[~air] >= 0)
    assert res.stage[-1] == 2
    np.testing.assert_allclose(res.z, -z0 + V0 * t - c * t**2 / 2, rtol=0,
                               atol=1e-8 * cone.R)


# ------------------------------------------------------------------- first contact
def test_first_contact_from_a_height():
    """A drop from z0: free fall until the vertex touches (an event at the closed-form
    time), nothing on the shell before; then the entry of a body whose speed at contact is
    sqrt(V0^2 + 2 g z0)."""
    M, g, z0 = 5.0, 9.81, 0.01
    V0 = CASE1.V
    t_c = (math.sqrt(V0**2 + 2 * g * z0) - V0) / g
    t = np.sort(np.concatenate([np.linspace(0.0, 2 * t_c, 41), [t_c]]))
    res = model.simulate(CASE1, 8, t_eval=t, motion=FreeDrop(M, g=g), z0=z0)
    air = t < t_c
    assert np.all(res.stage[air] == 0) and np.all(res.stage[~air] == 1)
    assert np.all(res.F[air] == 0) and np.all(res.a[air] == 0) and np.all(res.b[air] == 0)
    np.testing.assert_allclose(res.z[air], -z0 + V0 * t[air] + g * t[air]**2 / 2, atol=1e-15)
    np.testing.assert_allclose(res.V[air], V0 + g * t[air], rtol=1e-14)
    k = int(np.searchsorted(t, t_c))
    assert abs(res.z[k]) < 1e-12 and abs(res.V[k] - math.sqrt(V0**2 + 2 * g * z0)) < 1e-9


# --------------------------------------------------------- penetration, N, tolerances
def test_free_drop_penetration_keeps_its_energy():
    """After t* the free-drop system is conservative: kinetic energy of (b', v) with the
    bordered mass matrix (M17) + strain energy + potential of gravity is constant; gravity
    acts on the whole body, -M g z, and on the shell's deflection, (2 pi / gamma) g P.b (its
    weight against its displacement relative to the frame, (2 pi/gamma) being the shell's
    mass per unit modal amplitude). Its terms are built here from the tables, not from the
    code's closed form."""
    cone, M, N = CASE1, 5.0, 12
    s = model.Solver(cone, N, motion=FreeDrop(M, g=9.81))
    s.advance_to(1.1 * cone.T_sc)
    assert s.penetration is not None
    t = np.linspace(s.t_star, s.t_star + 30.0, 7) * cone.T_sc
    snaps = s.sample(t)
    tab = s.tables
    gam, alpha = cone.gamma, cone.alpha
    P = _psi_moments_by_quadrature(tab)
    e = P - gam * tab.hydro.f1
    A = np.zeros((N + 1, N + 1))
    A[:N, :N] = 2 * np.pi / gam * (np.eye(N) + gam * tab.hydro.S1)
    A[:N, N] = A[N, :N] = -2 * np.pi / gam * e
    mu = M / (cone.rho * cone.R**3)
    A[N, N] = mu + 4 / 3
    G = 9.81 * cone.T_sc / cone.V
    K = tab.K(cone.delta)
    energy = []
    for sn in snaps:
        b, bdot = sn.b / cone.w_scale, sn.bdot / cone.V
        x = np.concatenate([bdot, [sn.V / cone.V]])
        z = sn.z / cone.w_scale
        energy.append(0.5 * x @ A @ x + 2 * np.pi / gam * b @ K @ b / (2 * alpha) - mu * G * z
                      + 2 * np.pi / gam * G * P @ b)
    energy = np.array(energy)
    assert np.abs(energy - energy[0]).max() < 1e-9 * np.abs(energy).max()


def test_elastic_free_drop_converges_in_N_and_rtol():
    """case 1, M = 5 kg: V and F at N = 8, 12 against N = 20 (measured on V 6.0e-4 and 1.5e-4,
    on F 4.3e-2 and 1.8e-2 of its peak: the force's high modes converge as in the
    constant-speed entry, NOTES); and rtol 1e-6 against 1e-10 (7e-8 on V, 7e-6 on F)."""
    t = np.linspace(0.0, 3 * CASE1.T_sc, 121)
    runs = {n: model.simulate(CASE1, n, t_eval=t, motion=FreeDrop(5.0)) for n in (8, 12, 20)}
    for n, tol_V, tol_F in ((8, 1e-3, 6e-2), (12, 5e-4, 3e-2)):
        assert _rel(runs[n].V, runs[20].V) < tol_V
        assert _rel(runs[n].F, runs[20].F) < tol_F
    assert _rel(runs[12].V, runs[20].V) < _rel(runs[8].V, runs[20].V) * 1.5
    loose = model.simulate(CASE1, 12, t_eval=t, motion=FreeDrop(5.0), rtol=1e-6)
    tight = model.simulate(CASE1, 12, t_eval=t, motion=FreeDrop(5.0), rtol=1e-10)
    assert _rel(loose.V, tight.V) < 1e-5 and _rel(loose.F, tight.F) < 1e-4


# ------------------------------------------------------------------------ bad inputs
@pytest.mark.parametrize("kwargs, error, match", [
    (dict(mass=0.0), ValueError, "mass must be finite and > 0 kg"),
    (dict(mass=-1.0), ValueError, "mass"),
    (dict(mass=float("nan")), ValueError, "mass"),
    (dict(mass="5"), TypeError, "mass must be a real number"),
    (dict(mass=5.0, g=-1.0), ValueError, "g must be finite and >= 0"),
])
def test_free_drop_rejects_bad_inputs(kwargs, error, match):
    with pytest.raises(error, match=match):
        FreeDrop(**kwargs)


def test_bad_motion_and_height_are_named():
    with pytest.raises(TypeError, match="motion must be"):
        model.Solver(CASE1, 8, motion="free_drop")
    with pytest.raises(ValueError, match="z0 must be a finite height >= 0 m"):
        model.Solver(CASE1, 8, motion=FreeDrop(5.0), z0=-0.1)
    with pytest.raises(ValueError, match="t must increase"):
        PrescribedSpeed([0.0, 0.0, 1.0], [1.0, 1.0, 1.0])
    with pytest.raises(model.dynamics.motion.MotionError,
                       match=r"past the prescribed speed's last sample \(t = 0.0001 s\)"):
        model.simulate(CASE1, 8, motion=PrescribedSpeed([0.0, 1e-4], [8.0, 8.0]))
    with pytest.raises(model.dynamics.motion.MotionError,
                       match="does not reach the water surface .z0. before its last sample"):
        model.Solver(CASE1, 8, motion=PrescribedSpeed([0.0, 1e-3], [8.0, 8.0]), z0=0.1)


def test_samples_ending_at_t_end_are_enough():
    """Speed samples that end exactly at t_end cover the run: a step's stages may look past
    the last sample, the solver stops its step there. The constant samples give the constant
    speed's run (an independent path: ConstantSpeed has no pieces at all)."""
    T = CASE1.T_sc
    t = np.linspace(0.0, 0.7 * T, 8)
    motion = PrescribedSpeed([0.0, 0.7 * T], [CASE1.V, CASE1.V])
    got = model.simulate(CASE1, 8, t_eval=t, motion=motion, rtol=1e-10)
    ref = model.simulate(CASE1, 8, t_eval=t, rtol=1e-10)
    assert np.allclose(got.a, ref.a, rtol=1e-8, atol=0)
    assert np.allclose(got.b, ref.b, rtol=0, atol=1e-7 * np.abs(ref.b).max())


def test_a_receding_body_is_a_wagner_breakdown():
    """The prescribed speed turns negative during the impact stage: the contact line would
    recede, which the Wagner model cannot describe: WagnerBreakdown with the time."""
    T = CASE1.T_sc
    motion = PrescribedSpeed(lambda t: CASE1.V * (1 - 3 * t / T),
                             dVdt=lambda t: -3 * CASE1.V / T)
    with pytest.raises(model.WagnerBreakdown, match=r"numerator|contact-line") as err:
        model.simulate(CASE1, 8, motion=motion)
    assert "t = " in str(err.value)


def _braking(cone, c=1000.0):
    """The speed V0 - c t [m/s] from 0.5 T_sc before contact to 3 T_sc: a frame braked at c
    [m/s2] since before contact, with which the shell is in equilibrium at contact."""
    t = np.linspace(-0.5, 3.0, 36) * cone.T_sc
    return PrescribedSpeed(t, cone.V - c * t)


@pytest.mark.parametrize("kind", ["shell", "quasistatic", "rigid"])
@pytest.mark.parametrize("motion", [None, FreeDrop(5.0, g=9.81), _braking(CASE1)],
                         ids=["constant", "drop", "braking"])
def test_the_pressure_integrated_over_the_wetted_disc_is_the_force(kind, motion):
    """Result.pressure (3.41) integrated over the wetted disc, 2 pi int_0^a p r dr (Gauss on
    r = a sin(theta), which takes the 1/sqrt(a^2 - r^2) edge), against the force F of
    (M12b), at three times of the impact stage (after t* the pressure is a modal series
    alone, 1 % off at N = 20, as F_series is). The pressure must leave out the frame's
    d'Alembert load, which is in the modal equations but is not a pressure (with it the
    drop's pressure was 0.5-2.8 % off), and the rigid cone's pressure is its own (it was 88 %
    off: no modal equation). Measured: 2e-4 .. 7e-4 where the added-mass pressure -v' phi_0
    rides on the modal series (N = 20), 1e-11 at constant speed for the closed forms."""
    cone = CASE1
    t = np.array([0.3, 0.5, 0.7]) * cone.T_sc
    res = model.simulate(cone, 20, t_eval=t, model=kind, motion=motion, rtol=1e-10)
    th, w = np.polynomial.legendre.leggauss(200)
    th, w = 0.25 * np.pi * (th + 1.0), 0.25 * np.pi * w
    exact = motion is None and kind != "shell"
    for i in range(len(t)):
        a = res.a[i]
        r = a * np.sin(th)
        F_p = 2 * np.pi * np.sum(w * res.pressure(r)[i] * r * a * np.cos(th))
        assert abs(F_p / res.F[i] - 1.0) < (1e-9 if exact else 1e-3), (i, F_p, res.F[i])


# ------------------------------------------- the stages after t* and the quasi-static shell
@pytest.mark.parametrize("motion", [FreeDrop(5.0, g=9.81), _braking(CASE1, 2000.0)],
                         ids=["free-drop", "braking"])
def test_penetration_stage_against_an_integration_in_time(motion):
    """After t* (a = 1, B = 0) the shell and the body obey (M16) at a = 1, written here from
    the kinetic energy's Hessian (M17) and integrated in time with solve_ivp from the code's
    state at t*:
        M1 b'' - e v' = -K b / alpha - gs P,    e = P - gamma f(1), M1 = I + gamma S(1),
        free drop: -(2 pi/gamma) e.b'' + (mu + 4/3) v' = mu G (gs = G);
        prescribed speed: v'(t) given (gs = v'(t_c), the braked frame's -c T_sc / V).
    The code solves them in closed form (wet modes of the Schur complement for the drop,
    forced wet modes for the speed, penetration.py); b and v agree with the integration over
    3 T_sc after t* (2 T_sc for the braking, whose samples end at
    3 T_sc): measured 2026-12-22 5e-13 (b) and 7e-14 (v) for the drop, 3e-13 for the
    braking; asserted 1e-9."""
    cone, N = CASE1, 8
    s = model.Solver(cone, N, motion=motion)
    s.advance_to(1.2 * cone.T_sc)
    pen = s.penetration
    assert pen is not None
    tab, gam, alpha = s.tables, cone.gamma, cone.alpha
    P = _psi_moments_by_quadrature(tab)
    e = P - gam * tab.hydro.f1
    M1 = np.eye(N) + gam * tab.hydro.S1
    K = tab.K(cone.delta)
    free = isinstance(motion, FreeDrop)
    G = 9.81 * cone.T_sc / cone.V
    gs = G if free else -2000.0 * cone.T_sc / cone.V
    A = np.zeros((N + 1, N + 1))
    A[:N, :N], A[:N, N] = M1, -e
    A[N, :N], A[N, N] = -(2 * np.pi / gam) * e, s.motion.mu + 4 / 3 if free else 0.0

    def rhs(t, y):
        b, bdot = y[:N], y[N:2 * N]
        load = -K @ b / alpha - gs * P
        if free:
            x = np.linalg.solve(A, np.concatenate([load, [s.motion.mu * G]]))
            bddot, vdot = x[:N], x[N]
        else:
            vdot = -2000.0 * cone.T_sc / cone.V               # the braking's v'
            bddot = np.linalg.solve(M1, load + e * vdot)
        return np.concatenate([bdot, bddot, [vdot]])

    start = pen.inputs
    t0 = start["t_star"]
    y0 = np.concatenate([start["b_star"], start["bdot_star"], [start["v_star"]]])
    end = t0 + 3.0 if free else 2.95          # the braking's samples end at 3 T_sc
    tau = np.linspace(t0, end, 61)[1:]
    sol = integrate.solve_ivp(rhs, (t0, tau[-1]), y0, method="DOP853", t_eval=tau,
                              rtol=1e-12, atol=1e-14)
    assert sol.success
    snaps = s.sample(tau * cone.T_sc)
    b = np.array([sn.b for sn in snaps]) / cone.w_scale
    v = np.array([sn.V for sn in snaps]) / cone.V
    assert all(sn.stage == 2 for sn in snaps)
    assert _rel(b, sol.y[:N].T) < 1e-9, _rel(b, sol.y[:N].T)
    assert _rel(v, sol.y[-1]) < 1e-9, _rel(v, sol.y[-1])


@pytest.mark.parametrize("motion", [FreeDrop(5.0, g=9.81), _braking(CASE1, 2000.0)],
                         ids=["free-drop", "braking"])
def test_the_quasi_static_shell_is_in_equilibrium_with_its_loads(motion):
    """model='quasistatic' with motion (M.10, M5): at every time after contact the static
    shell carries the rigid cone's pressure and the frame's d'Alembert load,
        (D + delta T) b = alpha gamma (a B Q(a) - v' f(a)) + alpha (v' - gs) P,
    formed here from the tables (P by quadrature), B and v' from the run, gs from the inputs
    (G for the drop, -c T_sc / V for the frame braked at c). Measured 2026-12-22: 1e-15 of
    max |b|; asserted 1e-12."""
    cone, N = CASE1, 8
    t = np.linspace(0.0, 2.0 * cone.T_sc, 81)
    res = model.simulate(cone, N, t_eval=t, model="quasistatic", motion=motion)
    tab, gam, alpha = res.tables, cone.gamma, cone.alpha
    P = _psi_moments_by_quadrature(tab)
    K = tab.K(cone.delta)
    free = isinstance(motion, FreeDrop)
    gs = 9.81 * cone.T_sc / cone.V if free else -2000.0 * cone.T_sc / cone.V
    wet = res.stage > 0
    assert wet.sum() > 50
    a = res.a[wet] / cone.R
    B = res.snapshots.B_sing[wet]
    vdot = res.acc[wet] * cone.T_sc / cone.V
    Q, _, _, f = tab.hydro.at(np.minimum(a, 1.0))
    load = alpha * gam * ((a * B)[:, None] * Q - vdot[:, None] * f) + \
        alpha * (vdot - gs)[:, None] * P
    b_own = np.linalg.solve(K, load.T).T
    b = res.b[wet] / cone.w_scale
    assert _rel(b, b_own) < 1e-12, _rel(b, b_own)


def test_pieces_grown_one_at_a_time_equal_pieces_given_at_once():
    """An input speed's pieces grow by one per communication step into doubling buffers
    (Pieces.append): across several regrowths they give v, v', v'' and Z of the same pieces
    given at once (Z by its own sum of the cubics' integrals), bit for bit."""
    from model.dynamics.motion import Pieces
    rng = np.random.default_rng(7)
    n = 150
    breaks = np.concatenate([[0.0], np.cumsum(rng.uniform(0.01, 0.1, n))])
    coef = rng.normal(size=(n, 4))
    grown = Pieces([0.0], np.zeros((0, 4)), extrapolate=True)
    for i in range(n):
        grown.append(breaks[i + 1], coef[i])
    whole = Pieces(list(breaks), coef)
    t = np.sort(rng.uniform(0.0, breaks[-1], 500))
    for x, y in zip(grown.values(t), whole.values(t), strict=True):
        np.testing.assert_array_equal(x, y)
    h = np.diff(breaks)
    Z = np.concatenate([[0.0], np.cumsum(coef[:, 0] * h + coef[:, 1] * h**2 / 2
                                         + coef[:, 2] * h**3 / 3 + coef[:, 3] * h**4 / 4)])
    np.testing.assert_allclose(grown.values(breaks[1:])[3], Z[1:], rtol=1e-12)
    assert grown.coef.shape == (n, 4) and len(grown.breaks) == n + 1


@pytest.mark.parametrize("method", ["RK45", "paper-rk4"])
def test_a_method_that_cannot_restart_says_so_where_a_speed_ends_a_step(method):
    """A speed known only up to some time (an input, the last of a speed's samples) cuts the
    step that passes it short and starts the integrator again there: a method whose stepper
    cannot (scipy's, the fixed-step RK4) gets a clear error naming the methods that can, up
    front for an input and at the last sample otherwise, where it used to crash with a
    TypeError or NotImplementedError; radau13 runs the same scene."""
    from model.dynamics.motion import InputSpeed
    cone = Cone.case1()
    with pytest.raises(ValueError, match=r"method must restart .*input speed.*'radau13'"):
        model.Solver(cone, n_modes=8, method=method, motion=InputSpeed())
    t = np.linspace(0.0, 0.5 * cone.T_sc, 30)           # ends well before t*
    speed = PrescribedSpeed(t, cone.V * (1 - 0.1 * t / cone.T_sc))
    solver = model.Solver(cone, n_modes=8, method=method, motion=speed)
    with pytest.raises(model.SolverError, match=r"last sample, t = .*'radau9'"):
        solver.advance_to(0.5 * cone.T_sc)
    assert solver.status == "failed"
    done = model.Solver(cone, n_modes=8, method="radau13", motion=speed).advance_to(
        0.5 * cone.T_sc)
    assert done.stage == 1 and math.isfinite(done.F)
