"""model.analysis.coupling, the Jacobi master of a partitioned drop test, against the
stability analysis of docs/coupling.md and the monolithic free drop.

* rigid-cone toy (the added-mass model): the spurious root of the plain exchange has
  |lambda| = sqrt(m_a / M) (M37) at every step size, so the boundary is M / m_a(R) = 1; the
  corrected exchange's root is sqrt(|m_a - m| / (M + m)) (M38), zero for m = m_a; the
  coupling error falls like h (held inputs) and h^2 (extrapolated), measured;
* the elastic cone (ConeFMU's Solver, stepped as its do_step steps it): at M / m_a(R) = 100
  the coupled drop equals model.FreeDrop within a coupling error of order 1 when the body
  gets F_body = F + dP_e/dt (M40); with ConeFMU's F alone it misses P_e / M, the elastic
  momentum of the reference; at M / m_a(R) = 0.1 the plain exchange is reported inaccurate
  and the corrected one diverged (the detections, not a crash).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import model
from model.analysis import coupling as cp
from model.dynamics.motion import FreeDrop

ROOT = Path(__file__).resolve().parents[1]
CASE1 = model.Cone.case1()
T = CASE1.T_sc
Z0 = 2e-3


def _rigid(ratio, div, scheme, extrapolate=0, t_end=3.0, **kw):
    M = cp.mass_for_ratio(CASE1, ratio)
    return cp.coupled_drop(CASE1, M, T / div, t_end * T, scheme, extrapolate, z0=Z0,
                           cone_model="rigid", **kw), M


def _t_star(M):
    return cp.reference_drop(CASE1, M, [0.0, T], z0=Z0, cone_model="rigid")["t_star"]


# ------------------------------------------------------------ (M37): the plain exchange
@pytest.mark.parametrize("ratio", [0.8, 0.95, 1.05, 1.2])
@pytest.mark.parametrize("div", [30, 100, 300])
def test_plain_spurious_root_is_sqrt_ma_over_M_at_every_step(ratio, div):
    """After t* (m_a = m_a(R) constant) the plain Jacobi exchange's spurious mode grows per
    step by sqrt(m_a(R) / M) = sqrt(1 / ratio), independently of h: the boundary is 1."""
    run, M = _rigid(ratio, div, "plain")
    lam = cp.spurious_growth(run, _t_star(M) + 10 * T / div)
    assert lam == pytest.approx(math.sqrt(1.0 / ratio), rel=1e-5)
    assert (lam > 1.0) == (ratio < 1.0)


@pytest.mark.parametrize("div", [100, 300])
def test_measured_boundary_of_a_whole_drop_is_the_predicted_one(div):
    """Over a whole drop (3 T_sc) the plain exchange diverges just below M / m_a(R) = 1 and
    not just above it, at T_sc/100 and T_sc/300."""
    assert _rigid(0.9, div, "plain")[0].diverged
    assert not _rigid(1.05, div, "plain")[0].diverged


def test_plain_exchange_below_the_boundary_is_reported_diverged_not_raised():
    run, _ = _rigid(0.1, 100, "plain")
    assert run.diverged and "|V|" in run.reason
    assert cp.compare(run, {})["e_V"] == math.inf
    assert cp.classify(run, cp.compare(run, {})) == "diverged"


# ------------------------------------------------------- (M38): the corrected exchange
@pytest.mark.parametrize("factor", [0.2, 0.5])
def test_corrected_spurious_root_follows_the_mass_given_to_the_body(factor):
    """A body given m = factor m_a in place of m_a: lambda^2 = -(m_a - m)/(M + m) (M38),
    after t*: |lambda| = sqrt((1 - factor) / (ratio + factor)) in units of m_a(R)."""
    ratio = 0.5
    run, M = _rigid(ratio, 100, "corrected", mass_factor=factor, t_end=2.0)
    lam = cp.spurious_growth(run, _t_star(M) + 10 * T / 100)
    assert lam == pytest.approx(math.sqrt((1 - factor) / (ratio + factor)), rel=1e-5)


def test_corrected_exchange_has_no_spurious_mode_and_meets_1_percent_on_V_at_ratio_0_1():
    """m = m_a: the added-mass loop is gone ((M38), lambda = 0): after t* the second
    differences of V vanish to rounding. Accuracy at M / m_a(R) = 0.1, h = T_sc/100 against
    the closed-form rigid free drop (measured, docs/coupling.md): V within 1 % held
    (5.7e-3) and linear (4.4e-4, second order); F within 5 %, not 1 %: the cone is driven by
    the slope of its last two inputs, an acceleration 1.5 steps late (3.4e-2)."""
    run, M = _rigid(0.1, 100, "corrected", extrapolate=1)
    ts = _t_star(M)
    after = run.t[2:] > ts + 5 * T / 100
    assert np.abs(np.diff(run.V, 2)[after]).max() < 1e-12 * CASE1.V
    ref = cp.reference_drop(CASE1, M, run.t, z0=Z0, cone_model="rigid")
    err = cp.compare(run, ref)
    assert err["e_V"] < 1e-3 and 1e-2 < err["e_F"] < 5e-2
    held, _ = _rigid(0.1, 100, "corrected", extrapolate=0)
    assert not held.diverged
    assert 1e-3 < cp.compare(held, ref)["e_V"] < 1e-2


def test_corrected_held_force_error_falls_like_h_at_ratio_0_1():
    """F of the held corrected scheme at M / m_a(R) = 0.1 against the closed form, the
    exchange's 4-step answer to the force drop at t* left out (compare): first order,
    1.5e-2 at T_sc/300, 4.6e-3 at T_sc/1000 (with 3 steps left out both are 0.17)."""
    errs = []
    for div in (300, 1000):
        run, M = _rigid(0.1, div, "corrected")
        ref = cp.reference_drop(CASE1, M, run.t, z0=Z0, cone_model="rigid")
        errs.append(cp.compare(run, ref)["e_F"])
    assert errs[1] < 1e-2
    assert math.log(errs[0] / errs[1]) / math.log(1000 / 300) == pytest.approx(1.0, abs=0.25)


@pytest.mark.parametrize("scheme, extrapolate, order", [("plain", 0, 1.0), ("corrected", 0, 1.0),
                                                        ("plain", 1, 2.0), ("corrected", 1, 2.0)])
def test_coupling_error_order_at_ratio_100(scheme, extrapolate, order):
    """M / m_a(R) = 100, before t*: the error on V falls like h with held inputs and like h^2
    with extrapolated ones (measured 0.99 and 1.99-2.2 between T_sc/50 and T_sc/200)."""
    errs = []
    for div in (50, 100, 200):
        run, M = _rigid(100.0, div, scheme, extrapolate, t_end=0.72)
        ref = cp.reference_drop(CASE1, M, run.t, z0=Z0, cone_model="rigid")
        errs.append(cp.compare(run, ref)["e_V"])
    p = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(np.abs(p - order) < 0.3), p
    assert errs[1] < 2e-4


# ----------------------------------------------------------------- the elastic cone
def test_elastic_ratio_100_equals_the_free_drop_within_a_first_order_coupling_error():
    """ConeFMU's cone with a body of M = 100 m_a(R), given F_body = F + dP_e/dt (M40): V
    within 1e-3 of model.FreeDrop of the same elastic cone, the error halving with h
    (measured order 0.98-0.99, T_sc/20 .. T_sc/80, 0 < t < 0.8 T_sc)."""
    M = cp.mass_for_ratio(CASE1, 100.0)
    errs = []
    for div in (20, 40):
        run = cp.coupled_drop(CASE1, M, T / div, 0.8 * T, "plain", z0=Z0, force="F_body")
        ref = cp.reference_drop(CASE1, M, run.t, z0=Z0)
        errs.append(cp.compare(run, ref))
    order = math.log2(errs[0]["e_V"] / errs[1]["e_V"])
    assert 0.75 < order < 1.25
    assert errs[1]["e_V"] < 1e-3 and errs[1]["e_F"] < 1e-3


def test_elastic_force_alone_misses_the_elastic_momentum():
    """With ConeFMU's F (no dP_e/dt) the body's momentum M V lacks the shell's elastic
    momentum P_e of the reference (M34, M40): the run given F and the run given F_body differ
    by P_e / M, P_e taken from the monolithic run (M18). M / m_a(R) = 10, T_sc/40: measured
    to 4 % of max |P_e| / M (1.2e-2 m/s)."""
    M = cp.mass_for_ratio(CASE1, 10.0)
    with_F = cp.coupled_drop(CASE1, M, T / 40, 1.0 * T, "plain", z0=Z0)
    with_F_body = cp.coupled_drop(CASE1, M, T / 40, 1.0 * T, "plain", z0=Z0, force="F_body")
    res = model.simulate(CASE1, 20, t_eval=with_F.t, motion=FreeDrop(M, g=9.81), z0=Z0)
    expected = res.P_e / M
    assert np.abs(expected).max() > 1e-3 * CASE1.V             # the effect is there
    gap = with_F.V - with_F_body.V
    assert np.abs(gap - expected).max() < 0.1 * np.abs(expected).max()


def test_elastic_ratio_0_1_plain_is_reported_inaccurate_and_corrected_diverged():
    """M / m_a(R) = 0.1, T_sc/100 (measured, docs/coupling.md): the plain exchange of F is
    stable (the elastic cone's F hardly answers the body's acceleration, (M41)) but misses
    V by P_e / M (5 % by t = T_sc); the correction with m_added = 4 rho a^3 / 3 removes an
    added-mass force that F does not contain and diverges (a Wagner breakdown, caught)."""
    M = cp.mass_for_ratio(CASE1, 0.1)
    plain = cp.coupled_drop(CASE1, M, T / 100, 1.0 * T, "plain", z0=Z0)
    ref = cp.reference_drop(CASE1, M, plain.t, z0=Z0)
    err = cp.compare(plain, ref)
    assert cp.classify(plain, err) == "inaccurate" and 0.02 < err["e_V"] < 0.1
    corrected = cp.coupled_drop(CASE1, M, T / 100, 3.0 * T, "corrected", z0=Z0)
    assert corrected.diverged and "WagnerBreakdown" in corrected.reason


def test_bad_arguments_name_the_parameter():
    with pytest.raises(ValueError, match="scheme"):
        cp.coupled_drop(CASE1, 5.0, T / 10, T, "implicit")
    with pytest.raises(ValueError, match="t_end"):
        cp.coupled_drop(CASE1, 5.0, T / 10, 1.05 * T)
    with pytest.raises(ValueError, match="mass"):
        cp.coupled_drop(CASE1, -1.0, T / 10, T)
    with pytest.raises(ValueError, match="force"):
        cp.coupled_drop(CASE1, 5.0, T / 10, T, force="P")


def test_bench_quick_prints_the_summary():
    """bench/coupling_stability.py --quick (the rigid toy here; the elastic cone's cells are
    the tests above) ends with the SUMMARY line and its keys; the plain exchange's stable
    ratios at T_sc/100 start above the predicted boundary 1, the corrected one's at 0.1."""
    env = dict(os.environ, MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, str(ROOT / "bench" / "coupling_stability.py"),
                           "--quick", "--cone", "rigid"], capture_output=True, text=True,
                          env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    last = proc.stdout.strip().splitlines()[-1]
    assert last.startswith("SUMMARY ")
    summary = json.loads(last[len("SUMMARY "):])
    for key in ("min_mass_ratio_stable_plain", "min_mass_ratio_stable_corrected",
                "corrected_error_at_ratio_0.1", "backend"):
        assert key in summary
    assert summary["backend"] == "python" and summary["ecco"] is None
    assert summary["min_mass_ratio_stable_plain"] == 1.2          # grid 0.1, 0.5, 0.9, 1.2
    assert summary["min_mass_ratio_stable_corrected"] == 0.1
    assert summary["corrected_error_at_ratio_0.1"]["e_V"] < 1e-2


