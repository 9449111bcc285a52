"""A rigid body falling under gravity and pushed up by a force: the body of a partitioned
(co-simulated) drop test, the other half of model.FreeDrop's body equation (M14).

    (M + m_a) dV/dt = M g - F_rest,     dz/dt = V,

V the downward speed [m/s], z the depth of the cone's vertex [m], M the body's mass (frame
and shell), F_rest = F - m_a acc the hydrodynamic force less its added-mass part (acc the
acceleration the cone was driven with) and m_a the added mass, both from the cone.
Unconnected (m_a = 0, F_rest = F) it is Newton's law M dV/dt = M g - F, the plain explicit
exchange whose added-mass instability docs/coupling.md studies; with m_a it is the
added-mass-corrected exchange: the part of the force proportional to the body's own
acceleration is moved to the left-hand side, where the staggered exchange cannot lag it.

A communication step [t, t + dt] sees the inputs of its start only (a co-simulation master
exchanges once per step). `extrapolate` says how they continue over the step: 0 held, 1
linearly with the slope of the last two steps' values. The equation is then integrated
over the step by Gauss-Legendre quadrature (exact for held inputs; for linear ones of an
error far below the exchange's own).

SI units throughout: the body has no scales of its own, and the FMU's interface is SI.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.checks import check_finite_positive, check_real

__all__ = ["RigidBody"]

_GX, _GW = np.polynomial.legendre.leggauss(4)
_GX, _GW = 0.5 * (_GX + 1.0), 0.5 * _GW          # on [0, 1]


def _finite(name: float, value, allowed: str) -> float:
    v = check_real(name, value, allowed)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite ({allowed}), got {value!r}")
    return v


class RigidBody:
    """The body of a coupled drop: mass [kg], g [m/s2] (>= 0), V0 the downward speed at t = 0
    [m/s], z0 the vertex's depth at t = 0 [m] (negative: above the water). Attributes V, z,
    acc (dV/dt at the start of the step to come, from the inputs last given) and t."""

    # An extrapolated m_added is clipped at this floor (a linear extrapolation may cross 0;
    # the water's added mass is not negative). An interface mass (M41) is negative (the
    # paper's cases throughout): where the inputs were, the floor is the lowest mass that
    # keeps M + m positive, M_FLOOR_FRACTION of M.
    m_added_floor = 0.0
    M_FLOOR_FRACTION = 1e-3

    def __init__(self, mass: float, g: float = 9.81, V0: float = 0.0, z0: float = 0.0,
                 extrapolate: int = 0):
        self.mass = check_finite_positive("mass", mass, "kg")
        self.g = _finite("g", g, ">= 0 m/s2")
        if self.g < 0.0:
            raise ValueError(f"g must be >= 0 m/s2, got {g!r}")
        self.V0 = _finite("V0", V0, "a speed in m/s, downward positive")
        self.z0 = _finite("z0", z0, "a depth in m, negative above the water")
        if extrapolate not in (0, 1):
            raise ValueError(f"extrapolate must be 0 (held inputs) or 1 (linear), "
                             f"got {extrapolate!r}")
        self.extrapolate = int(extrapolate)
        self.reset()

    def reset(self) -> None:
        self.t, self.V, self.z = 0.0, self.V0, self.z0
        self.acc = self.g
        self._last = None                    # (t, F_rest, m_a) of the last step's start

    def _inputs(self, F, m_added, F_rest):
        F = _finite("F", F, "a force in N, upward positive")
        m = _finite("m_added", m_added, "> -mass kg")
        if not self.mass + m > 0.0:
            raise ValueError(f"m_added must be > -mass = {-self.mass!r} kg (the body's mass "
                             f"plus the mass it feels stays positive), got {m_added!r}")
        Fr = F if F_rest is None else _finite("F_rest", F_rest, "a force in N")
        return Fr, m

    def step(self, t: float, dt: float, F: float, m_added: float = 0.0,
             F_rest: float | None = None) -> None:
        """Advance from t (which must be self.t) to t + dt with the inputs at t."""
        t = _finite("t", t, "the time in s")
        dt = _finite("dt", dt, "> 0 s")
        if dt <= 0.0:
            raise ValueError(f"dt must be > 0 s, got {dt!r}")
        if abs(t - self.t) > 1e-9 * max(1.0, abs(t)):
            raise ValueError(f"the step starts at t = {t!r} s, the body is at {self.t!r} s")
        Fr, m = self._inputs(F, m_added, F_rest)
        dFr = dm = 0.0
        if self.extrapolate == 1 and self._last is not None:
            t1, Fr1, m1 = self._last
            dFr, dm = (Fr - Fr1) / (t - t1), (m - m1) / (t - t1)
        s = _GX * dt
        floor = self.m_added_floor
        if m < 0.0 or (self._last is not None and self._last[2] < 0.0):
            floor = (self.M_FLOOR_FRACTION - 1.0) * self.mass
        m_s = np.maximum(m + dm * s, floor)
        acc_s = (self.mass * self.g - (Fr + dFr * s)) / (self.mass + m_s)
        dV = dt * float(_GW @ acc_s)
        dz = self.V * dt + dt * float(_GW @ ((dt - s) * acc_s))
        self._last = (t, Fr, m)
        self.t, self.V, self.z = t + dt, self.V + dV, self.z + dz
        m_end = max(m + dm * dt, floor)
        self.acc = (self.mass * self.g - (Fr + dFr * dt)) / (self.mass + m_end)

    def get_state(self) -> dict:
        """The body's state as plain data (floats, None): set_state restores it."""
        return {"t": self.t, "V": self.V, "z": self.z, "acc": self.acc,
                "last": None if self._last is None else list(self._last)}

    def set_state(self, state: dict) -> None:
        if not isinstance(state, dict) or set(state) != {"t", "V", "z", "acc", "last"}:
            raise ValueError("body state: a dict with the fields t, V, z, acc, last")
        vals = {k: _finite(f"body state {k}", state[k], "finite") for k in ("t", "V", "z",
                                                                              "acc")}
        last = state["last"]
        if last is not None:
            if not (isinstance(last, (list, tuple)) and len(last) == 3):
                raise ValueError("body state: last must be [t, F_rest, m_added] or None")
            last = tuple(_finite("body state last", x, "finite") for x in last)
        self.t, self.V, self.z, self.acc = vals["t"], vals["V"], vals["z"], vals["acc"]
        self._last = last
