"""The impact stage (§3.1): system (3.19) with the Wagner condition (3.20), (3.37), written
with the wetted radius a as the independent variable, as the paper integrates it (§4.2).

State y = (b, q) in the paper's scales. With M(a) = I + gamma S(a) and K = D + delta T:
    db/dt = M^-1 (q - gamma f(a)),        dq/dt = -K b / alpha,                  (3.19)
    da/dt = (1 - Q(a).db/dt) / (pi/4 + Q'(a).b),                                 (3.37)
and dy/da = (dy/dt) / (da/dt). Time is not integrated: (3.20) gives it exactly,
    t(a) = pi a / 4 + b . Q(a),
so the Wagner condition holds to rounding at every step. The second derivative b'' (3.35)
    M b'' = -K b / alpha + gamma a' (2 a^2 / pi) Q (1 - Q.b')
feeds the pressure and the force (loads.py).

`ImpactSystem` is the System the integrators step (model/integrate/base.py states the
protocol): every evaluation is batched over K points (a_k, y_k); one point is a batch of one.
"""

from __future__ import annotations

import math

import numpy as np

from .loads import quasi_static_b
from .wagner import breakdown, contact_speed, holds, wagner_time

__all__ = ["ImpactSystem", "Kinematics", "Point"]


def _matvec(A, x):
    """A_k @ x_k for each k (A (K, n, n) or (n, n), x (K, n)): one product per point, so a
    point's values do not depend on the others evaluated with it."""
    return np.matmul(A, x[..., None])[..., 0]


class Kinematics:
    """The impact stage at K points (a_k, y_k), every field with a leading axis K: what the
    right-hand side, the Jacobian, the Wagner check and the loads need."""
    __slots__ = ("a", "b", "q", "bdot", "Q", "dQ", "S", "f", "Minv", "num", "den", "adot",
                 "t", "bddot", "K_alpha_b")


class Point:
    """The state at one point (a, y) of the impact stage, as a step's end: the time (3.20),
    the two terms of (3.37), the slope dy/da and the Jacobian in parts (`jacobian_parts`).
    Made by ImpactSystem.point, or by a compiled backend from the same formulas."""
    __slots__ = ("a", "y", "t", "num", "den", "slope", "parts")

    def __init__(self, a, y, t, num, den, slope, parts):
        self.a, self.y, self.t, self.num, self.den = a, y, t, num, den
        self.slope, self.parts = slope, parts