def test_from_histories_applies_the_divergence_criterion_of_coupled_drop():
    """Another master's histories (t > 0, as conefmu.cosim's CoupledRun gives them) are
    classified as coupled_drop classifies its own: the rigid toy's plain exchange at ratio
    0.5 leaves the energy bound at the same step with the same reason; a run that stops
    early is diverged, its arrays padded with NaN to t_end; an accurate one stays ok."""
    T = CASE1.T_sc
    for ratio, status in ((0.5, "diverged"), (100.0, "ok")):
        M = cp.mass_for_ratio(CASE1, ratio)
        run = cp.coupled_drop(CASE1, M, T / 100, 3 * T, "plain", z0=2e-3, cone_model="rigid")
        assert run.status == status
        ok = np.isfinite(run.V)
        other = cp.from_histories(CASE1, M, run.t[ok][1:], run.V[ok][1:], run.z[ok][1:],
                                  run.F[ok][1:], z0=2e-3, t_end=3 * T, cone_model="rigid")
        assert other.status == status and other.reason == run.reason
        assert len(other.t) == len(run.t)
        np.testing.assert_array_equal(np.isfinite(other.V), ok)
    M = cp.mass_for_ratio(CASE1, 100.0)
    run = cp.coupled_drop(CASE1, M, T / 100, 3 * T, "plain", z0=2e-3, cone_model="rigid")
    short = cp.from_histories(CASE1, M, run.t[1:50], run.V[1:50], run.z[1:50], run.F[1:50],
                              z0=2e-3, stopped="a step failed", t_end=3 * T,
                              cone_model="rigid")
    assert short.diverged and short.reason == "a step failed" and len(short.t) == 301
    assert np.isnan(short.V[50:]).all() and short.V[0] == CASE1.V and short.z[0] == -2e-3


