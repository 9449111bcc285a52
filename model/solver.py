"""The time-domain solver: one object advanced to any time, shared by `simulate` and the FMU.

The impact stage (impact.py) is integrated in a from 0 to 1 by the chosen stepper
(integrators.py); the penetration stage (penetration.py) is exact. Outputs at a time t come
from the dense output of the step that covers t, so they never depend on how the caller cut
the interval into output or communication steps.

Dimensionless inside (the paper's scales (2.9)-(2.10)), SI at the interface: `advance_to`
takes seconds and `Snapshot` converts with the cone's scales.
"""

from __future__ import annotations

import copy
import math

import numpy as np
from .cone import Cone, check_positive_int, check_real
from .impact import ImpactSystem, WagnerBreakdown
from .integrators import (DEFAULT_METHOD, DEFAULT_RTOL, METHODS, Step, check_options,
                          make_stepper)
from .penetration import Penetration
from .reference import quasi_static_b
from .tables import N_MAX, get_tables

__all__ = ["Solver", "Snapshot", "SolverError", "WagnerBreakdown", "MODELS", "W_MAX_POINTS"]

MODELS = ("shell", "plate", "quasistatic", "rigid")
W_MAX_POINTS = 401        # points along the generator over which max |w| is taken


class _NoStepper:
    """Stands in for a stepper when the model has a closed form."""
    nsteps = 0
    nlu = 0


class SolverError(ArithmeticError):
    """The integration failed (step-size control, non-finite values)."""


class Snapshot:
    """The state at one instant in SI units; `dimless` keeps the paper's variables."""

    __slots__ = ("t", "stage", "a", "adot", "b", "bdot", "bddot", "F", "B_sing", "dimless")

    def __init__(self, cone: Cone, t, stage, a, adot, b, bdot, bddot, B_sing, f_a,
                 K_alpha_b, gamma):
        self._fill(stage, B_sing, _to_si(cone, t, a, adot, b, bdot, bddot, B_sing, f_a),
                   dict(t=t, a=a, adot=adot, b=b, bdot=bdot, bddot=bddot, B=B_sing,
                        K_alpha_b=K_alpha_b, gamma=gamma))

    def _fill(self, stage, B_sing, si, dimless):
        self.t, self.a, self.adot, self.b, self.bdot, self.bddot, self.F = si
        self.stage, self.B_sing, self.dimless = stage, B_sing, dimless

    @classmethod
    def many(cls, cone: Cone, t, stage, a, adot, b, bdot, bddot, B_sing, f_a, K_alpha_b,
             gamma) -> list:
        """One Snapshot per time from arrays: t, a, adot, B_sing of shape (K,) (or one value
        for all), b, bdot, bddot, K_alpha_b of shape (K, N), f_a (K, N) or one (N,).

        What `Snapshot(...)` does for each time, with the conversion to SI done once over
        the arrays: sampling many times would otherwise spend more on it than on the
        physics. The same operations per element, so the values are those of one by one."""
        t = np.asarray(t, dtype=float)
        K = len(t)
        a, adot, B_sing = (np.broadcast_to(np.asarray(x, dtype=float), (K,))
                           for x in (a, adot, B_sing))
        si = [x.tolist() if x.ndim == 1 else list(x)                    # one item per time
              for x in _to_si(cone, t, a, adot, b, bdot, bddot, B_sing, f_a)]
        dimless = zip(t.tolist(), a.tolist(), adot.tolist(), list(b), list(bdot), list(bddot),
                      B_sing.tolist(), list(K_alpha_b), strict=True)
        out = []
        new = object.__new__
        for (tk, ak, adk, bk, bdk, bddk, Bk, Kbk), *si_k in zip(dimless, *si, strict=True):
            snap = new(cls)
            snap._fill(stage, Bk, si_k, dict(t=tk, a=ak, adot=adk, b=bk, bdot=bdk, bddot=bddk,
                                              B=Bk, K_alpha_b=Kbk, gamma=gamma))
            out.append(snap)
        return out


