"""The impact stage (§3.1): system (3.19) with the Wagner condition (3.20), (3.37), written
with the wetted radius a as the independent variable, as the paper integrates it (§4.2).

State y = (b, q) in the paper's scales. With M(a) = I + gamma S(a) and K = D + delta T:
    db/dt = M^-1 (q - gamma f(a)),        dq/dt = -K b / alpha,                  (3.19)
    da/dt = (1 - Q(a).db/dt) / (pi/4 + Q'(a).b),                                 (3.37)
and dy/da = (dy/dt) / (da/dt). Time is not integrated: (3.20) gives it exactly,
    t(a) = pi a / 4 + b . Q(a),
so the Wagner condition holds to rounding at every step. The second derivative b'' (3.35)
    M b'' = -K b / alpha + gamma a' (2 a^2 / pi) Q (1 - Q.b')
feeds the pressure and the force.

Both terms of (3.37) must stay positive while a < 1: a vanishing denominator means a'(t) -> oo,
a negative numerator a receding contact line; either way the Wagner model has broken down
(NOTES, "The Wagner condition can fail") and `WagnerBreakdown` is raised.
"""

from __future__ import annotations

import math

import numpy as np

from . import kernel
from .tables import Tables

__all__ = ["ImpactSystem", "WagnerBreakdown", "Kinematics"]


class WagnerBreakdown(ArithmeticError):
    """The Wagner condition (3.37) failed during the impact stage."""

    def __init__(self, message: str, a: float, t: float | None = None):
        super().__init__(message)
        self.a = a
        self.t = t


class Kinematics:
    """Everything the loads need at one instant of the impact stage (dimensionless)."""
    __slots__ = ("a", "t", "y", "b", "q", "bdot", "bddot", "adot", "Q", "dQ", "S", "f", "num",
                 "den", "K_alpha_b", "compiled")


