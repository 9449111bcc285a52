"""Integrators of the impact stage in the variable a, chosen by name (METHODS).

Each is a stepper with `step()` returning an accepted `Step` that carries its own dense
output y(a) on [a0, a1]; the stepping sequence depends on the error control only, never on
where the caller wants output, so results do not depend on the output grid.

* "paper-rk4": the paper's classical RK4 at a fixed step da (§4.2), cubic Hermite output.
  Explicit: stable only for da below about 2 sqrt(2) (4/pi) sqrt(alpha) / lambda_N^2 (NOTES).
* "radau": Radau IIA of order 5 (Hairer & Wanner's RADAU5, as in scipy's Radau) with the
  analytic rank-one Jacobian of impact.py and the three stages evaluated in one batched
  call. A-stable, so its step is set by accuracy, not by the N^-2 stability bound.
* "radau13" (the default) and "radau9": Radau IIA with 7 and 5 stages, orders 13 and 9, the
  same step control, Jacobian and batched stages. At the accuracy the strains and the force
  need, the high modes are resolved with steps of the order of their period, where the
  order pays: ~55 steps instead of ~330 for 1e-6 on the gauge strain at N = 20
  (docs/performance.md). Their stage tables, Newton iteration, error estimate and end point
  run in the compiled kernel of model/kernel.py where it could be built (the same iteration
  as the numpy code here, which runs otherwise).
* "RK45", "DOP853", "Radau", "BDF", "LSODA": scipy.integrate's solvers (the Jacobian is
  passed to the implicit ones), for comparison.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import lapack

from . import kernel
from .cone import check_real

# LAPACK's getrf/getrs directly: scipy.linalg's lu_factor/lu_solve wrappers cost more than
# the factorisation of these 2N x 2N systems.


def lu_factor(A):
    getrf = lapack.zgetrf if np.iscomplexobj(A) else lapack.dgetrf
    lu, piv, info = getrf(A)
    if info > 0:
        raise ArithmeticError("singular iteration matrix in Radau step")
    return lu, piv


def lu_solve(lu_piv, b):
    lu, piv = lu_piv
    getrs = lapack.zgetrs if np.iscomplexobj(lu) else lapack.dgetrs
    x, info = getrs(lu, piv, b)
    return x


__all__ = ["METHODS", "Step", "make_stepper", "DEFAULT_METHOD", "check_options",
           "RTOL_RANGE", "ATOL_RANGE", "DA_RANGE"]

DEFAULT_METHOD = "radau13"        # order 13: see the module docstring and docs/performance.md
# 1e-9: the force, which weighs the high modes by lambda^4 / alpha through b'', and the gauge
# strain are then good to ~2e-8 and ~4e-8 of their peaks, the deflection to ~2e-11 (radau13,
# case 2, N = 20, against radau at rtol 1e-12: bench/work_precision.py).
DEFAULT_RTOL = 1e-9
RTOL_RANGE = (1e-13, 1e-1)     # rtol in [1e-13, 0.1)
ATOL_RANGE = (0.0, 1e-1)       # atol in (0, 0.1): b and q are O(1e-3 .. 1) in the paper's scales
DA_RANGE = (1e-7, 1e-1)        # da in [1e-7, 0.1]: at most 1e7 RK4 steps


def check_rtol(rtol) -> float:
    lo, hi = RTOL_RANGE
    value = check_real("rtol", rtol, f"in [{lo:g}, {hi:g})")
    if not (lo <= value < hi):
        raise ValueError(f"rtol must be in [{lo:g}, {hi:g}), got {rtol!r}")
    return value


def check_atol(atol) -> float | None:
    """None (the default rtol * 1e-3) or a float in ATOL_RANGE."""
    if atol is None:
        return None
    lo, hi = ATOL_RANGE
    value = check_real("atol", atol, f"in ({lo:g}, {hi:g}) or None")
    if not (lo < value < hi):
        raise ValueError(f"atol must be None or in ({lo:g}, {hi:g}), got {atol!r}")
    return value


def check_da(da) -> float:
    lo, hi = DA_RANGE
    value = check_real("da", da, f"in [{lo:g}, {hi:g}]")
    if not (lo <= value <= hi):
        raise ValueError(f"da must be in [{lo:g}, {hi:g}], got {da!r}")
    return value


def check_options(rtol=DEFAULT_RTOL, atol=None, da=1e-4) -> dict:
    """The stepper options, validated whichever method will use them."""
    return dict(rtol=check_rtol(rtol), atol=check_atol(atol), da=check_da(da))


class Step:
    """An accepted step from a0 to a1 with y(a) = sum_k coef[k] s^k, s = (a - a0)/(a1 - a0),
    or with a scipy DenseOutput."""

    def __init__(self, a0, a1, y0, y1, coef=None, dense=None):
        self.a0, self.a1, self.y0, self.y1 = a0, a1, y0, y1
        self.coef, self.dense = coef, dense

    def y(self, a: float) -> np.ndarray:
        if a >= self.a1:
            return self.y1
        if a <= self.a0:
            return self.y0
        if self.coef is not None:
            s = (a - self.a0) / (self.a1 - self.a0)
            out = self.coef[-1].copy()
            for c in self.coef[-2::-1]:
                out = out * s + c
            return out
        return self.dense(a)

    def y_many(self, a) -> np.ndarray:
        """y at the abscissae a, shape (K,) -> (K, n), clamped to the ends as `y` is.

        Sampling many output times at once needs the dense output of one step at all the
        root-finding iterates of its times together: one Horner pass over (K, n) (or one call
        of scipy's DenseOutput, which takes arrays) instead of K calls of `y`. Horner does
        the operations of `y` point by point, so its values are those of `y` exactly;
        DenseOutput's matrix product over the abscissae agrees with `y` to rounding."""
        a = np.asarray(a, dtype=float).reshape(-1)
        if type(self).y is not Step.y:
            # A subclass with its own y and no y_many of its own: stay consistent with that y.
            return np.array([self.y(x) for x in a.tolist()]).reshape(len(a), len(self.y0))
        if len(a) == 0:
            return np.empty((0, len(self.y0)))
        if self.coef is not None:
            out = _horner(self.coef, ((a - self.a0) / (self.a1 - self.a0))[:, None])
        else:
            out = np.asarray(self.dense(np.clip(a, self.a0, self.a1)), dtype=float).T
        return _clamp(out, a, self.a0, self.a1, self.y0, self.y1)

    @staticmethod
    def y_each(steps, starts):
        """The dense output of points spread over several steps, as one function
        y(idx, a) -> (K, n): point p lies in steps[g] for starts[g] <= p < starts[g + 1], and
        idx (sorted) says which points are evaluated, at the abscissae a.

        Output sampling has one or two times per step in the impact stage, so one y_many per
        step and root-finding iterate would cost more than the arithmetic. Plain polynomial
        Steps (this class's y, coefficients of one shape) are therefore stacked once and
        evaluated in one Horner pass, point by point the operations of `y`; any other step
        (scipy's DenseOutput, a subclass) by its own y_many."""
        starts = np.asarray(starts)
        plain = all(type(st).y is Step.y and type(st).y_many is Step.y_many
                    and st.coef is not None for st in steps)
        if not (plain and len({st.coef.shape for st in steps}) == 1):
            def y_grouped(idx, a):
                cut = np.searchsorted(idx, starts)
                out = np.empty((len(idx), len(steps[0].y0)))
                for st, p, q in zip(steps, cut[:-1], cut[1:], strict=True):
                    if q > p:
                        out[p:q] = st.y_many(a[p:q])
                return out
            return y_grouped
        counts = np.diff(starts)

        def per_point(values):
            return np.repeat(np.asarray(values, dtype=float), counts, axis=0)

        coef = per_point([st.coef for st in steps]).swapaxes(0, 1)         # (m, K, n)
        a0, a1 = per_point([st.a0 for st in steps]), per_point([st.a1 for st in steps])
        y0, y1 = per_point([st.y0 for st in steps]), per_point([st.y1 for st in steps])

        def y_stacked(idx, a):
            out = _horner(coef[:, idx], ((a - a0[idx]) / (a1[idx] - a0[idx]))[:, None])
            return _clamp(out, a, a0[idx], a1[idx], y0[idx], y1[idx])
        return y_stacked


def _horner(coef, s):
    """sum_k coef[k] s^k by Horner's rule over the first axis of coef, as a new (K, n) array
    (s of shape (K, 1)): the evaluation order of Step.y."""
    out = coef[-1] * np.ones_like(s)
    for c in coef[-2::-1]:
        out = out * s + c
    return out


def _clamp(out, a, a0, a1, y0, y1):
    """Step.y's ends: y0 at or before a0, y1 at or after a1 (a1 wins if a0 = a1)."""
    out = np.asarray(out, dtype=float)              # a new array: written in place
    for mask, end in ((a <= a0, y0), (a >= a1, y1)):
        if mask.any():
            out[mask] = end if np.ndim(end) == 1 else end[mask]
    return out


def _hermite(a0, a1, y0, y1, f0, f1):
    """Cubic Hermite coefficients in s from end values and slopes dy/da."""
    h = a1 - a0
    d = y1 - y0
    return np.array([y0, h * f0, 3 * d - h * (2 * f0 + f1), -2 * d + h * (f0 + f1)])


class RK4:
    """Classical fourth-order Runge-Kutta at a fixed step da (the last step lands on a = 1)."""

    def __init__(self, system, y0, da: float = 1e-4, **_):
        da = check_da(da)
        self.sys = system
        self.n_steps = int(np.ceil(1.0 / da - 1e-9))
        self.k_step = 0
        self.a, self.y = 0.0, np.array(y0, float)
        self.f = system.rhs(0.0, self.y)
        self.nsteps = 0

    def step(self) -> Step:
        h = 1.0 / self.n_steps
        a, y, k1 = self.a, self.y, self.f
        k2 = self.sys.rhs(a + 0.5 * h, y + 0.5 * h * k1)
        k3 = self.sys.rhs(a + 0.5 * h, y + 0.5 * h * k2)
        a1 = (self.k_step + 1) / self.n_steps
        k4 = self.sys.rhs(a1, y + h * k3)
        y1 = y + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        f1 = self.sys.rhs(a1, y1)
        step = Step(a, a1, y, y1, coef=_hermite(a, a1, y, y1, k1, f1))
        self.k_step += 1
        self.nsteps += 1
        self.a, self.y, self.f = a1, y1, f1
        return step


# ------------------------------------------------------------------ Radau IIA (5)
_S6 = 6**0.5
_C = np.array([(4 - _S6) / 10, (4 + _S6) / 10, 1.0])
_E = np.array([-13 - 7 * _S6, -13 + 7 * _S6, -1]) / 3
_MU_REAL = 3 + 3 ** (2 / 3) - 3 ** (1 / 3)
_MU_COMPLEX = 3 + 0.5 * (3 ** (1 / 3) - 3 ** (2 / 3)) - 0.5j * (3 ** (5 / 6) + 3 ** (7 / 6))
_T = np.array([[0.09443876248897524, -0.14125529502095421, 0.03002919410514742],
               [0.25021312296533332, 0.20412935229379994, -0.38294211275726192],
               [1, 1, 0]])
_TI = np.array([[4.17871859155190428, 0.32768282076106237, 0.52337644549944951],
                [-4.17871859155190428, -0.32768282076106237, 0.47662355450055044],
                [0.50287263494578682, -2.57192694985560522, 0.59603920482822492]])
_TI_COMPLEX = _TI[1] + 1j * _TI[2]
# Collocation polynomial through the stages: y0 + sum_k (Z^T P)[:, k] s^(k+1)
_P = np.array([[13 / 3 + 7 * _S6 / 3, -23 / 3 - 22 * _S6 / 3, 10 / 3 + 5 * _S6],
               [13 / 3 - 7 * _S6 / 3, -23 / 3 + 22 * _S6 / 3, 10 / 3 - 5 * _S6],
               [1 / 3, -8 / 3, 10 / 3]])
_NEWTON_MAXITER = 6


def _rms(x: np.ndarray) -> float:
    """Root mean square (np.mean's wrapper costs more than the arithmetic at this size)."""
    x = x.reshape(-1)
    return math.sqrt(float(x @ x) / x.size)


class Radau5:
    """Adaptive Radau IIA of order 5 in a, with the analytic Jacobian and batched stages."""

    stages = 3
    nodes = _C                    # c_i
    error_weights = _E            # the embedded error estimate (Hairer & Wanner IV.8)
    dense_matrix = _P             # collocation polynomial from the stage values
    exponent = -0.25              # the estimate is O(h^(stages + 1))
    _powers = np.arange(1, 4)[:, None]
    # RadauIIA's two step-control rules (see step); off here, because model.fidelity's error
    # and cost tables are calibrated on this method's steps: with them on, two of the 79
    # fidelity-proof scenes (solver rtol 3e-3) left their tolerance.
    hold_after_rejection = False
    cold_restart = False

    def __init__(self, system, y0, rtol: float = DEFAULT_RTOL, atol: float | None = None,
                 first_step: float = 1e-3, **_):
        rtol, atol = check_rtol(rtol), check_atol(atol)
        self.sys = system
        self.rtol = rtol
        # Absolute floors per block: rtol times the expected size of b and q over the run
        # (or the caller's atol for both), see _scale.
        if atol is None:
            b_typ, q_typ = system.typical_scales()
            self.atol_blocks = (rtol * max(b_typ, 1e-12), rtol * max(q_typ, 1e-12))
        else:
            self.atol_blocks = (atol, atol)
        self.a, self.y = 0.0, np.array(y0, float)
        self.f = system.rhs(0.0, self.y)
        self.h = first_step
        self.n = len(self.y)
        self.newton_tol = max(10 * np.finfo(float).eps / rtol, min(0.03, rtol**0.5))
        self.nsteps = self.nlu = self.nrejected = 0
        self.J = None
        self.LU = None
        self.h_lu = None
        self.Z_prev = None

    def _attempt(self, h, extrapolate):
        """The starting guess (the last collocation polynomial extrapolated, or 0), the
        Newton iteration and, if it converged, the embedded error estimate: (ok, Z, rate,
        err, err_norm, Z^T e / h, the error scale at (y, y1)); the last four None if not."""
        y = self.y
        Z0 = self._extrapolate(h) if extrapolate else np.zeros((self.stages, self.n))
        ok, Z, rate = self._newton(h, Z0, self._scale(y, y))
        if not ok:
            return False, Z, rate, None, None, None, None
        ZE = Z.T @ self.error_weights / h
        err = self._solve_real(self.f + ZE)
        scale = self._scale(y, y + Z[-1])
        return True, Z, rate, err, _rms(err / scale), ZE, scale

    def _jacobian(self, a, y):
        return self.sys.jacobian(a, y)

    def _solve_real(self, r):
        """(mu_real / h I - J)^-1 r: the error estimate's filter."""
        return lu_solve(self.LU[0], r)

    def _factor(self, h):
        eye = np.eye(self.n)
        self.LU = (lu_factor(_MU_REAL / h * eye - self.J),
                   lu_factor(_MU_COMPLEX / h * eye - self.J))
        self.h_lu = h
        self.nlu += 1

    def _newton(self, h, Z0, scale):
        a, y = self.a, self.y
        W = _TI @ Z0
        Z = Z0
        lu_r, lu_c = self.LU
        dW_old, rate = None, None
        ch = a + h * self.nodes
        for k in range(_NEWTON_MAXITER):
            F = self.sys.rhs_many(ch, y + Z)
            if not np.all(np.isfinite(F)):
                return False, Z, None
            f_r = F.T @ _TI[0] - _MU_REAL / h * W[0]
            f_c = F.T @ _TI_COMPLEX - _MU_COMPLEX / h * (W[1] + 1j * W[2])
            d_r = lu_solve(lu_r, f_r)
            d_c = lu_solve(lu_c, f_c)
            dW = np.array([d_r, d_c.real, d_c.imag])
            dW_norm = _rms(dW / scale)
            if dW_old is not None:
                rate = dW_norm / dW_old
                if rate >= 1 or rate ** (_NEWTON_MAXITER - k) / (1 - rate) * dW_norm > \
                        self.newton_tol:
                    return False, Z, rate
            W = W + dW
            Z = _T @ W
            self._n_iter = k + 1
            if dW_norm == 0 or (rate is not None and rate / (1 - rate) * dW_norm <
                                self.newton_tol):
                return True, Z, rate
            dW_old = dW_norm
        return False, Z, rate

    def step(self) -> Step:
        a, y = self.a, self.y
        h = min(self.h, 1.0 - a)
        if 1.0 - a - h < 1e-12:
            h = 1.0 - a
        if self.J is None:
            self.J = self._jacobian(a, y)
            self.jac_fresh = True
        last_error = None
        self._n_iter = 0
        rejected_before = self.nrejected
        cold_start = False
        while True:
            if h < 1e-14:
                raise last_error or ArithmeticError(f"Radau step size underflow at a = {a:.6g}")
            if self.LU is None or self.h_lu != h:
                self._factor(h)
            extrapolate = self.Z_prev is not None and not cold_start
            self._n_iter = 0
            try:
                ok, Z, rate, err, err_norm, ZE, scale = self._attempt(h, extrapolate)
            except ArithmeticError as exc:
                ok, Z, rate = False, None, None
                last_error = exc
            if not ok and extrapolate and self._n_iter == 0 and self.cold_restart:
                # The previous step's collocation polynomial, extrapolated, put a stage where
                # the model is undefined (a' <= 0): start again from y0, same h and J. High
                # orders need this after loose steps, whose polynomials extrapolate badly.
                cold_start = True
                continue
            if not ok:
                if not self.jac_fresh:
                    self.J = self._jacobian(a, y)
                    self.jac_fresh = True
                else:
                    h *= 0.5
                self.LU = None
                self.nrejected += 1
                continue
            y1 = y + Z[-1]
            if err_norm > 1:
                # Hairer's refinement for the first rejected step: damp the stiff error part.
                try:
                    err2 = self._solve_real(self.sys.rhs(a, y + err) + ZE)
                    if np.all(np.isfinite(err2)):
                        err = err2
                        err_norm = _rms(err / scale)
                except ArithmeticError:
                    pass
            safety = 0.9 * (2 * _NEWTON_MAXITER + 1) / (2 * _NEWTON_MAXITER + 4)
            if err_norm > 1:
                h *= max(0.2, safety * err_norm ** self.exponent)
                self.nrejected += 1
                continue
            break
        factor = 10.0 if err_norm == 0 else min(10.0, safety * err_norm ** self.exponent)
        if self.hold_after_rejection and self.nrejected > rejected_before:
            # A step just rejected is not followed by a larger one (as in scipy's Radau):
            # otherwise a step the Newton iteration cannot converge on is retried at once.
            factor = min(1.0, factor)
        a1 = a + h
        if abs(a1 - 1.0) < 1e-12:
            a1 = 1.0
        coef = np.vstack([y[None], (Z.T @ self.dense_matrix).T])
        step = Step(a, a1, y, y1, coef=coef)
        self.Z_prev, self.h_prev = Z, h
        self.a, self.y = a1, y1
        self.f = self.sys.rhs(a1, y1)
        self.nsteps += 1
        # Keep the Jacobian while Newton converges fast (scipy's rule); refresh it otherwise.
        if self._n_iter > 2 and (rate is None or rate > 1e-3):
            self.J = self._jacobian(a1, y1)
            self.jac_fresh = True
            self.LU = None
        else:
            self.jac_fresh = False
        if factor < 1.2 and self.LU is not None:
            factor = 1.0                                  # keep h, reuse the LU
        self.h = h * factor
        return step

    def _scale(self, y0, y1):
        """Error scale per block (b, then q): rtol times the block's largest entry.

        Component-wise scaling would make the tiny high-mode amplitudes set the step and
        force every free oscillation of mode N to be resolved, although they weigh nothing
        in w, F or a; a norm-wise scale per block asks for what the outputs need."""
        n = self.n // 2
        sb = max(np.abs(y0[:n]).max(), np.abs(y1[:n]).max())
        sq = max(np.abs(y0[n:]).max(), np.abs(y1[n:]).max())
        scale = np.empty(self.n)
        scale[:n] = max(self.atol_blocks[0], self.rtol * sb)
        scale[n:] = max(self.atol_blocks[1], self.rtol * sq)
        return scale

    def _extrapolate(self, h):
        """Initial guess for Z from the previous step's collocation polynomial."""
        s = (self.h_prev + h * self.nodes) / self.h_prev
        Qp = self.Z_prev.T @ self.dense_matrix            # (n, stages)
        poly = Qp @ s ** self._powers                     # values at the new stages
        return (poly - self.Z_prev[-1][:, None]).T


def radau_iia_coefficients(stages: int) -> dict:
    """Radau IIA with `stages` (odd) stages, order 2 stages - 1, in the form Radau5 uses.

    Nodes: the roots of P_s(2c - 1) - P_(s-1)(2c - 1); A from the collocation conditions;
    A^-1 = V diag(mu) V^-1 with one real mu and (s - 1)/2 conjugate pairs (the Newton
    iteration then solves one real and (s - 1)/2 complex n x n systems); the embedded
    estimate is Hairer's: y^ - y1 = gamma0 h f0 + sum e_i Z_i with gamma0 = 1/mu_real and an
    embedded method of order s. For stages = 3 this gives Radau5's constants (tested)."""
    from numpy.polynomial import legendre
    leg = np.zeros(stages + 1)
    leg[stages], leg[stages - 1] = 1.0, -1.0
    c = (np.sort(legendre.legroots(leg).real) + 1.0) / 2.0
    c[-1] = 1.0
    k = np.arange(stages)
    vander_inv = np.linalg.inv(c[:, None] ** k)               # Lagrange basis coefficients
    A = (c[:, None] ** (k + 1) / (k + 1)) @ vander_inv
    mu, V = np.linalg.eig(np.linalg.inv(A))
    i_real = int(np.argmin(np.abs(mu.imag)))
    pairs = [j for j in range(stages) if j != i_real and mu[j].imag < 0]
    VI = np.linalg.inv(V)
    mu_real = float(mu[i_real].real)
    rhs = 1.0 / (k + 1.0)
    rhs[0] -= 1.0 / mu_real
    b_hat = np.linalg.solve(c[None, :] ** k[:, None], rhs)
    error_weights = mu_real * np.linalg.solve(A.T, b_hat - A[-1])
    dense = np.linalg.inv(c[:, None] ** (k + 1)).T
    out = dict(nodes=c, A=A, mu_complex=mu[pairs], error_weights=error_weights, dense_matrix=dense,
               V_real=V[:, i_real].real, VI_real=VI[i_real].real, V_complex=V[:, pairs],
               VI_complex=VI[pairs])
    # Contiguous copies: a strided view (.real of a complex array) is multiplied by another
    # BLAS path than its copy, so a state restored from a (contiguous) deep copy would not
    # repeat the run to the last bit.
    out = {key: np.ascontiguousarray(v) for key, v in out.items()}
    out["mu_real"] = mu_real
    return out


class RadauIIA(Radau5):
    """Radau IIA of higher order (stages = 5: order 9; 7: order 13), Radau5's step control,
    Jacobian and dense output with the constants of `radau_iia_coefficients`.

    At the accuracy the loads need, the high modes are resolved with steps of the order of
    their period, where the order of the method pays: at N = 20 and error 1e-6 on the gauge
    strain, order 13 takes ~55 steps where order 5 takes ~330 (docs/performance.md).

    An rtol looser than `max_rtol` is run at max_rtol. Looser steps are limited by the
    Newton iteration, not by accuracy: over the 82 scenes of bench/calibrate_fidelity.py
    radau13 took a median of 122 steps at rtol 1e-3 (up to 1017, most of the work in failed
    Newton iterations) against 39 at 1e-5, so a looser rtol would cost more and give less.
    `rtol_requested` keeps what was asked; the order-5 "radau" is the method for loose
    tolerances."""

    stages = 7
    hold_after_rejection = True
    cold_restart = True
    max_rtol = 1e-5

    def __init__(self, system, y0, rtol: float = DEFAULT_RTOL, atol: float | None = None,
                 **options):
        rtol = check_rtol(rtol)
        self.rtol_requested = rtol
        # The compiled iteration (model/kernel.py) where it was built and the system gives
        # its Jacobian in parts; otherwise the numpy code below, the same iteration.
        self.compiled = hasattr(system, "jacobian_parts") and kernel.available()
        super().__init__(system, y0, rtol=min(rtol, self.max_rtol), atol=atol, **options)

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        cls._set_constants()

    @classmethod
    def _set_constants(cls):
        """The method's constants as class attributes: computed once per order, shared by
        every instance and never part of a saved solver state."""
        k = cls._k = radau_iia_coefficients(cls.stages)
        cls.nodes, cls.error_weights, cls.dense_matrix = (
            k["nodes"], k["error_weights"], k["dense_matrix"])
        cls._powers = np.arange(1, cls.stages + 1)[:, None]
        cls.exponent = -1.0 / (cls.stages + 1)

    def step(self) -> Step:
        if self.compiled and not kernel.available():
            # A state saved where the kernel ran, restored where it cannot (another machine,
            # CONEFMU_KERNEL=numpy): go on with the numpy code; its Jacobian and
            # factorisations have another form, so they are made again.
            self.compiled = False
            self.J = self.LU = None
            self.sys.forget_kernel_tables()
        return super().step()

    def _attempt(self, h, extrapolate):
        if not self.compiled:
            return super()._attempt(h, extrapolate)
        stages = self.sys.stage_tables(self.a + h * self.nodes)
        status, Z, self._n_iter, rate, nfev, err, err_norm, ZE, scale = kernel.attempt(
            self._method_arrays(), self.LU, stages, self.sys._kernel_hydro, self.sys.gamma, h,
            self.y, self.f, self.Z_prev if extrapolate else None,
            self.h_prev if extrapolate else 1.0,
            self.rtol, self.atol_blocks, self.newton_tol, _NEWTON_MAXITER)
        self.sys.nfev += nfev
        return status == 1, Z, (None if status < 0 else rate), err, err_norm, ZE, scale

    @classmethod
    def _method_arrays(cls):
        """The method's constants for the kernel, made once per class (never part of a
        saved state: a class attribute)."""
        arrays = cls.__dict__.get("_kernel_method")
        if arrays is None:
            arrays = kernel.MethodArrays(cls._k)
            cls._kernel_method = arrays
        return arrays

    def _jacobian(self, a, y):
        if self.compiled:
            return self.sys.jacobian_parts(a, y)
        return self.sys.jacobian(a, y)

    def _solve_real(self, r):
        if self.compiled:
            return kernel.solve(self.LU, 0, r)
        return lu_solve(self.LU[0], r)

    def _factor(self, h):
        if self.compiled:
            k = self._k
            sv = np.concatenate([[k["mu_real"] / h], k["mu_complex"] / h])
            self.LU = kernel.factor(sv, *self.J, self.sys.K_alpha)
            self.h_lu = h
            self.nlu += 1
            return
        k, eye = self._k, np.eye(self.n)
        self.LU = [lu_factor(k["mu_real"] / h * eye - self.J)] + \
            [lu_factor(m / h * eye - self.J) for m in k["mu_complex"]]
        self.h_lu = h
        self.nlu += 1

    def _newton(self, h, Z0, scale):
        """Simplified Newton in the eigen-coordinates W = V^-1 Z of A^-1 (Radau5's, with one
        complex block per conjugate pair)."""
        k = self._k
        a, y = self.a, self.y
        VI_r, VI_c, mu_r, mu_c = k["VI_real"], k["VI_complex"], k["mu_real"], k["mu_complex"]
        w_r, w_c = VI_r @ Z0, VI_c @ Z0
        Z = Z0
        lu_r, lu_c = self.LU[0], self.LU[1:]
        scale_all = np.tile(scale, self.stages)
        dW_old, rate = None, None
        ch = a + h * self.nodes
        for it in range(_NEWTON_MAXITER):
            F = self.sys.rhs_many(ch, y + Z)
            if not np.all(np.isfinite(F)):
                return False, Z, None
            d_r = lu_solve(lu_r, VI_r @ F - mu_r / h * w_r)
            f_c = VI_c @ F - (mu_c / h)[:, None] * w_c
            d_c = np.array([lu_solve(lu, f) for lu, f in zip(lu_c, f_c, strict=True)])
            dW_norm = _rms(np.concatenate([d_r, d_c.real.ravel(), d_c.imag.ravel()])
                           / scale_all)
            if dW_old is not None:
                rate = dW_norm / dW_old
                if rate >= 1 or rate ** (_NEWTON_MAXITER - it) / (1 - rate) * dW_norm > \
                        self.newton_tol:
                    return False, Z, rate
            w_r, w_c = w_r + d_r, w_c + d_c
            Z = np.outer(k["V_real"], w_r) + 2.0 * (k["V_complex"] @ w_c).real
            self._n_iter = it + 1
            if dW_norm == 0 or (rate is not None and rate / (1 - rate) * dW_norm <
                                self.newton_tol):
                return True, Z, rate
            dW_old = dW_norm
        return False, Z, rate


RadauIIA._set_constants()


class Radau9(RadauIIA):
    stages = 5
    max_rtol = 1.0                # no cap: its loose-tolerance behaviour was not measured


class ScipyStepper:
    """scipy.integrate's OdeSolver classes, stepping in a from 0 to 1."""

    def __init__(self, system, y0, method: str, rtol: float = DEFAULT_RTOL, atol=None, **_):
        rtol, atol = check_rtol(rtol), check_atol(atol)
        # Lazy: scipy.integrate costs ~0.25 s to import, which an FMU pays at instantiation.
        import scipy.integrate
        cls = getattr(scipy.integrate, method)      # the public OdeSolver classes
        kw = {}
        if method in ("Radau", "BDF", "LSODA"):
            kw["jac"] = system.jacobian
        self.solver = cls(system.rhs, 0.0, np.array(y0, float), 1.0, rtol=rtol,
                          atol=rtol * 1e-3 if atol is None else atol, **kw)
        self.a, self.y = 0.0, np.array(y0, float)
        self.nsteps = 0

    @property
    def nlu(self):
        return getattr(self.solver, "nlu", 0)

    def step(self) -> Step:
        s = self.solver
        a0, y0 = s.t, s.y.copy()
        msg = s.step()
        if s.status == "failed":
            raise ArithmeticError(f"scipy {type(s).__name__} failed at a = {a0:.6g}: {msg}")
        self.nsteps += 1
        self.a, self.y = s.t, s.y.copy()
        return Step(a0, s.t, y0, self.y, dense=s.dense_output())


METHODS = {
    "paper-rk4": RK4,
    "radau": Radau5,
    "radau9": Radau9,
    "radau13": RadauIIA,
    **{name: (lambda sys, y0, _m=name, **kw: ScipyStepper(sys, y0, _m, **kw))
       for name in ("RK45", "DOP853", "Radau", "BDF", "LSODA")},
}


def max_rtol(method: str) -> float:
    """The loosest rtol `method` runs at: a looser one is run at this (RadauIIA.max_rtol);
    1.0 where there is no such cap."""
    return getattr(METHODS[method], "max_rtol", 1.0)


def make_stepper(method: str, system, y0, **options):
    if not isinstance(method, str) or method not in METHODS:
        raise ValueError(f"method must be one of {sorted(METHODS)}, got {method!r}")
    return METHODS[method](system, y0, **options)