def test_from_histories_speed_bound_is_the_energy_bound():
    """|V| just above 1.05 sqrt(M / (M - M_s)) (V0 + g t) (M_s = rho_s h pi R^2, the shell)
    is diverged at that point, just below it is not."""
    M = 0.5
    m_s = CASE1.rho_s * CASE1.h * math.pi * CASE1.R**2
    t = np.array([1e-4, 2e-4, 3e-4])
    limit = 1.05 * math.sqrt(M / (M - m_s)) * (CASE1.V + 9.81 * t[1])
    for factor, status in ((1 + 1e-6, "diverged"), (1 - 1e-6, "ok")):
        V = np.array([CASE1.V, factor * limit, CASE1.V])
        run = cp.from_histories(CASE1, M, t, V, np.zeros(3), np.zeros(3), g=9.81)
        assert run.status == status, run.reason
        if status == "diverged":
            assert "energy bound" in run.reason and np.isnan(run.V[3])


def test_from_histories_accepts_a_run_ending_on_the_step_nearest_t_end():
    """libcosim's clock is whole nanoseconds: T_sc/300 is 5386 ns and 900 steps end 0.3 us
    (0.06 steps) before 3 T_sc; that run is complete, one ending a step early is not."""
    T = CASE1.T_sc
    h = round(T / 300 * 1e9) / 1e9
    t = np.arange(1, 901) * h
    V = np.full(900, CASE1.V)
    ok = cp.from_histories(CASE1, 100.0, t, V, V * 0, V * 0, t_end=3 * T)
    assert ok.status == "ok" and 3 * T - t[-1] > 1e-7
    short = cp.from_histories(CASE1, 100.0, t[:-1], V[:-1], V[:-1] * 0, V[:-1] * 0,
                              t_end=3 * T)
    assert short.diverged and "before t_end" in short.reason


