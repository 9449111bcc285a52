"""Radau IIA of orders 5, 9 and 13 in the variable a, with the analytic Jacobian of the
system and all stages evaluated in one batched call.

One stepper, `RadauIIA(stages=s)`, order 2s - 1: Hairer & Wanner's RADAU5 step control
(simplified Newton in the eigen-coordinates of A^-1, the embedded error estimate filtered
by (mu_real/h I - J)^-1, norm-wise error scales per block of y), with the constants of any
odd number of stages from `radau_iia_coefficients` (for s = 3 those of RADAU5, tested).
A-stable, so the step is set by accuracy, not by the N^-2 stability bound of explicit
methods. At the accuracy the strains and the force need, the high modes are resolved with
steps of the order of their period, where the order pays: ~55 steps of radau13 instead of
~330 of the order-5 method for 1e-6 on the gauge strain at N = 20 (docs/performance.md).

The linear algebra and the Newton iteration run in a backend chosen once per stepper
(`backend_for`): the compiled kernel (kernel.py) where it is available and the system can
be compiled, numpy (LAPACK on the full 2N x 2N iteration matrices) otherwise. Both do the
same iteration and take the same steps (tests/test_kernel.py).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy.linalg import lapack

from ..dynamics.impact import Point
from ..dynamics.wagner import wagner_time
from . import kernel
from .base import DEFAULT_RTOL, Step, Stepper, check_atol, check_rtol

__all__ = ["RadauIIA", "radau_iia_coefficients", "NumpyBackend", "CompiledBackend",
           "backend_for", "NEWTON_MAXITER"]

NEWTON_MAXITER = 6
MAX_REJECTIONS = 1000           # in one step; halving from h = 1 reaches 1e-14 in 47


@functools.lru_cache(maxsize=None)
def radau_iia_coefficients(stages: int, scaling: str = "unit") -> dict:
    """Radau IIA with `stages` (odd) stages, order 2 stages - 1.

    Nodes: the roots of P_s(2c - 1) - P_(s-1)(2c - 1); A from the collocation conditions;
    A^-1 = V diag(mu) V^-1 with one real mu and (s - 1)/2 conjugate pairs (the Newton
    iteration then solves one real and (s - 1)/2 complex n x n systems); the embedded
    estimate is Hairer's: y^ - y1 = gamma0 h f0 + sum e_i Z_i with gamma0 = 1/mu_real and an
    embedded method of order s. For stages = 3 this gives Radau5's constants (tested). The
    arrays are read-only and shared by every stepper (never part of a saved state).

    scaling of the eigenvectors V, which sets the norm in which the Newton iteration judges
    its convergence, hence the steps: "unit" (numpy's unit vectors) or "hairer" (RADAU5's:
    the real eigenvector ends in 1 and each complex one in 1/2, so that T = [V_r, 2 Re V_c,
    -2 Im V_c] is Hairer's matrix with last row (1, 1, 0))."""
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
    if scaling == "hairer":
        # RADAU5's eigenvectors: the real one ends in 1, each complex one in 1/2 (its T has
        # the last row 1, 1, 0), with the conjugates of the pairs alongside
        V[:, i_real] /= V[-1, i_real]
        for j in pairs:
            V[:, j] *= 0.5 / V[-1, j]
            partner = int(np.argmin(np.abs(mu - np.conj(mu[j]))))
            V[:, partner] = np.conj(V[:, j])
    VI = np.linalg.inv(V)
    mu_real = float(mu[i_real].real)
    rhs = 1.0 / (k + 1.0)
    rhs[0] -= 1.0 / mu_real
    b_hat = np.linalg.solve(c[None, :] ** k[:, None], rhs)
    error_weights = mu_real * np.linalg.solve(A.T, b_hat - A[-1])
    dense = np.linalg.inv(c[:, None] ** (k + 1)).T
    out = dict(nodes=c, A=A, mu_complex=mu[pairs], error_weights=error_weights, dense_matrix=dense,
               V_real=V[:, i_real].real, VI_real=VI[i_real].real, V_complex=V[:, pairs],
               VI_complex=VI[pairs], powers=np.arange(1, stages + 1)[:, None])
    # Contiguous copies: a strided view (.real of a complex array) is multiplied by another
    # BLAS path than its copy, so a state restored from a (contiguous) deep copy would not
    # repeat the run to the last bit.
    out = {key: np.ascontiguousarray(v) for key, v in out.items()}
    for v in out.values():
        v.flags.writeable = False
    out["mu_real"] = mu_real
    out["stages"] = stages
    return out


def _rms(x: np.ndarray) -> float:
    """Root mean square (np.mean's wrapper costs more than the arithmetic at this size)."""
    x = x.reshape(-1)
    return math.sqrt(float(x @ x) / x.size)


# ------------------------------------------------------------------------------ backends
class NumpyBackend:
    """The iteration matrices s_k I - J as 2N x 2N LU factorisations (LAPACK getrf/getrs
    directly: scipy.linalg's wrappers cost more than these factorisations) and the Newton
    iteration in numpy."""

    name = "numpy"

    def __init__(self, system, k: dict):
        self.sys, self.k = system, k

    def jacobian(self, a, y, end=None):
        return self.sys.jacobian(a, y)

    def point(self, a, y):
        return self.sys.point(a, y)

    end_point = point              # a step's end is a point like any other here

    def factor(self, J, h):
        k, eye = self.k, np.eye(len(J))
        return [_lu_factor(k["mu_real"] / h * eye - J)] + \
            [_lu_factor(m / h * eye - J) for m in k["mu_complex"]]

    def solve_real(self, LU, r):
        """(mu_real / h I - J)^-1 r: the error estimate's filter."""
        lu, piv = LU[0]
        return lapack.dgetrs(lu, piv, r)[0]

    def attempt(self, st, h, extrapolate):
        """The starting guess, the simplified Newton iteration and, if it converged, the
        embedded error estimate: (ok, Z, rate, err, err_norm, Z^T e / h, the error scale at
        (y, y1), Newton iterations completed, stage evaluations); err.. None if not ok."""
        y, k = st.y, self.k
        Z0 = st.extrapolate(h) if extrapolate else np.zeros((k["stages"], len(y)))
        ok, Z, rate, n_iter, nfev = self._newton(st, h, Z0, st.scale(y, y))
        if not ok:
            return False, Z, rate, None, None, None, None, n_iter, nfev
        ZE = Z.T @ k["error_weights"] / h
        err = self.solve_real(st.LU, st.f + ZE)
        scale = st.scale(y, y + Z[-1])
        return True, Z, rate, err, _rms(err / scale), ZE, scale, n_iter, nfev

    def _newton(self, st, h, Z0, scale):
        """Simplified Newton in the eigen-coordinates W = V^-1 Z of A^-1, one complex block
        per conjugate pair."""
        k = self.k
        a, y, s = st.a, st.y, k["stages"]
        VI_r, VI_c, mu_r, mu_c = k["VI_real"], k["VI_complex"], k["mu_real"], k["mu_complex"]
        w_r, w_c = VI_r @ Z0, VI_c @ Z0
        Z = Z0
        lu_r, lu_c = st.LU[0], st.LU[1:]
        scale_all = np.tile(scale, s)
        dW_old, rate, n_iter, nfev = None, None, 0, 0
        ch = a + h * k["nodes"]
        for it in range(NEWTON_MAXITER):
            F = self.sys.rhs(ch, y + Z)
            nfev += s
            if not np.all(np.isfinite(F)):
                return False, Z, None, n_iter, nfev
            d_r = _lu_solve(lu_r, VI_r @ F - mu_r / h * w_r)
            f_c = VI_c @ F - (mu_c / h)[:, None] * w_c
            d_c = np.array([_lu_solve(lu, f) for lu, f in zip(lu_c, f_c, strict=True)])
            dW_norm = _rms(np.concatenate([d_r, d_c.real.ravel(), d_c.imag.ravel()])
                           / scale_all)
            if dW_old is not None:
                rate = dW_norm / dW_old
                if rate >= 1 or rate ** (NEWTON_MAXITER - it) / (1 - rate) * dW_norm > \
                        st.newton_tol:
                    return False, Z, rate, n_iter, nfev
            w_r, w_c = w_r + d_r, w_c + d_c
            Z = np.outer(k["V_real"], w_r) + 2.0 * (k["V_complex"] @ w_c).real
            n_iter = it + 1
            if dW_norm == 0 or (rate is not None and rate / (1 - rate) * dW_norm <
                                st.newton_tol):
                return True, Z, rate, n_iter, nfev
            dW_old = dW_norm
        return False, Z, rate, n_iter, nfev


def _lu_factor(A):
    getrf = lapack.zgetrf if np.iscomplexobj(A) else lapack.dgetrf
    lu, piv, info = getrf(A)
    if info > 0:
        raise ArithmeticError("singular iteration matrix in Radau step")
    return lu, piv


def _lu_solve(lu_piv, b):
    lu, piv = lu_piv
    getrs = lapack.zgetrs if np.iscomplexobj(lu) else lapack.dgetrs
    return getrs(lu, piv, b)[0]


class CompiledBackend:
    """The same iteration in C (kernel.py): the stage tables, the Newton iteration, the
    error estimate and the end point; the iteration matrices reduced to N x N with a rank-one
    update. The Jacobian is kept in parts (a', M0, u, g), with motion (a', G^-1, u, g, w)
    (ImpactSystem.jacobian_parts). Constant speed (y = (b, q)) and the entry motions
    (y = (b, p, t)) run the same calls; the system's compiled_inputs say which."""

    name = "compiled"

    def __init__(self, system, k: dict):
        self.sys, self.k = system, k
        hydro, K_alpha, self.gamma, motion = system.compiled_inputs()
        self.hydro = kernel.HydroArrays(hydro, K_alpha)
        self.motion = None if motion is None else kernel.MotionArrays(motion, self.gamma)
        self.K_alpha = K_alpha
        self.method = kernel.MethodArrays(k)
        self._stage_key = self._stages = self._stage_end = None

    def stage_tables(self, a):
        key = a.tobytes()
        if key != self._stage_key:
            self._stages = kernel.stage_tables(self.hydro, self.gamma, a, self.motion)
            self._stage_key, self._stage_end = key, float(a[-1])
        return self._stages

    def end_point(self, a, y):
        """At the last stage of the last attempt (a step's end, c = 1) in C, with the Jacobian
        in parts; elsewhere (the start of the run) the system's own."""
        if self._stages is None or self._stage_end != a:
            return self.sys.point(a, y)
        return self._point(self._stages, a, y)

    def point(self, a, y):
        """The system's Point at any (a, y) (the end of a step cut short: Solver._truncate)
        in C, from the kernel's tables at a alone; ImpactSystem.point's values to rounding
        (tests/test_kernel_motion.py)."""
        return self._point(kernel.stage_tables(self.hydro, self.gamma, np.array([a]),
                                               self.motion), a, y)

    def _point(self, st, a, y):
        N = self.hydro.N
        num, den, slope, parts = kernel.end_point(st, self.hydro, self.gamma, y, self.motion)
        if self.motion is None:
            t = float(wagner_time(a, y[:N], st.view("Q")[-1])) + self.sys.t0
        else:
            t = float(y[-1])
        return Point(a, np.array(y, dtype=float), t, num, den, slope.copy(), parts)

    def jacobian(self, a, y, end=None):
        """The Jacobian's parts at (a, y): those the step's end point `end` carries if it is
        at (a, y) (part of the stepper's saved state, so a restored run repeats them), else
        the system's."""
        if end is not None and end.parts is not None and end.a == a and \
                end.y.shape == np.shape(y) and (end.y == y).all():   # np.array_equal, cheaper
            return end.parts
        return self.sys.jacobian_parts(a, y)

    def factor(self, J, h):
        k = self.k
        sv = np.concatenate([[k["mu_real"] / h], k["mu_complex"] / h])
        return kernel.factor(sv, J, self.K_alpha)

    def solve_real(self, LU, r):
        return kernel.solve(LU, 0, r)

    def attempt(self, st, h, extrapolate):
        stages = self.stage_tables(st.a + h * self.k["nodes"])
        status, Z, n_iter, rate, nfev, err, err_norm, ZE, scale = kernel.attempt(
            self.method, st.LU, stages, self.hydro, self.gamma, h, st.y, st.f,
            st.Z_prev if extrapolate else None, st.h_prev if extrapolate else 1.0,
            st.rtol, st.atol_blocks, st.newton_tol, NEWTON_MAXITER, self.motion)
        return (status == 1, Z, (None if status < 0 else rate), err, err_norm, ZE, scale,
                n_iter, nfev)


def backend_for(system, k: dict, kind: str = "auto"):
    """kind "auto": the compiled backend where the kernel is available and the system can be
    compiled (it offers compiled_inputs and jacobian_parts: the impact stage at constant
    speed and with either entry motion), numpy otherwise; "numpy": numpy."""
    if kind == "auto" and getattr(system, "compiled_inputs", lambda: None)() is not None \
            and kernel.available():
        return CompiledBackend(system, k)
    return NumpyBackend(system, k)


# ------------------------------------------------------------------------------ stepper
class RadauIIA(Stepper):
    """Adaptive Radau IIA of order 2 stages - 1 in a (stages 3, 5, 7: "radau", "radau9",
    "radau13").

    max_rtol: an rtol looser than this is run at max_rtol (`rtol_requested` keeps what was
    asked). For radau13 it is 1e-5: looser steps are limited by the Newton iteration, not by
    accuracy; over the 82 scenes of bench/calibrate_fidelity.py radau13 took a median of 122
    steps at rtol 1e-3 (up to 1017, most of the work in failed Newton iterations) against 39
    at 1e-5, so a looser rtol would cost more and give less.

    hold_after_rejection, cold_restart: two step-control rules for the higher orders (see
    step). They are off for 3 stages, because model.analysis.fidelity's error and cost
    tables are calibrated on that method's steps: with them on, two of the 79 fidelity-proof
    scenes (solver rtol 3e-3) left their tolerance. For the same reason the 3-stage method
    keeps RADAU5's eigenvector scaling (radau_iia_coefficients), the higher orders the unit
    scaling on which radau13 was calibrated (either way the same method, other steps), and
    the 3-stage method runs in numpy (backend "numpy"), where its cost was calibrated."""

    _not_state = ("sys", "backend", "k")
    # the error norm's blocks (b, q or p, t) and the step control's exponent -1/(stages + 1):
    # a state with another sign of the exponent grew the step at every rejection, for ever
    _fixed = ("blocks", "exponent")
    can_restart = True

    def __init__(self, system, y0, rtol: float = DEFAULT_RTOL, atol: float | None = None,
                 first_step: float = 1e-3, stages: int = 7, max_rtol: float = 1.0,
                 hold_after_rejection: bool = True, cold_restart: bool = True,
                 scaling: str = "unit", backend: str = "auto", **_):
        super().__init__(system, y0)
        rtol, atol = check_rtol(rtol), check_atol(atol)
        self.k = radau_iia_coefficients(stages, scaling)
        self.backend = backend_for(system, self.k, backend)
        self.backend_name = self.backend.name
        self.rtol_requested = rtol
        self.rtol = rtol = min(rtol, max_rtol)
        self.hold_after_rejection, self.cold_restart = hold_after_rejection, cold_restart
        # Absolute floors per block (b, q, then each extra unknown): rtol times the expected
        # size of the block over the run (or the caller's atol for all), see scale.
        self.blocks = getattr(system, "blocks", None) or [slice(0, len(self.y) // 2),
                                                          slice(len(self.y) // 2, len(self.y))]
        if atol is None:
            self.atol_blocks = tuple(rtol * max(x, 1e-12) for x in system.typical_scales())
        else:
            self.atol_blocks = (atol,) * len(self.blocks)
        self.end = self.backend.end_point(0.0, self.y)
        self.f = self.end.slope
        self.nfev = 1
        self.h = first_step
        self.n = len(self.y)
        self.newton_tol = max(10 * np.finfo(float).eps / rtol, min(0.03, rtol**0.5))
        self.nrejected = 0
        self.J = self.LU = self.h_lu = self.Z_prev = None
        self.exponent = -1.0 / (stages + 1)            # the estimate is O(h^(stages + 1))

    @property
    def stages(self) -> int:
        return self.k["stages"]

    @property
    def nodes(self) -> np.ndarray:
        return self.k["nodes"]

    def adopt_state(self, data: dict) -> None:
        # in place of the whole state: an attribute gained since (jac_fresh, h_lu, ...) and
        # not in `data` is dropped, so a stepper restored in place (Solver.set_state_data
        # keeps its stepper) steps as a fresh one given the same state
        for key in [k for k in self.__dict__ if k not in self._not_state and k not in data]:
            del self.__dict__[key]
        super().adopt_state(data)
        if self.backend_name != self.backend.name:
            # A state saved where the kernel ran, restored where it cannot (another machine,
            # CONEFMU_KERNEL=numpy), or the other way round: go on with this backend; its
            # Jacobian and factorisations have another form, so they are made again.
            self.J = self.LU = None
            self.backend_name = self.backend.name

    def restart(self, a, y, end=None):
        if end is None:
            end = self.backend.point(a, y)
        self.a, self.y, self.end = a, np.array(y, dtype=float), end
        self.f = end.slope
        self.J = self.LU = self.Z_prev = None
        return end

    def _attempt(self, h, extrapolate):
        return self.backend.attempt(self, h, extrapolate)

    def _jacobian(self, a, y):
        self.njev += 1
        return self.backend.jacobian(a, y, self.end)

    def _factor(self, h):
        self.LU = self.backend.factor(self.J, h)
        self.h_lu = h
        self.nlu += 1

    def step(self) -> Step:
        a, y = self.a, self.y
        h = min(self.h, 1.0 - a)
        if 1.0 - a - h < 1e-12:
            h = 1.0 - a
        if self.J is None:
            self.J = self._jacobian(a, y)
            self.jac_fresh = True
        last_error = None
        n_iter = 0
        rejected_before = self.nrejected
        cold_start = False
        while True:
            if h < 1e-14:
                raise last_error or ArithmeticError(f"Radau step size underflow at a = {a:.6g}")
            if self.nrejected - rejected_before > MAX_REJECTIONS:
                # each rejection shrinks h, so this is a step control gone wrong (a state
                # fuzzed into one grew h at every rejection): an error, not a host that hangs
                raise ArithmeticError(f"Radau: no step accepted after {MAX_REJECTIONS} "
                                      f"rejections at a = {a:.6g} (h = {h:.3g})")
            if self.LU is None or self.h_lu != h:
                self._factor(h)
            extrapolate = self.Z_prev is not None and not cold_start
            n_iter = 0
            try:
                ok, Z, rate, err, err_norm, ZE, scale, n_iter, nfev = \
                    self._attempt(h, extrapolate)
                self.nfev += nfev
            except ArithmeticError as exc:
                ok, Z, rate = False, None, None
                last_error = exc
            if not ok and extrapolate and n_iter == 0 and self.cold_restart:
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
                    self.nfev += 1
                    f_err = self.sys.rhs(np.array([a]), (y + err)[None])[0]
                    err2 = self.backend.solve_real(self.LU, f_err + ZE)
                    if np.all(np.isfinite(err2)):
                        err = err2
                        err_norm = _rms(err / scale)
                except ArithmeticError:
                    pass
            safety = 0.9 * (2 * NEWTON_MAXITER + 1) / (2 * NEWTON_MAXITER + 4)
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
        coef = np.empty((len(Z) + 1, len(y)))            # np.vstack's values, without its cost
        coef[0], coef[1:] = y, (Z.T @ self.k["dense_matrix"]).T
        end = self.backend.end_point(a1, y1)
        self.nfev += 1
        step = Step(a, a1, y, y1, coef=coef, end=end)
        self.Z_prev, self.h_prev = Z, h
        self.a, self.y, self.end = a1, y1, end
        self.f = end.slope
        self.nsteps += 1
        # Keep the Jacobian while Newton converges fast (scipy's rule); refresh it otherwise.
        if n_iter > 2 and (rate is None or rate > 1e-3):
            self.J = self._jacobian(a1, y1)
            self.jac_fresh = True
            self.LU = None
        else:
            self.jac_fresh = False
        if factor < 1.2 and self.LU is not None:
            factor = 1.0                                  # keep h, reuse the LU
        self.h = h * factor
        return step

    def scale(self, y0, y1):
        """Error scale per block (b, q, then each extra unknown): rtol times the block's
        largest entry.

        Component-wise scaling would make the tiny high-mode amplitudes set the step and
        force every free oscillation of mode N to be resolved, although they weigh nothing
        in w, F or a; a norm-wise scale per block asks for what the outputs need."""
        scale = np.empty(self.n)
        for block, atol in zip(self.blocks, self.atol_blocks, strict=True):
            top = max(np.abs(y0[block]).max(), np.abs(y1[block]).max())
            scale[block] = max(atol, self.rtol * top)
        return scale

    def extrapolate(self, h):
        """Initial guess for Z from the previous step's collocation polynomial."""
        s = (self.h_prev + h * self.k["nodes"]) / self.h_prev
        Qp = self.Z_prev.T @ self.k["dense_matrix"]          # (n, stages)
        poly = Qp @ s ** self.k["powers"]                     # values at the new stages
        return (poly - self.Z_prev[-1][:, None]).T
