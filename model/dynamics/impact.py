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

With motion (motion.py, docs/physics.md "Entry motion") the speed v replaces 1: (3.20)
gives the depth z = pi a / 4 + b . Q(a) (M8) and the numerator of (3.37) is v - Q.b' (M9).
The unknown is then the modal momentum in the inertial frame p = q - v P, P_n = int_0^1
psi_n r dr (M20), with dp/dt = -K b / alpha - gs P (no acceleration in it: a jump of v, an
input held over a communication step, leaves p continuous; gs the frame's acceleration at
contact, with which the shell is in equilibrium then: motion.BoundMotion), and time is an
unknown too
(dt/da = 1/a'). The velocities follow from the momenta (M21), e = P - gamma f(a):
    prescribed speed: db/dt = M^-1 (p + v(t) e);
    free drop: with u = M^-1 e, m_eff = mu + m_a - (2 pi/gamma) e.u (m_a = 4 a^3/3) and the
    body's momentum with the water's Pi = mu (v_c + G (t - t_c)) (M19),
        v = (Pi + (2 pi/gamma) e.M^-1 p) / m_eff,   db/dt = M^-1 p + u v,
which is one solve with the SPD bordered matrix [(2 pi/gamma) M, -(2 pi/gamma) e;
-(2 pi/gamma) e^T, mu + m_a] (the kinetic energy's Hessian), not an iteration. The
accelerations, for the loads only: r_b = -K b/alpha + gamma a' (2 a^2/pi) Q (v - Q.b') - gs P,
free drop v' = (mu G - 2 pi a B + (2 pi/gamma) u.r_b) / m_eff, and b'' = M^-1 r_b + u v'
(M16) (v' given for a prescribed speed). At constant speed the paper's equations in (b, q)
run, operation for operation as before.

`ImpactSystem` is the System the integrators step (model/integrate/base.py states the
protocol): every evaluation is batched over K points (a_k, y_k); one point is a batch of one.
y = (b, q) at constant speed, (b, p, t) with motion.
"""

from __future__ import annotations

import math

import numpy as np

from . import loads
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
                 "t", "bddot", "K_alpha_b", "z", "v", "vdot", "u", "m_eff", "e")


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

    def __init__(self, tables, alpha: float, gamma: float, delta: float, motion=None):
        self.tables = tables
        self.hydro = tables.hydro
        self.N = tables.n_modes
        self.alpha, self.gamma, self.delta = alpha, gamma, delta
        self.K_alpha = np.ascontiguousarray(tables.K(delta) / alpha)
        self.eye = np.eye(self.N)
        self._cache = {}
        self.motion = motion if motion is not None and motion.varies else None
        self.t0 = 0.0 if motion is None else motion.t_contact     # first contact
        self.extra = 0 if self.motion is None else 1              # the time unknown
        self.size = 2 * self.N + self.extra
        self.P = loads.psi_moments(tables.modes, np.array([1.0]))[0]        # int psi r dr

    @property
    def blocks(self):
        """The slices of y with one error scale each: b, q, then one per extra unknown."""
        N = self.N
        return [slice(0, N), slice(N, 2 * N)] + [slice(2 * N + i, 2 * N + i + 1)
                                                 for i in range(self.extra)]

    def initial_state(self, t_contact: float = 0.0, v_contact: float = 1.0):
        """y at first contact: the shell at rest relative to the body, no flow (q = 0, so
        p = -v_c P (M25))."""
        y = np.zeros(self.size)
        if self.motion is not None:
            y[self.N:2 * self.N] = -v_contact * self.P
            y[-1] = t_contact
        return y

    # ---------------------------------------------------------------- tables
    def tables_at(self, a):
        """Q, Q', S, f and M^-1 at the abscissae a (K,), remembered for the last few sets of
        abscissae: a Radau step keeps its stage points through all its Newton iterations,
        and a step's end point is looked up again by the next step and the solver."""
        a = np.ascontiguousarray(a, dtype=float)
        key = a.tobytes()
        hit = self._cache.get(key)
        if hit is None and len(a) > 1 and np.all(a == a[0]):
            # one abscissa many times (a finite-difference Jacobian): look it up once
            one = self.tables_at(a[:1])
            hit = tuple(np.broadcast_to(x, (len(a),) + x.shape[1:]) for x in one)
        elif hit is None:
            Q, dQ, S, f = self.hydro.at(a)
            hit = (Q, dQ, S, f, np.linalg.inv(self.eye + self.gamma * S))
            if len(self._cache) >= 4:
                self._cache.pop(next(iter(self._cache)))
            self._cache[key] = hit
        return hit

    # ------------------------------------------------------------- the system
    def kinematics(self, a, Y, accel: bool = False) -> Kinematics:
        """(3.19), (3.20), (3.37) at the K points (a_k, Y_k) (a (K,), Y (K, n)), and b''
        (3.35) with `accel`; with motion (M8), (M9), (M21) and the accelerations (M16).
        Nothing is checked: holds(k.num, k.den) says where (3.37) is valid."""
        N, g = self.N, self.gamma
        a = np.asarray(a, dtype=float)
        Q, dQ, S, f, Minv = self.tables_at(a)
        k = Kinematics()
        k.a, k.b, k.Q, k.dQ, k.S, k.f, k.Minv = a, Y[:, :N], Q, dQ, S, f, Minv
        m = self.motion
        if m is None:
            k.q, k.v, k.vdot = Y[:, N:], 1.0, 0.0
            k.bdot = _matvec(Minv, k.q - g * f)                              # (3.19)
        else:
            self._velocities(k, Y[:, N:2 * N], Y[:, 2 * N])
        k.num, k.den = contact_speed(k.b, k.bdot, Q, dQ, k.v)                # (3.37), (M9)
        k.adot = k.num / k.den
        k.z = wagner_time(a, k.b, Q)                                         # (3.20), (M8)
        k.t = k.z + self.t0 if m is None else Y[:, 2 * N]
        k.bddot = k.K_alpha_b = None
        if accel:
            if m is None:                     # e, u for the interface mass (M41)
                k.e = self.P - g * f
                k.u = _matvec(Minv, k.e)
            k.K_alpha_b = _matvec(self.K_alpha, k.b)
            r_b = -k.K_alpha_b + (g * k.adot * k.num * (2.0 * a**2 / math.pi))[:, None] * Q
            if m is not None:
                r_b = r_b - m.gs * self.P                     # the load at contact (M20)
            k.bddot = _matvec(Minv, r_b)                                      # (3.35)
            if m is not None:
                if m.kind == "free":                                          # (M16)
                    B = loads.singular_coefficient(a, k.adot, k.num)
                    k.vdot = (m.mu * m.G - 2 * math.pi * a * B
                              + (2 * math.pi / g) * (k.u * r_b).sum(axis=1)) / k.m_eff
                k.bddot = k.bddot + k.u * k.vdot[:, None]
        return k

    def _velocities(self, k, p, t):
        """b' and v from the momenta (M21), and u = M^-1 e, m_eff, at the K points."""
        m, g = self.motion, self.gamma
        k.e = self.P - g * k.f                                               # (M13)
        k.u = _matvec(k.Minv, k.e)
        x1 = _matvec(k.Minv, p)
        if m.kind == "free":
            k.m_eff = m.mu + loads.added_mass(k.a) - (2 * math.pi / g) * (k.e * k.u).sum(axis=1)
            Pi = m.mu * (m.v_contact + m.G * (t - m.t_contact))              # (M19)
            k.v = (Pi + (2 * math.pi / g) * (k.e * x1).sum(axis=1)) / k.m_eff
        else:
            k.v, k.vdot = m.speed(t)[:2]
        k.bdot = x1 + k.u * k.v[:, None]

    def rhs(self, a, Y) -> np.ndarray:
        """dy/da = (dy/dt) / a' at K points, shape (K, n). A row where a' <= 0 or is not
        finite is NaN: adaptive steppers then reject the step and shrink it; whether the
        Wagner condition really fails is judged on accepted states only (the solver)."""
        k = self.kinematics(a, Y)
        out = self._slope(k)
        out[~((k.num > 0.0) & np.isfinite(k.num * k.den))] = np.nan
        return out

    def _slope(self, k) -> np.ndarray:
        if self.motion is None:
            return np.concatenate([k.bdot, -_matvec(self.K_alpha, k.b)], axis=1) / \
                k.adot[:, None]
        return np.concatenate([k.bdot, -_matvec(self.K_alpha, k.b) - self.motion.gs * self.P,
                               np.ones((len(k.a), 1))], axis=1) / k.adot[:, None]   # (M22)

    def point(self, a: float, y) -> Point:
        """The state at one point (a, y): a step's end (see Point)."""
        y = np.asarray(y, dtype=float)
        k = self.kinematics(np.array([a], dtype=float), y[None])
        if self.motion is None:
            slope = np.concatenate([k.bdot[0], -(self.K_alpha @ k.b[0])]) / k.adot[0]
        else:
            slope = self._slope(k)[0]
        return Point(a, np.array(y, dtype=float), float(k.t[0]), float(k.num[0]),
                     float(k.den[0]), slope, None)

    def jacobian_parts(self, a: float, y):
        """d(dy/da)/dy as J = L / a' - u g^T with L = [[0, M0^-1], [-K/alpha, 0]]: returns
        (a', M0, u, g), M0 = M(a), u = (dy/dt) / a'^2 and g = grad a'. The compiled Radau
        kernel solves with s I - J through the N x N matrix s^2 a'^2 M0 + K/alpha.
        With motion (M23), L = [[0, G, w], [-K/alpha, 0, 0], [0, 0, 0]] with the column w
        of the time unknown: returns (a', G^-1, u, g, w); G = M^-1 for a prescribed speed and
        M^-1 + (2 pi/gamma) u u^T / m_eff for a free drop (G^-1 = M_free, a rank-one
        downdate of M)."""
        k = self.kinematics(np.array([a], dtype=float), np.asarray(y, dtype=float)[None])
        Minv, num, den, adot = k.Minv[0], float(k.num[0]), float(k.den[0]), float(k.adot[0])
        if self.motion is None:
            F = np.concatenate([k.bdot[0], -(self.K_alpha @ k.b[0])])
            g = np.concatenate([-(num / den**2) * k.dQ[0], -(Minv @ k.Q[0]) / den])
            return adot, self.eye + self.gamma * k.S[0], F / adot**2, g
        m, gam, Q, u = self.motion, self.gamma, k.Q[0], k.u[0]
        F = np.concatenate([k.bdot[0], -(self.K_alpha @ k.b[0]) - m.gs * self.P, [1.0]])
        MinvQ = Minv @ Q
        if m.kind == "free":
            G = Minv + (2 * math.pi / gam) * np.outer(u, u) / k.m_eff[0]
            dv_dt = m.mu * m.G / k.m_eff[0]
            dv_dp = (2 * math.pi / gam) * u / k.m_eff[0]
        else:
            G = Minv
            dv_dt = float(np.ravel(m.speed(np.array([k.t[0]]))[1])[0])
            dv_dp = np.zeros(self.N)
        w = u * dv_dt                                                          # db'/dt
        dnum_dp = dv_dp * (1.0 - Q @ u) - MinvQ
        dnum_dt = dv_dt * (1.0 - Q @ u)
        g = np.concatenate([-(num / den**2) * k.dQ[0], dnum_dp / den, [dnum_dt / den]])
        return adot, np.linalg.inv(G), F / adot**2, g, w

    def jacobian(self, a: float, y) -> np.ndarray:
        """d(dy/da)/dy as a dense matrix, from `jacobian_parts`."""
        N, parts = self.N, self.jacobian_parts(a, y)
        adot, M0, u, g = parts[:4]
        J = np.zeros((self.size, self.size))
        if self.motion is None:
            J[:N, N:] = self.tables_at(np.array([a], dtype=float))[4][0] / adot
        else:
            J[:N, N:2 * N] = np.linalg.inv(M0) / adot
        J[N:2 * N, :N] = -self.K_alpha / adot
        if self.motion is not None:
            J[:N, 2 * N] = parts[4] / adot
        J -= np.outer(u, g)
        return J

    def time(self, a, Y):
        """t at the points (a, Y): the Wagner condition (3.20) at constant speed, the time
        unknown otherwise."""
        if self.motion is not None:
            return Y[:, -1]
        return wagner_time(a, Y[:, :self.N], self.hydro.Q(a)) + self.t0

    def typical_scales(self):
        """Estimates of the largest |b| and |q| of the run, from the quasi-static response
        (one linear solve per sample of a), and 1 for v and t: the absolute floors of the
        error scale, so that early steps, where b is still tiny, are not held to a tolerance
        relative to it."""
        a = np.linspace(0.2, 1.0, 5)
        b = loads.quasi_static_b(self.tables, self.alpha, self.gamma, self.delta, a)
        f = self.hydro.at(a)[3]
        return (float(np.abs(b).max()), float(self.gamma * np.abs(f).max())) + \
            (1.0,) * self.extra

    def compiled_inputs(self):
        """What the compiled kernel evaluates this system from (model/integrate/kernel.py):
        the hydrodynamic tables, K / alpha, gamma and the motion, None at constant speed, else
        a dict: kind ("free" or "prescribed"), P = int psi r dr and the BoundMotion itself
        ("bound": its gs, known for an input only at contact); for a free drop mu, G,
        v_contact and t_contact of (M19); for a prescribed speed its pieces (motion.Pieces,
        the object itself: it may grow as the run asks for later times)."""
        m = self.motion
        if m is None:
            return self.hydro, self.K_alpha, self.gamma, None
        motion = {"kind": m.kind, "P": self.P, "bound": m}
        if m.kind == "free":
            motion.update(mu=m.mu, G=m.G, v_contact=m.v_contact, t_contact=m.t_contact)
        else:
            motion["pieces"] = m.pieces
        return self.hydro, self.K_alpha, self.gamma, motion

    def checked(self, point: Point) -> Point:
        """The point if (3.37) holds there; WagnerBreakdown naming the failed term if not."""
        if not holds(point.num, point.den):
            raise breakdown(point.a, point.t, point.num, point.den)
        return point