def _to_si(cone: Cone, t, a, adot, b, bdot, bddot, B_sing, f_a):
    """t, a, adot, b, bdot, bddot and the force in SI units, for one time (scalars and (N,))
    or for K at once ((K,) and (K, N)): the same expression serves both."""
    T_sc, R, V = cone.T_sc, cone.R, cone.V
    if np.ndim(bddot) == 1:
        bddot_f = bddot @ f_a
    else:                        # one dot product per time, as for one time
        bddot_f = np.matmul(bddot[:, None, :], np.asarray(f_a)[..., :, None])[:, 0, 0]
    # Exact force F = 2 pi (a B + sum b''_n f_n(a)) (NOTES), scale rho V^2 R^2 / sin(beta).
    F = 2 * math.pi * (a * B_sing + bddot_f) * cone.F_scale
    return (t * T_sc, a * R, adot * R / T_sc, b * cone.w_scale, bdot * V, bddot * V / T_sc, F)


class Solver:
    """Advance the water entry of `cone` to any time.

    method: one of METHODS ("radau13", Radau IIA of order 13, by default; "radau9", "radau"
    (orders 9 and 5); "paper-rk4" takes `da`; scipy's "RK45",
    "DOP853", "Radau", "BDF", "LSODA" take `rtol`). model: "shell" (the paper's cone),
    "plate" (Scolan's model: delta = 0), "quasistatic" (the rigid cone's load on the static
    shell, no inertia) or "rigid" (closed form, b = 0); the last two need no integration.

    Every argument is checked up front, rtol, atol and da whichever method uses them: a
    non-number (bools included) raises TypeError, a number out of range ValueError, each
    naming the parameter, its value and the allowed range.
    """

    def __init__(self, cone: Cone, n_modes: int = 20, method: str = DEFAULT_METHOD,
                 rtol: float = DEFAULT_RTOL, atol: float | None = None, da: float = 1e-4,
                 model: str = "shell"):
        if not isinstance(cone, Cone):
            raise TypeError(f"cone must be a model.Cone, got {type(cone).__name__}")
        self.n_modes = check_positive_int("n_modes", n_modes, 1, N_MAX)
        if not isinstance(method, str) or method not in METHODS:
            raise ValueError(f"method must be one of {sorted(METHODS)}, got {method!r}")
        if not isinstance(model, str) or model not in MODELS:
            raise ValueError(f"model must be one of {MODELS}, got {model!r}")
        options = check_options(rtol=rtol, atol=atol, da=da)     # all, whichever method
        self.cone, self.method, self.model = cone, method, model
        self.tables = get_tables(self.n_modes, cone.nu)
        self.delta = 0.0 if model == "plate" else cone.delta
        self.alpha, self.gamma = cone.alpha, cone.gamma
        self.system = ImpactSystem(self.tables, self.alpha, self.gamma, self.delta)
        self._options = options
        self.closed_form = model in ("quasistatic", "rigid")
        self.t_star = None                   # end of the impact stage (dimensionless)
        if self.closed_form:
            self.method = "closed-form"
            self.stepper = _NoStepper()
            self.t_star = math.pi / 4                  # rigid-cone wetting time
        else:
            self.stepper = make_stepper(method, self.system, np.zeros(2 * self.n_modes),
                                        **self._options)
        self.step = None                     # the last accepted step (dense output)
        self.t_step_start = 0.0              # dimensionless time at the last step's start
        self.t_step_end = 0.0                # dimensionless time reached by the steps
        self.penetration = None
        self.status = "running"
        self.message = ""

    # ----------------------------------------------------------- counters
    @property
    def nfev(self):
        return self.system.nfev

    @property
    def njev(self):
        return self.system.njev

    @property
    def nsteps(self):
        return self.stepper.nsteps

    @property
    def nlu(self):
        return getattr(self.stepper, "nlu", 0)

    @property
    def t(self) -> float:
        """time [s] up to which the solution is known"""
        return math.inf if self.penetration is not None else self.t_step_end * self.cone.T_sc

    # ------------------------------------------------------------- advance
    def advance_to(self, t: float) -> Snapshot:
        """Integrate up to time t [s] (t >= 0) and return the state there."""
        t = check_real("t", t, "(a finite time >= 0 s)")
        if not (math.isfinite(t) and t >= 0):
            raise ValueError(f"t must be a finite time >= 0 s, got {t!r}")
        self._check_alive()
        tau = t / self.cone.T_sc
        if self.closed_form:
            return self._closed_form_snapshot(tau)
        self._check_forward(t, tau)
        self._step_until(tau)
        return self._snapshot(tau)

    def sample(self, times) -> list:
        """Integrate through the sorted times [s] (1-D, finite, >= 0, non-decreasing) and
        return one Snapshot per time: `[advance_to(t) for t in times]` to rounding, at a
        fraction of its cost.

        The steps are the ones advance_to takes (the same `_step_until`) and each time is read
        from the step that covers it, as advance_to would; only the conversion of the times
        into states is batched: the root t(a) = tau (3.20) for all the impact-stage times
        together (`_wetted_radii`), then `ImpactSystem.kinematics_many` and
        `Penetration.states` over all of them, in chunks that bound the memory (the steps
        covering some time are kept until then). Every time is computed from its own values
        only, so how the caller groups the times into calls does not change the results."""
        t = self._check_times(times)
        self._check_alive()
        tau = t / self.cone.T_sc
        if self.closed_form:
            return [self._closed_form_snapshot(x) for x in tau.tolist()]
        if len(tau) == 0:
            return []
        self._check_forward(float(t[0]), float(tau[0]))
        # Step through the times; `groups` remembers, per step that covers some of them, the
        # step, t at its two ends (a step starts where the last one ended, at t_step_start)
        # and the slice of times it covers; the times from i on lie in the penetration stage.
        groups, i = [], 0
        while i < len(tau):
            self._step_until(float(tau[i]))
            if self.penetration is None:                 # tau[i] <= t_step_end
                j = max(i, int(np.searchsorted(tau, self.t_step_end, side="right")))
            else:                                        # before t*: the last step, clamped
                j = max(i, int(np.searchsorted(tau, self.t_star, side="left")))
            if j > i:
                groups.append((self.step, self.t_step_start, self.t_step_end, i, j))
            i = j
            if self.penetration is not None:
                break
        return self._impact_snapshots(tau[:i], groups) + self._penetration_snapshots(tau[i:])

    @staticmethod
    def _check_times(times) -> np.ndarray:
        t = np.asarray(times)
        if t.dtype.kind not in "iuf":
            raise TypeError(f"times must hold real numbers (times >= 0 s), got an array of "
                            f"dtype {t.dtype}")
        t = t.astype(float)
        if t.ndim != 1:
            raise ValueError(f"times must be a 1-D array of times in s, got shape {t.shape}")
        bad = ~np.isfinite(t) | ~(t >= 0)
        if np.any(bad):
            k = int(np.flatnonzero(bad)[0])
            raise ValueError(f"times must hold finite times >= 0 s, got {float(t[k])!r} at "
                             f"index {k}")
        if np.any(np.diff(t) < 0):
            k = int(np.flatnonzero(np.diff(t) < 0)[0])
            raise ValueError(f"times must be sorted in increasing order, got times[{k}] = "
                             f"{float(t[k])!r} > times[{k + 1}] = {float(t[k + 1])!r}")
        return t

    def _check_alive(self):
        if self.status == "failed":
            raise SolverError(f"the solver failed earlier: {self.message}")

    def _check_forward(self, t: float, tau: float):
        """The steps before the last one are gone: only times from its start on are known."""
        if self.step is not None and tau < self.t_step_start * (1 - 1e-14):
            raise ValueError(f"t = {t} s lies before the last step (t >= "
                             f"{self.t_step_start * self.cone.T_sc} s): the solver only moves "
                             "forward; restore a saved state or create a new Solver to go back")

    def _step_until(self, tau: float):
        """Take steps until the last one covers tau (t_step_end >= tau) or the impact stage is
        over. The one place where a stepping failure becomes the solver's status and
        message, for advance_to and sample alike."""
        try:
            while self.penetration is None and (self.step is None or tau > self.t_step_end):
                self._take_step()
        except WagnerBreakdown as exc:
            self.status = "failed"
            t_s = "" if exc.t is None else f" (t = {exc.t * self.cone.T_sc:.6g} s)"
            self.message = f"{exc}{t_s}"
            raise WagnerBreakdown(self.message, exc.a, exc.t) from None
        except SolverError as exc:
            self.status, self.message = "failed", str(exc)
            raise
        except ArithmeticError as exc:
            raise self._diagnose(exc) from exc
        except np.linalg.LinAlgError as exc:    # e.g. M = I + gamma S numerically singular
            self.status, self.message = "failed", (
                f"integration failed: {exc} (alpha = {self.alpha:.3g}, gamma = {self.gamma:.3g}, "
                f"delta = {self.delta:.3g}: the inputs are too far apart in magnitude)")
            raise SolverError(self.message) from exc

    def _take_step(self):
        step = self.stepper.step()
        if not np.all(np.isfinite(step.y1)):
            raise SolverError(f"non-finite state at a/R = {step.a1:.6g} ({self.method})")
        t1 = self.system.kinematics(step.a1, step.y1, check=True).t  # raises WagnerBreakdown
        if t1 <= self.t_step_end - 1e-15:
            raise WagnerBreakdown(f"time decreased along the impact stage at a/R = "
                                  f"{step.a1:.6g}: the Wagner condition has broken down",
                                  step.a1, t1)
        self.t_step_start = self.t_step_end
        self.step, self.t_step_end = step, t1
        if step.a1 >= 1.0:
            self._start_penetration(step.y1)

    def _diagnose(self, exc):
        """The stepper gave up (step-size underflow): near a vanishing term of (3.37) that is
        the Wagner breakdown ahead of the last accepted state, otherwise a solver failure."""
        a, y = self.stepper.a, self.stepper.y
        k = self.system.kinematics(a, y, check=False)
        t = k.t * self.cone.T_sc
        detail = (f"at a/R = {a:.6f}, t = {t:.6g} s: 1 - Q.db/dt = {k.num:.3g}, "
                  f"pi/4 + Q'.b = {k.den:.3g}")
        self.status = "failed"
        if min(k.num, k.den) < 0.05:
            self.message = (f"Wagner condition (3.37) breaks down just after {detail}: the "
                            f"contact-line speed becomes infinite or negative ({exc})")
            return WagnerBreakdown(self.message, a, k.t)
        self.message = f"integration failed ({self.method}) {detail}: {exc}"
        return SolverError(self.message)

    def _start_penetration(self, y_star):
        k = self.system.kinematics(1.0, y_star)
        self.t_star = k.t
        self.penetration = Penetration(self.tables, self.alpha, self.gamma, self.delta,
                                       k.t, k.b, k.bdot)

    def _time(self, a, y):
        return self.system.time(a, y[:self.n_modes])

    # -------------------------------------------------------------- output
    def _a_at(self, tau: float) -> float:
        """The wetted radius at time tau inside the current step: t(a) = tau by (3.20).

        t(a) is smooth and increasing on a step, so a safeguarded secant iteration from the
        step ends converges in a few evaluations; bisection keeps it inside the bracket."""
        step = self.step
        a_lo, a_hi = step.a0, step.a1
        t_lo, t_hi = self._time(a_lo, step.y0) - tau, self.t_step_end - tau
        if t_hi <= 0:
            return a_hi
        if t_lo >= 0:
            return a_lo
        for _ in range(60):
            a = a_lo - t_lo * (a_hi - a_lo) / (t_hi - t_lo)
            if not (a_lo < a < a_hi):
                a = 0.5 * (a_lo + a_hi)
            g = self._time(a, step.y(a)) - tau
            if g == 0 or a_hi - a_lo < 4e-16 * max(1.0, a):
                return a
            if g < 0:
                a_lo, t_lo = a, g
            else:
                a_hi, t_hi = a, g
            if abs(g) < 1e-15 * max(1.0, abs(tau)):
                return a
        return a

    def _snapshot(self, tau: float) -> Snapshot:
        N = self.n_modes
        if self.penetration is not None and tau >= self.t_star:
            b, bdot, bddot = self.penetration.state(tau)
            f1 = self.tables.hydro.f1
            return Snapshot(self.cone, tau, 2, 1.0, 0.0, b, bdot, bddot, 0.0, f1,
                            self.system.K_alpha @ b, self.gamma)
        a = self._a_at(tau)
        y = self.step.y(a)
        k = self.system.with_acceleration(self.system.kinematics(a, y, check=False))
        B_sing = 2.0 / math.pi * a * k.adot * k.num                 # (3.40)
        return Snapshot(self.cone, tau, 1, a, k.adot, y[:N], k.bdot, k.bddot,
                        B_sing, k.f, self.system.K_alpha @ y[:N], self.gamma)

    def _wetted_radii(self, tau: np.ndarray, groups: list):
        """a and y(a) at the impact-stage times tau, each inside the step that covers it
        (`groups`, from sample): t(a) = tau by (3.20) for all the times at once.

        `_a_at` does this for one time. Here each iteration moves all the unresolved times
        together, with one vectorised Q look-up and one dense-output evaluation over all the
        steps (`Step.y_each`): a safeguarded secant from the step's ends, through the last two
        iterates while it stays inside the bracket, false position on the bracket otherwise
        (bisection if that stalls too). A time stops on its own residual, step and bracket,
        so its result does not depend on the other times sampled with it."""
        N, K = self.n_modes, len(tau)
        lo, hi, g_lo, g_hi = (np.empty(K) for _ in range(4))
        for step, t0, t1, i, j in groups:
            lo[i:j], hi[i:j] = step.a0, step.a1
            g_lo[i:j], g_hi[i:j] = t0 - tau[i:j], t1 - tau[i:j]
        dense = Step.y_each([g[0] for g in groups], [g[3] for g in groups] + [K])
        a = np.where(g_hi <= 0, hi, lo)                  # at or past an end: as _a_at
        Y = dense(np.arange(K), a)
        prev_a, prev_g, cur_a, cur_g = lo.copy(), g_lo.copy(), hi.copy(), g_hi.copy()
        act = np.flatnonzero((g_hi > 0) & (g_lo < 0))
        eps = np.finfo(float).eps
        Q_many = self.tables.hydro.Q_many
        for _ in range(60):
            if len(act) == 0:
                break
            lo_k, hi_k = lo[act], hi[act]
            with np.errstate(divide="ignore", invalid="ignore"):
                x = cur_a[act] - cur_g[act] * (cur_a[act] - prev_a[act]) / \
                    (cur_g[act] - prev_g[act])
                fp = lo_k - g_lo[act] * (hi_k - lo_k) / (g_hi[act] - g_lo[act])
            x = np.where((x > lo_k) & (x < hi_k), x,
                         np.where((fp > lo_k) & (fp < hi_k), fp, 0.5 * (lo_k + hi_k)))
            Yx = dense(act, x)
            g = 0.25 * math.pi * x + (Yx[:, :N] * Q_many(x)).sum(axis=1) - tau[act]
            a[act], Y[act] = x, Yx
            below, above = g < 0, g > 0
            lo[act[below]], g_lo[act[below]] = x[below], g[below]
            hi[act[above]], g_hi[act[above]] = x[above], g[above]
            step_size = np.abs(x - cur_a[act])
            prev_a[act], prev_g[act] = cur_a[act], cur_g[act]
            cur_a[act], cur_g[act] = x, g
            done = (np.abs(g) <= 2 * eps * tau[act]) | (step_size <= 2 * eps * x) | \
                (hi[act] - lo[act] <= 4 * eps * x)
            act = act[~done]
        return a, Y

    def _chunks(self, K: int):
        """Slices of at most a few thousand times: the batched tables and solves allocate
        about (3 N^2 + 128 N) floats per time, kept to some 30 MB at once."""
        N = self.n_modes
        size = max(1, 4_000_000 // (3 * N * N + 128 * N + 512))
        return (slice(i, min(i + size, K)) for i in range(0, K, size))

    def _impact_snapshots(self, tau: np.ndarray, groups: list) -> list:
        """Snapshots at the impact-stage times tau, as `_snapshot` makes them one by one."""
        if len(tau) == 0:
            return []
        N, cone, gamma = self.n_modes, self.cone, self.gamma
        a_all, Y_all = self._wetted_radii(tau, groups)
        out = []
        for c in self._chunks(len(tau)):
            a, Y = a_all[c], Y_all[c]
            k = self.system.kinematics_many(a, Y)
            B_sing = 2.0 / math.pi * a * k.adot * k.num                 # (3.40)
            out += Snapshot.many(cone, tau[c], 1, a, k.adot, Y[:, :N], k.bdot, k.bddot, B_sing,
                                 k.f, k.K_alpha_b, gamma)
        return out

    def _penetration_snapshots(self, tau: np.ndarray) -> list:
        """Snapshots at the times tau >= t*, as `_snapshot` makes them one by one."""
        out = []
        f1, cone, gamma = self.tables.hydro.f1, self.cone, self.gamma
        for c in self._chunks(len(tau)):
            b, bdot, bddot = self.penetration.states(tau[c])
            Kb = np.matmul(self.system.K_alpha, b[..., None])[..., 0]      # as _snapshot
            out += Snapshot.many(cone, tau[c], 2, 1.0, 0.0, b, bdot, bddot, 0.0, f1, Kb, gamma)
        return out

    def _closed_form_snapshot(self, tau: float) -> Snapshot:
        """Rigid cone a = 4t/pi, B = 8a/pi^2 (3.43); quasi-static b under that load."""
        N = self.n_modes
        zero = np.zeros(N)
        if tau >= math.pi / 4:
            return Snapshot(self.cone, tau, 2, 1.0, 0.0, zero, zero, zero, 0.0,
                            self.tables.hydro.f1, zero, self.gamma)
        a = 4.0 * tau / math.pi
        b = zero
        if self.model == "quasistatic":
            b = quasi_static_b(self.tables, self.alpha, self.gamma, self.delta, a)
        f_a = self.tables.hydro.f(a)
        return Snapshot(self.cone, tau, 1, a, 4.0 / math.pi, b, zero, zero,
                        8.0 * a / math.pi**2, f_a, self.system.K_alpha @ b, self.gamma)

    # ------------------------------------------------------------ structure
    def strain_operators(self, x_rel) -> dict:
        """Maps from b [m] to the strains (2.19)-(2.20) at x/R = x_rel in (0, 1], each an
        (N, X) array: strain = b @ op (tension positive, NOTES erratum 3)."""
        ops = self.tables.mode_integrals(x_rel).strain_operators(self.delta)
        scale = self.cone.strain_scale / self.cone.w_scale
        return {k: v * scale for k, v in ops.items()}

    def deflection_operator(self, x_rel) -> np.ndarray:
        """psi_n(x/R), (N, X): w = b @ op with b in metres."""
        return self.tables.psi(np.asarray(x_rel, dtype=float))

    # --------------------------------------------------------------- state
    def get_state(self) -> dict:
        """Everything needed to continue from here (picklable for the built-in methods)."""
        return {"stepper": copy.deepcopy(self._stepper_data()), "step": copy.deepcopy(self.step),
                "t_step_start": self.t_step_start, "t_step_end": self.t_step_end,
                "t_star": self.t_star,
                "penetration": copy.deepcopy(self.penetration), "status": self.status,
                "message": self.message, "nfev": self.system.nfev, "njev": self.system.njev}

    def set_state(self, state: dict) -> None:
        self._restore_stepper(copy.deepcopy(state["stepper"]))
        self.step = copy.deepcopy(state["step"])
        self.t_step_end, self.t_star = state["t_step_end"], state["t_star"]
        self.t_step_start = state["t_step_start"]
        self.penetration = copy.deepcopy(state["penetration"])
        self.status, self.message = state["status"], state["message"]
        self.system.nfev, self.system.njev = state["nfev"], state["njev"]

    def _stepper_data(self):
        data = dict(self.stepper.__dict__)
        data.pop("sys", None)
        if "solver" in data:                   # scipy: its closures hold the system
            data["solver"] = self.stepper.solver
        return data

    def _restore_stepper(self, data):
        data["sys"] = self.system
        self.stepper.__dict__.update(data)