@pytest.mark.parametrize("t_over_T", [0.05, 0.4, 1.2])
def test_interface_mass_is_the_response_of_F_body_to_the_body_acceleration(t_over_T):
    """m_interface (M41) against a finite difference through the force: the impact-stage (or
    penetration-stage) kinematics at one fixed state (a, y) with two prescribed speeds equal
    at that time but of accelerations differing by s give F_body = F - (2 pi/gamma) P.b''
    (M40) differing by m_interface s, where m_interface = m_a - (2 pi/gamma) e.M^-1 e; well
    away from m_a = 4 rho a^3 / 3 (the shell's modes keep part of its mass from the body)."""
    from model.dynamics import loads
    from model.dynamics.impact import ImpactSystem
    V0 = CASE1.V
    t1, s = t_over_T * T, 50.0 * V0 / T                  # acceleration difference [m/s2]
    base = model.PrescribedSpeed(lambda t: V0 + 0.0 * t)
    solver = model.Solver(CASE1, 12, motion=base)
    snap = solver.advance_to(t1)
    rho_R3, a = CASE1.rho * CASE1.R**3, snap.dimless["a"]
    if snap.stage == 2:
        assert snap.m_interface == pytest.approx(
            snap.m_added - rho_R3 * (2 * math.pi / solver.gamma) * solver._eu_wet(), rel=1e-14)
        return                        # the penetration stage: the constant at a = 1
    Y = solver.step.y_many([a])
    # equal speed at t1 and at contact, acceleration +s at t1, none at contact (same gs)
    kicked = model.PrescribedSpeed(lambda t: V0 + s * (t - t1) * t**2 / t1**2)
    F_body = []
    for motion in (base, kicked):
        system = ImpactSystem(solver.tables, solver.alpha, solver.gamma, solver.delta,
                              motion.bind(CASE1, 0.0))
        k = system.kinematics(np.array([a]), Y, accel=True)
        B = loads.singular_coefficient(np.array([a]), k.adot, k.num)
        F = loads.force(np.array([a]), B, k.bddot, k.f, np.ravel(k.vdot))
        F_body.append(float(F[0] - (2 * math.pi / solver.gamma) * (k.bddot[0] @ system.P)))
        assert float(np.ravel(k.v)[0]) == pytest.approx(1.0, rel=1e-12)
    dvdot = s * T / V0                                   # in the paper's units
    m_fd = (F_body[1] - F_body[0]) / dvdot * rho_R3      # dF_body / dV' [kg]
    assert m_fd == pytest.approx(snap.m_interface, rel=1e-9, abs=1e-12 * snap.m_added)
    assert abs(snap.m_interface - snap.m_added) > 0.05 * snap.m_added