class ImpactSystem:
    """Right-hand side, Jacobian and derived quantities of the impact stage in the variable a."""

    def __init__(self, tables: Tables, alpha: float, gamma: float, delta: float):
        self.tables = tables
        self.hydro = tables.hydro
        self.N = tables.n_modes
        self.alpha, self.gamma, self.delta = alpha, gamma, delta
        self.K = tables.K(delta)
        self.K_alpha = self.K / alpha
        self.eye = np.eye(self.N)
        self.nfev = 0
        self.njev = 0
        self._stage_key = None
        self._kernel_stage_key = self._kernel_hydro = self._kernel_end = None
        self._at_cache = {}
        self._last_kin = None

    # ---------------------------------------------------------------- core
    def kinematics(self, a: float, y: np.ndarray, check: bool = True) -> Kinematics:
        """The state at (a, y); with `check`, both terms of (3.37) must be positive.

        The last result is remembered: a step's end point is evaluated by the stepper (its
        slope for the next step) and then checked by the solver, at the same (a, y)."""
        last = self._last_kin
        if last is not None and last.a == a and np.array_equal(last.y, y):
            if check and not (last.num > 0.0 and last.den > 0.0
                              and math.isfinite(last.num * last.den)):
                self._breakdown(a, last.b, last.Q, last.num, last.den)
            return last
        N, g = self.N, self.gamma
        Q, dQ, S, f = self._at(a)
        b, q = y[:N], y[N:]
        end = self._kernel_end
        if end is not None and end[0] == a:
            # the end point of the last Radau step: its tables and Cholesky factor are there
            compiled = kernel.end_point(end[1], self._kernel_hydro, g, y)
            bdot = compiled[:N]
            num, den = float(compiled[2 * N]), float(compiled[2 * N + 1])
        else:
            bdot = np.linalg.solve(self.eye + g * S, q - g * f)
            compiled = None
            num = 1.0 - Q @ bdot
            den = 0.25 * math.pi + dQ @ b
        if check and not (num > 0.0 and den > 0.0 and math.isfinite(num * den)):
            self._breakdown(a, b, Q, num, den)
        k = Kinematics()
        k.a, k.b, k.q, k.bdot, k.Q, k.dQ, k.S, k.f = a, b, q, bdot, Q, dQ, S, f
        k.num, k.den = num, den
        k.adot = num / den
        k.t = 0.25 * math.pi * a + b @ Q
        k.bddot = None
        k.compiled = compiled        # the kernel's end-point values (kernel.end_point)
        k.y = np.array(y, dtype=float)           # a copy: callers may change y in place
        self._last_kin = k
        return k

    def kinematics_many(self, a: np.ndarray, Y: np.ndarray) -> Kinematics:
        """`kinematics` then `with_acceleration` at K points (a_k, y_k) at once, every field
        an array with a leading axis K (t and S left out, K b / alpha added).

        For output sampling: one table look-up and two batched solves with M = I + gamma S
        for all the output times instead of K of each. No check of (3.37): the points lie
        inside accepted steps, whose ends the solver has checked."""
        N, g = self.N, self.gamma
        a = np.asarray(a, dtype=float)
        Q, dQ, S, f = self.hydro.at_many(a)
        M = self.eye + g * S
        b, q = Y[:, :N], Y[:, N:]
        bdot = np.linalg.solve(M, (q - g * f)[..., None])[..., 0]
        num = 1.0 - (Q * bdot).sum(axis=1)
        den = 0.25 * math.pi + (dQ * b).sum(axis=1)
        k = Kinematics()
        k.a, k.b, k.q, k.bdot, k.Q, k.dQ, k.f = a, b, q, bdot, Q, dQ, f
        k.num, k.den = num, den
        k.adot = num / den
        # K b / alpha by one matrix-vector product per point, as `with_acceleration` forms
        # it: each point's values then do not depend on the others evaluated with it.
        K_alpha_b = np.matmul(self.K_alpha, b[..., None])[..., 0]
        rhs = -K_alpha_b + \
            (g * k.adot * (2.0 * a**2 / math.pi))[:, None] * Q * num[:, None]      # (3.35)
        k.bddot = np.linalg.solve(M, rhs[..., None])[..., 0]
        k.K_alpha_b = K_alpha_b
        k.t = k.S = None
        return k

    def _breakdown(self, a, b, Q, num, den):
        t = 0.25 * math.pi * a + float(b @ Q)
        which = []
        if not num > 0.0:
            which.append(f"numerator 1 - Q.db/dt = {num:.3g}")
        if not den > 0.0:
            which.append(f"denominator pi/4 + Q'.b = {den:.3g}")
        raise WagnerBreakdown(
            "Wagner condition (3.37) broke down during the impact stage at a/R = "
            f"{a:.6f}, dimensionless t = {t:.6g}: {' and '.join(which) or 'non-finite'} is not "
            "positive: the contact-line speed becomes infinite or negative (the shell is too "
            "flexible for this entry speed; with a fixed-step method, an unstable step size "
            "can do the same: try a smaller da)", a, t)

    def rhs(self, a: float, y: np.ndarray) -> np.ndarray:
        """dy/da = (dy/dt) den / num: smooth where den crosses 0, so the stepper cannot
        detect that; the solver checks den at every accepted step instead."""
        self.nfev += 1
        k = self.kinematics(a, y, check=False)
        if not (k.num > 0.0 and math.isfinite(k.num * k.den)):
            # A trial state past a' = 0: NaN makes adaptive steppers reject the step and
            # shrink it; whether the Wagner condition really fails is judged on accepted
            # states only (Solver._take_step).
            return np.full_like(y, np.nan)
        if k.compiled is not None:
            return k.compiled[2 * self.N + 2:4 * self.N + 2].copy()
        out = np.empty_like(y)
        out[:self.N] = k.bdot / k.adot
        out[self.N:] = -(self.K_alpha @ k.b) / k.adot
        return out

    def _at(self, a: float):
        """hydro.at(a), remembered for the last few a: a step's end point is looked up by
        the next step's slope, the Jacobian and the solver's check."""
        hit = self._at_cache.get(a)
        if hit is None:
            hit = self.hydro.at(a)
            self._remember_at(a, hit)
        return hit

    def _remember_at(self, a: float, tables):
        if len(self._at_cache) >= 4:
            self._at_cache.pop(next(iter(self._at_cache)))
        self._at_cache[a] = tables

    def _tables_at(self, a: np.ndarray):
        """Q, Q', f and M^-1 at the abscissae a, remembered for the last set of abscissae:
        a Radau step keeps its three stage points through all its Newton iterations."""
        key = a.tobytes()
        if key != self._stage_key:
            Q, dQ, S, f = self.hydro.at_many(a)
            self._stage_tables = (Q, dQ, f, np.linalg.inv(self.eye + self.gamma * S))
            self._stage_key = key
        return self._stage_tables

    def stage_tables(self, a: np.ndarray) -> "kernel.StageTables":
        """`_tables_at` by the compiled kernel (model/kernel.py), remembered the same way,
        with the Cholesky factor of M in place of M^-1."""
        key = a.tobytes()
        if key != self._kernel_stage_key:
            if self._kernel_hydro is None:
                self._kernel_hydro = kernel.HydroArrays(self.hydro, self.K_alpha)
            st = self._kernel_stage = kernel.stage_tables(self._kernel_hydro, self.gamma, a)
            self._kernel_stage_key = key
            # A Radau step's last stage is its end point, whose kinematics come next.
            self._remember_at(float(a[-1]), tuple(st.view(name)[-1]
                                                  for name in ("Q", "dQ", "S", "f")))
            self._kernel_end = (float(a[-1]), st)
        return self._kernel_stage

    def forget_kernel_tables(self):
        """Drop what stage_tables remembered (the stepper no longer runs the kernel)."""
        self._kernel_stage_key = self._kernel_end = None
        self._last_kin = None

    def rhs_many(self, a: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """dy/da at several (a_i, y_i) at once (Radau's three stages)."""
        self.nfev += len(a)
        N = self.N
        Q, dQ, f, Minv = self._tables_at(np.asarray(a, dtype=float))
        b, q = Y[:, :N], Y[:, N:]
        bdot = np.matmul(Minv, (q - self.gamma * f)[..., None])[..., 0]
        num = 1.0 - (Q * bdot).sum(axis=1)
        den = 0.25 * math.pi + (dQ * b).sum(axis=1)
        adot = (num / den)[:, None]
        out = np.concatenate([bdot / adot, -(b @ self.K_alpha.T) / adot], axis=1)
        bad = ~((num > 0) & np.isfinite(num * den))
        out[bad] = np.nan                     # see rhs: the stepper rejects such a step
        return out

    def jacobian(self, a: float, y: np.ndarray) -> np.ndarray:
        """d(dy/da)/dy: the linear part L / a' plus the rank-one term from a'(y)."""
        self.njev += 1
        N = self.N
        k = self.kinematics(a, y, check=False)
        Minv = np.linalg.inv(self.eye + self.gamma * k.S)
        F = np.concatenate([k.bdot, -(self.K_alpha @ k.b)])
        grad_adot = np.concatenate([-(k.num / k.den**2) * k.dQ, -(Minv @ k.Q) / k.den])
        J = np.zeros((2 * N, 2 * N))
        J[:N, N:] = Minv / k.adot
        J[N:, :N] = -self.K_alpha / k.adot
        J -= np.outer(F, grad_adot) / k.adot**2
        return J

    def jacobian_parts(self, a: float, y: np.ndarray):
        """`jacobian` as J = [[0, M0^-1], [-K/alpha, 0]] / a' - u g^T: (a', M0, u, g), with
        M0 = M(a), u = (dy/dt) / a'^2 and g = grad a'. The compiled Radau kernel solves with
        s I - J through the N x N matrix s^2 a'^2 M0 + K/alpha (radau_kernel.c)."""
        self.njev += 1
        k = self.kinematics(a, y, check=False)
        N = self.N
        if k.compiled is not None:
            c = k.compiled
            return k.adot, c[8 * N + 2:].reshape(N, N), c[4 * N + 2:6 * N + 2], \
                c[6 * N + 2:8 * N + 2]
        M0 = self.eye + self.gamma * k.S
        F = np.concatenate([k.bdot, -(self.K_alpha @ k.b)])
        grad_adot = np.concatenate([-(k.num / k.den**2) * k.dQ,
                                    -np.linalg.solve(M0, k.Q) / k.den])
        return k.adot, M0, F / k.adot**2, grad_adot

    def typical_scales(self):
        """Estimates of the largest |b| and |q| of the run, from the quasi-static response
        (one linear solve per sample of a): the absolute floor of the error scale, so that
        early steps, where b is still tiny, are not held to a tolerance relative to it."""
        from .reference import quasi_static_b
        a = np.linspace(0.2, 1.0, 5)
        b = quasi_static_b(self.tables, self.alpha, self.gamma, self.delta, a)
        f = self.hydro.at_many(a)[3]
        return float(np.abs(b).max()), float(self.gamma * np.abs(f).max())

    # ----------------------------------------------------------- derived
    def time(self, a: float, b: np.ndarray) -> float:
        """t(a) from the Wagner condition (3.20)."""
        return 0.25 * math.pi * a + float(b @ self.hydro.Q_at(a))

    def with_acceleration(self, k: Kinematics) -> Kinematics:
        """Fill k.bddot from (3.35)."""
        M = self.eye + self.gamma * k.S
        rhs = -(self.K_alpha @ k.b) + self.gamma * k.adot * (2.0 * k.a**2 / math.pi) * k.Q * k.num
        k.bddot = np.linalg.solve(M, rhs)
        return k