class ImpactSystem:
    """Right-hand side, Jacobian and derived quantities of the impact stage in the variable a."""

    def __init__(self, tables, alpha: float, gamma: float, delta: float):
        self.tables = tables
        self.hydro = tables.hydro
        self.N = tables.n_modes
        self.size = 2 * self.N
        self.alpha, self.gamma, self.delta = alpha, gamma, delta
        self.K_alpha = np.ascontiguousarray(tables.K(delta) / alpha)
        self.eye = np.eye(self.N)
        self._cache = {}

    # ---------------------------------------------------------------- tables
    def tables_at(self, a):
        """Q, Q', S, f and M^-1 at the abscissae a (K,), remembered for the last few sets of
        abscissae: a Radau step keeps its stage points through all its Newton iterations,
        and a step's end point is looked up again by the next step and the solver."""
        a = np.ascontiguousarray(a, dtype=float)
        key = a.tobytes()
        hit = self._cache.get(key)
        if hit is None:
            Q, dQ, S, f = self.hydro.at(a)
            hit = (Q, dQ, S, f, np.linalg.inv(self.eye + self.gamma * S))
            if len(self._cache) >= 4:
                self._cache.pop(next(iter(self._cache)))
            self._cache[key] = hit
        return hit

    # ------------------------------------------------------------- the system
    def kinematics(self, a, Y, accel: bool = False) -> Kinematics:
        """(3.19), (3.20), (3.37) at the K points (a_k, Y_k) (a (K,), Y (K, 2N)), and b''
        (3.35) with `accel`. Nothing is checked: holds(k.num, k.den) says where (3.37) is
        valid."""
        N, g = self.N, self.gamma
        a = np.asarray(a, dtype=float)
        Q, dQ, S, f, Minv = self.tables_at(a)
        k = Kinematics()
        k.a, k.b, k.q, k.Q, k.dQ, k.S, k.f, k.Minv = a, Y[:, :N], Y[:, N:], Q, dQ, S, f, Minv
        k.bdot = _matvec(Minv, k.q - g * f)                                   # (3.19)
        k.num, k.den = contact_speed(k.b, k.bdot, Q, dQ)                      # (3.37)
        k.adot = k.num / k.den
        k.t = wagner_time(a, k.b, Q)                                          # (3.20)
        k.bddot = k.K_alpha_b = None
        if accel:
            k.K_alpha_b = _matvec(self.K_alpha, k.b)
            force = -k.K_alpha_b + (g * k.adot * k.num * (2.0 * a**2 / math.pi))[:, None] * Q
            k.bddot = _matvec(Minv, force)                                    # (3.35)
        return k

    def rhs(self, a, Y) -> np.ndarray:
        """dy/da = (dy/dt) / a' at K points, shape (K, 2N). A row where a' <= 0 or is not
        finite is NaN: adaptive steppers then reject the step and shrink it; whether the
        Wagner condition really fails is judged on accepted states only (the solver)."""
        k = self.kinematics(a, Y)
        out = np.concatenate([k.bdot, -_matvec(self.K_alpha, k.b)], axis=1) / k.adot[:, None]
        out[~((k.num > 0.0) & np.isfinite(k.num * k.den))] = np.nan
        return out

    def point(self, a: float, y) -> Point:
        """The state at one point (a, y): a step's end (see Point)."""
        k = self.kinematics(np.array([a], dtype=float), np.asarray(y, dtype=float)[None])
        slope = np.concatenate([k.bdot[0], -(self.K_alpha @ k.b[0])]) / k.adot[0]
        return Point(a, np.array(y, dtype=float), float(k.t[0]), float(k.num[0]),
                     float(k.den[0]), slope, None)

    def jacobian_parts(self, a: float, y):
        """d(dy/da)/dy as J = L / a' - u g^T with L = [[0, M0^-1], [-K/alpha, 0]]: returns
        (a', M0, u, g), M0 = M(a), u = (dy/dt) / a'^2 and g = grad a'. The compiled Radau
        kernel solves with s I - J through the N x N matrix s^2 a'^2 M0 + K/alpha."""
        k = self.kinematics(np.array([a], dtype=float), np.asarray(y, dtype=float)[None])
        Minv, num, den, adot = k.Minv[0], float(k.num[0]), float(k.den[0]), float(k.adot[0])
        F = np.concatenate([k.bdot[0], -(self.K_alpha @ k.b[0])])
        g = np.concatenate([-(num / den**2) * k.dQ[0], -(Minv @ k.Q[0]) / den])
        return adot, self.eye + self.gamma * k.S[0], F / adot**2, g

    def jacobian(self, a: float, y) -> np.ndarray:
        """d(dy/da)/dy as a dense 2N x 2N matrix, from `jacobian_parts`."""
        N = self.N
        adot, M0, u, g = self.jacobian_parts(a, y)
        J = np.zeros((2 * N, 2 * N))
        J[:N, N:] = self.tables_at(np.array([a], dtype=float))[4][0] / adot
        J[N:, :N] = -self.K_alpha / adot
        J -= np.outer(u, g)
        return J

    def time(self, a, b):
        """t(a) from the Wagner condition (3.20), a (K,) and b (K, N)."""
        return wagner_time(a, b, self.hydro.Q(a))

    def typical_scales(self):
        """Estimates of the largest |b| and |q| of the run, from the quasi-static response
        (one linear solve per sample of a): the absolute floor of the error scale, so that
        early steps, where b is still tiny, are not held to a tolerance relative to it."""
        a = np.linspace(0.2, 1.0, 5)
        b = quasi_static_b(self.tables, self.alpha, self.gamma, self.delta, a)
        f = self.hydro.at(a)[3]
        return float(np.abs(b).max()), float(self.gamma * np.abs(f).max())

    def compiled_inputs(self):
        """What the compiled kernel evaluates this system from (model/integrate/kernel.py):
        the hydrodynamic tables, K / alpha and gamma."""
        return self.hydro, self.K_alpha, self.gamma

    def checked(self, point: Point) -> Point:
        """The point if (3.37) holds there; WagnerBreakdown naming the failed term if not."""
        if not holds(point.num, point.den):
            raise breakdown(point.a, point.t, point.num, point.den)
        return point