def test_elastic_exchange_of_F_body_extrapolated_and_the_interface_mass():
    """Issue 17's goal at M / m_a(R) = 100, T_sc/100 with the elastic cone: the body given
    F_body (M40) extrapolated linearly agrees with model.FreeDrop within 1e-3 on V and F
    (e_F leaves out the samples around t*: compare), plain and corrected with the interface
    mass (M41) alike. At M / m_a(R) = 1 and 0.5 the correction with the water's added mass
    4 rho a^3 / 3 over-corrects (F_body hardly answers the body's acceleration: (M41) is
    small and negative) and diverges at 0.5, where the interface mass stays stable and at 1
    is several times more accurate."""
    def err(ratio, scheme, mass):
        M = cp.mass_for_ratio(CASE1, ratio)
        run = cp.coupled_drop(CASE1, M, T / 100, 3 * T, scheme, 1, z0=Z0, force="F_body",
                              added_mass=mass)
        if run.diverged:
            return None
        e = cp.compare(run, cp.reference_drop(CASE1, M, run.t, z0=Z0))
        return max(e["e_V"], e["e_F"])
    for scheme, mass in (("plain", "m_added"), ("corrected", "m_interface")):
        e = err(100.0, scheme, mass)
        assert e is not None and e < 1e-3, (scheme, e)
    water, interface = err(1.0, "corrected", "m_added"), err(1.0, "corrected", "m_interface")
    assert water is not None and interface is not None and interface < 0.4 * water, \
        (water, interface)
    assert err(0.5, "corrected", "m_added") is None
    assert err(0.5, "corrected", "m_interface") is not None


# ------------------------------------------------------------- the iterated exchange (§5)
def _iterated(ratio, div, n_modes=12, **kw):
    M = cp.mass_for_ratio(CASE1, ratio)
    run = cp.coupled_drop(CASE1, M, T / div, 3.0 * T, "iterated", z0=Z0, n_modes=n_modes, **kw)
    ref = cp.reference_drop(CASE1, M, run.t, z0=Z0, n_modes=n_modes)
    return run, cp.compare(run, ref)


@pytest.fixture(scope="module")
def iterated_ratio_0_1():
    return {div: _iterated(0.1, div) for div in (30, 100)}


def test_iterated_exchange_meets_1_percent_at_ratio_0_1_where_every_explicit_one_fails(
        iterated_ratio_0_1):
    """Issue 17's goal: stable and within 1 % of model.FreeDrop (the monolithic run, its own
    integration of (M19)) at M / m_a(R) = 0.1 with h = T_sc/100, over 3 T_sc through t*.
    Measured (N = 12): e_V 3.2e-4, e_F 2.1e-3, 2.7 cone steps per communication step; the
    plain exchange of the same cone diverges or misses by 7 % there (the test above)."""
    run, err = iterated_ratio_0_1[100]
    assert run.status == "ok", run.reason
    assert err["e_V"] < 1e-3 and err["e_F"] < 1e-2, err
    assert run.iterations.max() <= 4 and run.iterations.mean() < 3.0, run.iterations


