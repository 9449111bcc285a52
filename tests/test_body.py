"""model.dynamics.body.RigidBody: the body of a coupled drop against closed forms."""

from __future__ import annotations

import math

import pytest

from model.dynamics.body import RigidBody


def test_free_fall_and_constant_force_are_exact():
    b = RigidBody(mass=5.0, g=9.81, V0=8.0, z0=-0.01)
    for k in range(10):
        b.step(k * 1e-3, 1e-3, F=0.0)
    assert b.V == pytest.approx(8.0 + 9.81e-2, rel=1e-14)
    assert b.z == pytest.approx(-0.01 + 8.0e-2 + 0.5 * 9.81e-4, rel=1e-12)
    # (M + m) V' = M g - F_rest with constant inputs: uniform acceleration
    b = RigidBody(mass=5.0, g=9.81, V0=8.0)
    b.step(0.0, 0.02, F=100.0, m_added=3.0, F_rest=40.0)
    acc = (5.0 * 9.81 - 40.0) / 8.0
    assert b.V == pytest.approx(8.0 + acc * 0.02, rel=1e-14)
    assert b.z == pytest.approx(8.0 * 0.02 + 0.5 * acc * 0.02**2, rel=1e-12)


def test_linear_extrapolation_integrates_a_linear_force_to_quadrature_accuracy():
    # F_rest(t) = k t, m_a = 0: V(t) = V0 + g t - k t^2 / (2 M); from the second step on,
    # the extrapolated input equals the true one and the step is exact
    k, M, dt = 300.0, 2.0, 1e-3
    b = RigidBody(mass=M, g=9.81, V0=1.0, extrapolate=1)
    for i in range(50):
        b.step(i * dt, dt, F=k * i * dt)
    t = 50 * dt
    held_error = k * dt * dt / (2 * M)                 # the first, held, step's lag
    assert b.V == pytest.approx(1.0 + 9.81 * t - k * t * t / (2 * M) + held_error, rel=1e-12)


def test_bad_inputs_name_the_parameter():
    with pytest.raises(ValueError, match="mass"):
        RigidBody(mass=-1.0)
    with pytest.raises(ValueError, match="g must"):
        RigidBody(mass=1.0, g=-9.81)
    with pytest.raises(ValueError, match="extrapolate"):
        RigidBody(mass=1.0, extrapolate=2)
    b = RigidBody(mass=1.0)
    with pytest.raises(ValueError, match="F"):
        b.step(0.0, 1e-3, F=math.nan)
    with pytest.raises(ValueError, match="m_added must be > -mass"):
        b.step(0.0, 1e-3, F=0.0, m_added=-1.0)          # M + m_added = 0
    with pytest.raises(ValueError, match="starts at"):
        b.step(1.0, 1e-3, F=0.0)


def test_state_round_trip():
    b = RigidBody(mass=5.0, V0=3.0, extrapolate=1)
    b.step(0.0, 1e-3, F=10.0, m_added=1.0, F_rest=5.0)
    s = b.get_state()
    b.step(1e-3, 1e-3, F=20.0, m_added=2.0, F_rest=8.0)
    after = (b.V, b.z)
    b.set_state(s)
    b.step(1e-3, 1e-3, F=20.0, m_added=2.0, F_rest=8.0)
    assert (b.V, b.z) == after
    with pytest.raises(ValueError, match="body state"):
        b.set_state({"t": 0.0})


def test_a_negative_interface_mass_integrates_the_same_equation():
    """m_added < 0 (an interface mass, docs/physics.md M41) while M + m_added > 0: held
    inputs give the uniform acceleration (M g - F_rest) / (M + m_added), closed form."""
    M, m, Fr, g, dt = 2.0, -1.5, 3.0, 9.81, 1e-3
    b = RigidBody(mass=M, g=g, V0=1.0, z0=0.0)
    acc = (M * g - Fr) / (M + m)
    for k in range(3):
        b.step(k * dt, dt, F=0.0, m_added=m, F_rest=Fr)
    t = 3 * dt
    assert b.V == pytest.approx(1.0 + acc * t, rel=1e-13)
    assert b.z == pytest.approx(t + 0.5 * acc * t * t, rel=1e-13)
    assert b.acc == pytest.approx(acc, rel=1e-13)