def test_iterated_exchange_error_falls_like_h_squared(iterated_ratio_0_1):
    """The cone sees V linear over the step and the body the step's exact impulse: second
    order (measured 2.2 on V, 2.0 on F from T_sc/30 to T_sc/100 at ratio 0.1; 1.8 on V at
    ratio 100)."""
    (_, e30), (_, e100) = iterated_ratio_0_1[30], iterated_ratio_0_1[100]
    order_V = math.log(e30["e_V"] / e100["e_V"]) / math.log(100 / 30)
    order_F = math.log(e30["e_F"] / e100["e_F"]) / math.log(100 / 30)
    assert order_V > 1.8 and order_F > 1.7, (order_V, order_F, e30, e100)
    heavy = [_iterated(100.0, div)[1]["e_V"] for div in (30, 100)]
    assert math.log(heavy[0] / heavy[1]) / math.log(100 / 30) > 1.6, heavy
    assert heavy[1] < 1e-6, heavy


def test_iterated_exchange_balances_momentum_at_every_communication_point():
    """M V + P_fe = M V0 + M g t at the step ends (M34) to the iteration's tolerance: the
    body's mean force over a step is the momentum the water and the shell took."""
    M = cp.mass_for_ratio(CASE1, 0.5)
    side = cp.ElasticCone(CASE1, 8, Z0)
    body = cp.RigidBody(M, V0=CASE1.V, z0=-Z0)
    h, exchange = T / 50, cp.IteratedExchange(side, body, 9.81, 1e-12)
    for k in range(100):
        exchange.step(k * h, (k + 1) * h)
        total = M * body.V + side.out["P_fe"] - M * (CASE1.V + 9.81 * (k + 1) * h)
        assert abs(total) < 1e-9 * M * CASE1.V, (k, total)


def test_iterated_exchange_retries_a_trial_on_which_the_cone_breaks_down(monkeypatch):
    """At h = T_sc/10 a secant trial speed is far enough off for the Wagner condition to
    break in the cone (measured: one trial in the run); iterated_step tries again halfway
    back to the last speed that ran, and the run ends ok."""
    failed = []
    step = cp.ElasticCone.step

    def counted(self, *args, **kw):
        try:
            return step(self, *args, **kw)
        except ArithmeticError as exc:
            failed.append(exc)
            raise

    monkeypatch.setattr(cp.ElasticCone, "step", counted)
    run, err = _iterated(0.1, 10)
    assert run.status == "ok", run.reason
    assert failed and all(isinstance(e, model.WagnerBreakdown) for e in failed), failed
    assert err["e_V"] < 0.1, err


def test_iterated_step_that_cannot_converge_is_reported_not_hidden():
    M = cp.mass_for_ratio(CASE1, 0.1)
    run = cp.coupled_drop(CASE1, M, T / 100, 1.0 * T, "iterated", z0=Z0, n_modes=8,
                          tol=1e-30)
    assert run.diverged and "CouplingError" in run.reason and "cone steps" in run.reason, \
        run.reason


def test_iterated_step_restores_before_every_trial_but_the_first():
    """A restore costs about a step (bench/fmu_state_instructions.py): the first trial runs
    from where both sides were saved, every later one from the restored state, and each
    starts from the saved state (stand-ins that record it: a cone whose momentum is linear in
    the end speed, a body of mass M, so the root is known: W = (V0 + g h + k V0 / M) /
    (1 + k / M))."""

    class Side:
        def __init__(self):
            self.out, self.at, self.restores = {"P_fe": 0.0}, "saved", 0

        def get_state(self):
            return self.at

        def set_state(self, state):
            self.at, self.restores = state, self.restores + 1

        def step(self, t0, t1, V0, V_end):
            assert self.at == "saved", "a trial that does not start from the saved state"
            self.out, self.at = {"P_fe": 40.0 * (V_end - V0)}, "stepped"
            return self.out

    class Body(Side):
        V = 6.0

        def step(self, t0, h, F):
            assert self.at == "saved", "a trial that does not start from the saved state"
            self.V, self.at = 6.0 + (9.81 - F / 25.0) * h, "stepped"

    side, body, h = Side(), Body(), 1e-3
    n, _ = cp.iterated_step(side, body, 0.0, h, 6.1, -1.0, 1e-12)
    assert n >= 3 and side.restores == body.restores == n - 1
    k = 40.0                              # dP_fe/dW [kg]
    assert body.V == pytest.approx((6.0 + 9.81 * h + k * 6.0 / 25.0) / (1 + k / 25.0), rel=1e-12)
