"""The time-domain solver: one object advanced to any time, shared by `simulate` and the FMU.

The impact stage (dynamics/impact.py) is integrated in a from 0 to 1 by the chosen stepper
(integrate/); the penetration stage (dynamics/penetration.py) is exact. Outputs at a time t
come from the dense output of the step that covers t, so they never depend on how the caller
cut the interval into output or communication steps.

Dimensionless inside (the paper's scales (2.9)-(2.10)), SI at the interface: `sample` and
`states`, `sample` and `advance_to` take seconds and return `States` (arrays), a list of
`Snapshot`s or one, converted with the cone's scales. One path serves them all:
`advance_to(t)` is `states([t])[0]`.
"""

from __future__ import annotations

import bisect
import copy
import math
from collections.abc import Sequence

import numpy as np

from .core import statedata
from .core.checks import check_positive_int, check_real, check_times
from .core.cone import Cone
from .core.tables import N_MAX, get_tables
from .dynamics import loads
from .dynamics.impact import ImpactSystem
from .dynamics.motion import ConstantSpeed, Motion, MotionError
from .dynamics.penetration import penetration
from .dynamics.rigid import rigid_contact_end, rigid_motion
from .dynamics.wagner import WagnerBreakdown
from .integrate import (DEFAULT_METHOD, DEFAULT_RTOL, METHODS, Step, check_options,
                        make_stepper, restartable)
from .integrate.kernel import OutputKernel
from .integrate.state_data import (step_from_data, step_to_data, stepper_from_data,
                                   stepper_to_data)

__all__ = ["Solver", "States", "Snapshot", "SolverError", "WagnerBreakdown", "MODELS",
           "W_MAX_POINTS"]

MODELS = ("shell", "plate", "quasistatic", "rigid")
W_MAX_POINTS = 401        # points along the generator over which max |w| is taken
_EPS = float(np.finfo(float).eps)


class SolverError(ArithmeticError):
    """The integration failed (step-size control, non-finite values)."""


class Snapshot:
    """The state at one instant in SI units; `dimless` keeps the paper's variables."""

    __slots__ = ("t", "stage", "a", "adot", "b", "bdot", "bddot", "F", "B_sing", "V", "z",
                 "acc", "m_added", "m_interface", "P_fe", "dimless")


class States(Sequence):
    """The states at K instants, as arrays: t, stage (0 before contact, 1 impact, 2
    penetration), a, adot, F, B_sing, V (body speed, down), z (vertex depth below the
    undisturbed surface), acc (dV/dt), m_added (K,) and b, bdot, bddot (K, N) in SI units,
    `dimless` the same in the paper's scales (with K b / alpha); indexing gives one
    Snapshot.

    m_added is the water's added mass 4 rho a^3 / 3 (M10); m_interface the mass the body
    feels at an instant, d(F + dP_e/dt)/dV' at a fixed state (M41): the water's less the part
    of the shell that its modes keep from following the body, m_a - (2 pi / gamma) e.M^-1 e
    (e = P - gamma f) in units of rho R^3, negative where the wet modes carry more than
    the water's added mass (the paper's cases 1 and 2 throughout); m_added for the rigid
    and quasi-static models. P_fe [kg m/s] is the water's and the shell's elastic momentum
    (loads.momentum: M V + P_fe changes by the weight M g alone, (M34)), with P the modes'
    moments int psi_n r dr (M18)."""

    def __init__(self, cone: Cone, gamma: float, dimless: dict, P: np.ndarray):
        d = self.dimless = dimless
        T_sc, R, V = cone.T_sc, cone.R, cone.V
        self.gamma = gamma
        self.stage = d["stage"]
        self.t, self.a, self.adot = d["t"] * T_sc, d["a"] * R, d["adot"] * R / T_sc
        self.b, self.bdot, self.bddot = d["b"] * cone.w_scale, d["bdot"] * V, d["bddot"] * V / T_sc
        self.B_sing = d["B"]
        self.V, self.z, self.acc = d["v"] * V, d["z"] * cone.w_scale, d["vdot"] * V / T_sc
        rho_R3 = cone.rho * R**3
        wet = (d["stage"] > 0) * rho_R3
        m_a = loads.added_mass(d["a"])
        self.m_added = m_a * wet
        self.m_interface = (m_a - (2 * math.pi / gamma) * d["eu"]) * wet
        self.F = loads.force(d["a"], d["B"], d["bddot"], d["f"],
                             None if d.get("moving") is None else d["vdot"], m_a) * cone.F_scale
        self.P_fe = loads.momentum(d["a"], d["v"], d["bdot"], d["f"], P, gamma, m_a) * \
            (rho_R3 * V)

    def __len__(self):
        return len(self.t)

    def __getitem__(self, i):
        if isinstance(i, slice):
            raise TypeError("States are indexed by position, one Snapshot at a time")
        s = Snapshot()
        # x.item(i): the Python number in one call (float(x[i]) makes a numpy scalar first)
        s.t, s.a, s.adot, s.F = self.t.item(i), self.a.item(i), self.adot.item(i), \
            self.F.item(i)
        s.stage, s.B_sing = int(self.stage.item(i)), self.B_sing.item(i)
        s.b, s.bdot, s.bddot = self.b[i], self.bdot[i], self.bddot[i]
        s.V, s.z, s.acc, s.m_added = self.V.item(i), self.z.item(i), self.acc.item(i), \
            self.m_added.item(i)
        s.m_interface, s.P_fe = self.m_interface.item(i), self.P_fe.item(i)
        d = self.dimless
        s.dimless = {"t": d["t"].item(i), "a": d["a"].item(i), "adot": d["adot"].item(i),
                     "b": d["b"][i], "bdot": d["bdot"][i], "bddot": d["bddot"][i],
                     "B": d["B"].item(i), "K_alpha_b": d["K_alpha_b"][i], "gamma": self.gamma}
        return s

    @staticmethod
    def join(parts: list, cone: Cone, gamma: float, moving: bool, P: np.ndarray) -> "States":
        """The states of consecutive pieces (dicts of dimensionless arrays) as one."""
        if len(parts) == 1:                 # one output time (an FMU step): nothing to join
            d = dict(parts[0])
        else:
            d = {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if k != "moving"}
        d["moving"] = True if moving else None
        return States(cone, gamma, d, P)


def _spans(groups, start: int, K: int):
    """The groups (step, t at its two ends, slice i:j of the sampled times) that cover some of
    the K times from index `start` on, their slices made relative to `start`."""
    for step, t0, t1, i, j in groups:
        i, j = max(i - start, 0), min(j - start, K)
        if j > i:
            yield step, t0, t1, i, j


def _no_restart(method: str, where: str) -> str:
    """The error for a method whose stepper cannot start again where a step is cut short."""
    return (f"method must restart the integration at {where}, which {method!r} cannot: use "
            f"one of {sorted(m for m in METHODS if restartable(m))}")


def _counter(name):
    """The stepper's counter `name` (0 for the closed forms), as a property of the Solver."""
    return property(lambda self: 0 if self.stepper is None else getattr(self.stepper, name),
                    doc=f"the stepper's {name}")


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
                 model: str = "shell", motion: Motion | None = None, z0: float = 0.0):
        if not isinstance(cone, Cone):
            raise TypeError(f"cone must be a model.Cone, got {type(cone).__name__}")
        if motion is None:
            motion = ConstantSpeed()
        if not isinstance(motion, Motion):
            raise TypeError("motion must be model.ConstantSpeed(), model.PrescribedSpeed(...) "
                            f"or model.FreeDrop(...), got {type(motion).__name__}")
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
        self.motion = motion.bind(cone, z0)
        self.moving = self.motion.varies
        self.system = ImpactSystem(self.tables, self.alpha, self.gamma, self.delta,
                                   self.motion)
        self.closed_form = model in ("quasistatic", "rigid")
        # the impact stage's output times in C where the kernel is loaded (numpy otherwise)
        self._output = None if self.closed_form else OutputKernel.for_system(self.system)
        self.t_star = None                   # end of the impact stage (dimensionless)
        self.stepper = None
        self._options = options
        if self.closed_form:
            if self.motion.is_input:
                raise ValueError(f"model {model!r} needs the whole motion in advance, not an "
                                 "input speed")
            self.method = "closed-form"
            self.t_star = rigid_contact_end(self.motion)        # rigid-cone wetting time
        elif self.motion.is_input and not restartable(method):
            raise ValueError(_no_restart(method, "the end of every interval of an input speed"))
        self.step = None                     # the last accepted step (dense output)
        self.t_step_start = self.t_step_end = 0.0    # dimensionless times of the last step
        self.penetration = None
        self._eu1 = None                     # e.M^-1 e at a = 1 (M41), made when first asked
        self._stepper_template = None        # a fresh stepper, what set_state_data checks against
        self._start()
        self.status = "running"
        self.message = ""

    def _start(self):
        """The stepper, from first contact on (an input speed tells when that is only as it
        comes: until then every time is before contact)."""
        m = self.motion
        if self.closed_form or self.stepper is not None or m.t_contact is None \
                or m.v_contact is None:
            return
        self.stepper = self._new_stepper()
        self.t_step_start = self.t_step_end = m.t_contact

    def _new_stepper(self):
        """A stepper at first contact (the motion's t_contact and v_contact known)."""
        m = self.motion
        return make_stepper(self.method, self.system,
                            self.system.initial_state(m.t_contact, m.v_contact), **self._options)

    # ----------------------------------------------------------- counters
    nfev, njev, nsteps, nlu = (_counter(name) for name in ("nfev", "njev", "nsteps", "nlu"))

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
        return self._states(np.array([t]))[0]

    def sample(self, times) -> list:
        """Integrate through the sorted times [s] and return one Snapshot per time: `states`
        as a list."""
        return list(self.states(times))

    def states(self, times) -> States:
        """Integrate through the sorted times [s] (1-D, finite, >= 0, non-decreasing) and
        return the states there as arrays (indexing them gives one Snapshot per time).

        Each time is read from the step that covers it; the conversion of the times into
        states is batched: the root t(a) = tau (3.20) for all the impact-stage times together
        (`_wetted_radii`), then the kinematics and the penetration stage over all of them
        (with the compiled kernel the root and the kinematics of every impact-stage time are
        one C call, `_compiled_states`), in chunks that bound the memory (the steps covering
        some time are kept until then).
        Every time is computed from its own values only, so how the caller groups the times
        into calls does not change the results."""
        return self._states(check_times(times))

    def _states(self, t: np.ndarray) -> States:
        """`states` of times already checked (advance_to checks its one time itself: an FMU
        step's share of the array checks was 13 % of its CPU)."""
        if self.status == "failed":
            raise SolverError(f"the solver failed earlier: {self.message}")
        tau = t / self.cone.T_sc
        horizon = self.motion.horizon
        if len(tau) and tau[-1] > horizon * (1 + 1e-12):
            given = "input speed given so far" if self.motion.is_input else \
                "prescribed speed's last sample"
            raise MotionError(f"t = {float(t[-1])!r} s lies past the {given} "
                              f"(t = {horizon * self.cone.T_sc!r} s)")
        if self.closed_form or len(tau) == 0:
            return States.join([self._closed_form_states(tau)], self.cone, self.gamma,
                               self.moving, self.system.P)
        if self.step is not None and tau[0] < self.t_step_start * (1 - 1e-14):
            raise ValueError(f"t = {float(t[0])} s lies before the last step (t >= "
                             f"{self.t_step_start * self.cone.T_sc} s): the solver only moves "
                             "forward; restore a saved state or create a new Solver to go back")
        self._start()
        # Before contact: the body moves alone. Then step through the times; `groups`
        # remembers, per step that covers some of them, the step, t at its two ends (a step
        # starts where the last one ended, at t_step_start) and the slice of times it covers;
        # the times from i on lie in the penetration stage.
        t_c = math.inf if self.stepper is None else self.motion.t_contact
        # bisect, not np.searchsorted: the same index on sorted times, at a fraction of the
        # cost for the one time of an FMU step
        i0 = bisect.bisect_left(tau, t_c)
        groups, i = [], i0
        while i < len(tau):
            self._step_until(float(tau[i]))
            if self.penetration is None:                 # tau[i] <= t_step_end
                j = max(i, bisect.bisect_right(tau, self.t_step_end))
            else:                                        # before t*: the last step, clamped
                j = max(i, bisect.bisect_left(tau, self.t_star))
            if j > i:
                groups.append((self.step, self.t_step_start, self.t_step_end, i, j))
            i = j
            if self.penetration is not None:
                break
        parts = [self._air_states(tau[:i0])] if i0 else []
        if i > i0:
            parts += [self._impact_states(tau[i0:i][c], groups, i0 + c.start)
                      for c in self._chunks(i - i0)]
        parts += [self._penetration_states(tau[i:][c]) for c in self._chunks(len(tau) - i)]
        return States.join(parts, self.cone, self.gamma, self.moving, self.system.P)

    def _step_until(self, tau: float):
        """Take steps until the last one covers tau (t_step_end >= tau) or the impact stage is
        over. The one place where a stepping failure becomes the solver's status and
        message."""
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
        if not np.isfinite(step.y1).all():
            raise SolverError(f"non-finite state at a/R = {step.a1:.6g} ({self.method})")
        if step.end.t > self.motion.horizon:
            step = self._truncate(step, self.motion.horizon)
        t1 = self.system.checked(step.end).t                 # raises WagnerBreakdown
        if t1 <= self.t_step_end - 1e-15:
            raise WagnerBreakdown(f"time decreased along the impact stage at a/R = "
                                  f"{step.a1:.6g}: the Wagner condition has broken down",
                                  step.a1, t1)
        self.t_step_start = self.t_step_end
        self.step, self.t_step_end = step, t1
        if step.a1 >= 1.0:
            k = self.system.kinematics(np.array([1.0]), step.y1[None])
            self.t_star = t1
            self.penetration = penetration(self.tables, self.alpha, self.gamma, self.delta,
                                           t1, k.b[0], k.bdot[0], np.ravel(k.v)[0],
                                           k.z[0], self.system.motion)

    def _truncate(self, step, t_end):
        """The part of `step` up to t = t_end (the end of the input speed given so far): its
        dense output restricted to [a0, a*] with t(a*) = t_end, and the stepper restarted at
        a* (the speed goes on from there with the next input). a* is the output's root of
        (3.20) in the step (`_wetted_radius`), then the first float at or above it with
        t(a*) >= t_end, so that the step covers t_end and the next output there takes no
        further step."""
        if not restartable(self.method):
            raise SolverError(_no_restart(self.method, "the speed's last sample, t = "
                                          f"{t_end * self.cone.T_sc!r} s"))
        time = self.system.time
        a_star, Y = self._wetted_radius(t_end, step, self.t_step_end - t_end,
                                        step.end.t - t_end)
        for _ in range(64):
            if float(time(np.array([a_star]), Y)[0]) >= t_end or a_star >= step.a1:
                break
            a_star = min(math.nextafter(a_star, math.inf), step.a1)
            Y = step.y_many([a_star])
        y_star = Y[0]
        sigma = (a_star - step.a0) / (step.a1 - step.a0)
        coef = step.coef * (sigma ** np.arange(len(step.coef)))[:, None]
        end = self.stepper.restart(a_star, y_star)    # the Point there, in C with the kernel
        return Step(step.a0, a_star, step.y0, y_star, coef=coef, end=end)

    def _diagnose(self, exc):
        """The stepper gave up (step-size underflow): near a vanishing term of (3.37) that is
        the Wagner breakdown ahead of the last accepted state, otherwise a solver failure."""
        a = self.stepper.a
        p = self.system.point(a, self.stepper.y)
        numerator = "v - Q.db/dt" if self.moving else "1 - Q.db/dt"
        detail = (f"at a/R = {a:.6f}, t = {p.t * self.cone.T_sc:.6g} s: {numerator} = "
                  f"{p.num:.3g}, pi/4 + Q'.b = {p.den:.3g}")
        self.status = "failed"
        if min(p.num, p.den) < 0.05:
            why = "the contact-line speed becomes infinite or negative"
            if self.moving:
                v = float(np.ravel(self.system.kinematics(np.array([a]),
                                                          self.stepper.y[None]).v)[0])
                why += f"; the body's speed is {v * self.cone.V:.6g} m/s"
                if v <= 0:
                    why += " (a body that stops or rises: the contact line would recede)"
            self.message = (f"Wagner condition (3.37) breaks down just after {detail}: "
                            f"{why} ({exc})")
            return WagnerBreakdown(self.message, a, p.t)
        self.message = f"integration failed ({self.method}) {detail}: {exc}"
        return SolverError(self.message)

    # -------------------------------------------------------------- output
    def _wetted_radii(self, tau: np.ndarray, groups: list, start: int):
        """a and y(a) at the impact-stage times tau (the times from index `start` of the
        sampled ones), each inside the step that covers it (`groups`): t(a) = tau by (3.20)
        for all the times at once.

        Each iteration moves all the unresolved times together, with one vectorised Q
        look-up and one dense-output evaluation over all the steps (`Step.y_each`): a
        safeguarded secant from the step's ends, through the last two iterates while it
        stays inside the bracket, false position on the bracket otherwise (bisection if that
        stalls too). A time stops on its own residual, step and bracket, so its result does
        not depend on the other times sampled with it."""
        K = len(tau)
        lo, hi, g_lo, g_hi = (np.empty(K) for _ in range(4))
        steps, starts = [], []
        for step, t0, t1, i, j in _spans(groups, start, K):
            lo[i:j], hi[i:j] = step.a0, step.a1
            g_lo[i:j], g_hi[i:j] = t0 - tau[i:j], t1 - tau[i:j]
            steps.append(step)
            starts.append(i)
        if K == 1:                  # one time (an FMU's doStep): the same on Python floats
            a1, y1 = self._wetted_radius(float(tau[0]), steps[0], float(g_lo[0]),
                                         float(g_hi[0]))
            return np.array([a1]), y1
        dense = Step.y_each(steps, starts + [K])
        a = np.where(g_hi <= 0, hi, lo)                  # at or past an end: that end
        Y = dense(np.arange(K), a)
        prev_a, prev_g, cur_a, cur_g = lo.copy(), g_lo.copy(), hi.copy(), g_hi.copy()
        act = np.flatnonzero((g_hi > 0) & (g_lo < 0))
        eps = np.finfo(float).eps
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
            g = self.system.time(x, Yx) - tau[act]                               # (3.20)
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

    def _wetted_radius(self, tau: float, step, g_lo: float, g_hi: float):
        """`_wetted_radii` for one time, on Python floats: each iterate, its dense output and
        its t(a) are the same IEEE operations in the same order, so the result is the batched
        one to the last bit (tests/test_sampling.py), without the dozens of numpy calls on
        arrays of one element that the batched bookkeeping costs (~2/3 of the root for the
        one time of a communication step). Returns a and y(a) of shape (1, n)."""
        lo, hi = step.a0, step.a1
        a = hi if g_hi <= 0 else lo                      # at or past an end: that end
        if not (g_hi > 0 and g_lo < 0):
            return a, step.y_many([a])
        time, eps = self.system.time, _EPS
        prev_a, prev_g, cur_a, cur_g = lo, g_lo, hi, g_hi
        Y = None
        for _ in range(60):
            den = cur_g - prev_g
            x = cur_a - cur_g * (cur_a - prev_a) / den if den != 0 else math.nan
            if not (lo < x < hi):
                fp = lo - g_lo * (hi - lo) / (g_hi - g_lo)
                x = fp if lo < fp < hi else 0.5 * (lo + hi)
            Y = step.y_many([x])
            g = float(time(np.array([x]), Y)[0]) - tau                               # (3.20)
            a = x
            if g < 0:
                lo, g_lo = x, g
            elif g > 0:
                hi, g_hi = x, g
            step_size = abs(x - cur_a)
            prev_a, prev_g, cur_a, cur_g = cur_a, cur_g, x, g
            if abs(g) <= 2 * eps * tau or step_size <= 2 * eps * x or hi - lo <= 4 * eps * x:
                break
        return a, Y

    def _chunks(self, K: int):
        """Slices of at most a few thousand times: the batched tables and solves allocate
        about (3 N^2 + 128 N) floats per time, kept to some 30 MB at once."""
        N = self.n_modes
        size = max(1, 4_000_000 // (3 * N * N + 128 * N + 512))
        return [slice(i, min(i + size, K)) for i in range(0, K, size)]

    def _impact_states(self, tau: np.ndarray, groups: list, start: int) -> dict:
        N, K = self.n_modes, len(tau)
        compiled = self._compiled_states(tau, groups, start)
        if compiled is not None:
            return compiled
        a, Y = self._wetted_radii(tau, groups, start)
        k = self.system.kinematics(a, Y, accel=True)
        return {"stage": np.ones(K, dtype=int), "t": tau, "a": a, "adot": k.adot,
                "b": Y[:, :N], "bdot": k.bdot, "bddot": k.bddot, "f": k.f,
                "B": loads.singular_coefficient(a, k.adot, k.num),                  # (3.40)
                "K_alpha_b": k.K_alpha_b, "v": np.broadcast_to(k.v, (K,)),
                "vdot": np.broadcast_to(k.vdot, (K,)), "z": k.z,
                "eu": (k.e * k.u).sum(axis=1)}                                      # (M41)

    def _compiled_states(self, tau: np.ndarray, groups: list, start: int) -> dict | None:
        """`_impact_states` in one call of the kernel (OutputKernel: the same root of (3.20)
        and kinematics, the arithmetic in C), or None where it does not apply (no kernel,
        scipy's dense output)."""
        if self._output is None:
            return None
        K = len(tau)
        steps, ends, step_of = [], [], np.empty(K, dtype=np.intc)
        for step, t0, t1, i, j in _spans(groups, start, K):
            if step.coef is None:
                return None
            step_of[i:j] = len(steps)
            steps.append(step)
            ends.append((step.a0, step.a1, t0, t1))
        d = self._output.states(tau, steps, ends, step_of)
        del d["num"], d["y"]                     # the kernel's extras: the numpy path's keys
        return {"stage": np.ones(K, dtype=int), "t": tau, **d}

    def _eu_wet(self) -> float:
        """e.M^-1 e at a = 1 (M41), the same at every time of the penetration stage."""
        if self._eu1 is None:
            h, g = self.tables.hydro, self.gamma
            e = self.system.P - g * h.f1
            self._eu1 = float(e @ np.linalg.solve(np.eye(self.n_modes) + g * h.S1, e))
        return self._eu1

    def _penetration_states(self, tau: np.ndarray) -> dict:
        K = len(tau)
        b, bdot, bddot = self.penetration.states(tau)
        v, vdot, z = self.penetration.body(tau, b, bdot, bddot)
        return {"stage": np.full(K, 2), "t": tau, "a": np.ones(K), "adot": np.zeros(K),
                "b": b, "bdot": bdot, "bddot": bddot,
                "f": np.repeat(self.tables.hydro.f1[None], K, axis=0),   # cheaper than a view
                "B": np.zeros(K), "K_alpha_b": np.matmul(self.system.K_alpha, b[..., None])[..., 0],
                "v": v, "vdot": vdot, "z": z, "eu": np.full(K, self._eu_wet())}

    def _air_states(self, tau: np.ndarray) -> dict:
        """Before first contact: the body alone (a = 0, no load, the shell at rest)."""
        K, N, m = len(tau), self.n_modes, self.motion
        zero = np.zeros((K, N))
        if m.kind == "constant":
            v, vdot, z = np.ones(K), np.zeros(K), tau - m.z0
        elif m.kind == "free":
            v, vdot, z = 1.0 + m.G * tau, np.full(K, m.G), -m.z0 + tau + m.G * tau**2 / 2
        else:
            v, vdot, _, Z = m.speed(tau)
            z = Z - m.z0
        return {"stage": np.zeros(K, dtype=int), "t": tau, "a": np.zeros(K),
                "adot": np.zeros(K), "b": zero, "bdot": zero, "bddot": zero, "f": zero,
                "B": np.zeros(K), "K_alpha_b": zero, "v": v, "vdot": vdot, "z": z,
                "eu": np.zeros(K)}

    def _closed_form_states(self, tau: np.ndarray) -> dict:
        """The rigid cone's motion and wetted radius (dynamics/rigid.py), B (3.43) and, for
        the quasi-static model, the static b under that load; a = R from t* on."""
        i0 = int(np.searchsorted(tau, self.motion.t_contact, side="left"))
        parts = [self._air_states(tau[:i0])] if i0 else []
        tau = tau[i0:]
        K, N = len(tau), self.n_modes
        r = rigid_motion(self.motion, tau)
        a = r["a"]
        impact = a < 1.0
        zero = np.zeros((K, N))
        if self.model == "quasistatic" and K:
            b = loads.quasi_static_b(self.tables, self.alpha, self.gamma, self.delta, a,
                                     r["B"] if self.moving else None,
                                     r["vdot"] if self.moving else None,
                                     self.system.P if self.moving else None,
                                     self.motion.gs)
            b = b * (impact[:, None] if not self.moving else 1.0)
        else:
            b = zero
        f = self.tables.hydro.f(a) if K else zero
        parts.append({"stage": np.where(impact, 1, 2), "t": tau, "a": a, "adot": r["adot"],
                      "b": b, "bdot": zero, "bddot": zero, "f": f, "B": r["B"],
                      "K_alpha_b": np.matmul(self.system.K_alpha, b[..., None])[..., 0],
                      "v": r["v"], "vdot": r["vdot"], "z": r["z"],
                      "eu": np.zeros(K)})   # no shell inertia: m_interface = m_added
        if len(parts) == 1:
            return parts[0]
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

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

    def elastic_momentum_operator(self) -> np.ndarray:
        """e (N,) [kg]: the momentum of the shell's elastic motion relative
        to the body, downward positive, is P_e = bdot @ e [kg m/s] (bdot in m/s), and its
        rate dP_e/dt = bddot @ e [N]: P_e = -rho_s h int w_t dS = -rho_s h 2 pi R^2 sum_n
        b'_n int_0^1 psi_n r dr (docs/physics.md (M14), (M18))."""
        c = self.cone
        P = loads.psi_moments(self.tables.modes, np.array([1.0]))[0]
        return -c.rho_s * c.h * 2 * math.pi * c.R**2 * P

    # --------------------------------------------------------------- state
    def get_state(self) -> dict:
        """Everything needed to continue from here (picklable for the built-in methods)."""
        return {"stepper": None if self.stepper is None else self.stepper.get_state(),
                "motion": self.motion.get_state(),
                "step": copy.deepcopy(self.step),
                "t_step_start": self.t_step_start, "t_step_end": self.t_step_end,
                "t_star": self.t_star,
                "penetration": None if self.penetration is None else self.penetration.snapshot(),
                "status": self.status, "message": self.message}

    def set_state(self, state: dict) -> None:
        self.motion.set_state(state["motion"])
        if state["stepper"] is None:        # from before first contact: drop the one made since
            self.stepper = None
        self._start()
        if self.stepper is not None and state["stepper"] is not None:
            self.stepper.set_state(state["stepper"])
        self.step = copy.deepcopy(state["step"])
        self.t_step_end, self.t_star = state["t_step_end"], state["t_star"]
        self.t_step_start = state["t_step_start"]
        self.penetration = None if state["penetration"] is None else \
            state["penetration"].snapshot()
        if getattr(self.penetration, "pieces", None) is not None:
            self.penetration.pieces = self.motion.pieces      # one speed, shared again
        self.status, self.message = state["status"], state["message"]

    # A state as plain data: what get_state holds, with every object turned into numbers,
    # strings, None, numpy arrays and lists/tuples/dicts of them, for a saved state that
    # cannot run code when it is read back (conefmu's FMU state). set_state_data checks all
    # of it before it changes anything; the penetration stage is not saved but built again
    # from the impact stage's end (t*, b, b', v, z), as the run built it. Version 2: an
    # input speed's breaks are an array (version 1: a list, checked element by element).
    STATE_VERSION = 2
    _STATE_FIELDS = ("version", "n_modes", "model", "method", "stepper", "motion", "step",
                     "t_step_start", "t_step_end", "t_star", "penetration", "status",
                     "message")
    _PENETRATION_FIELDS = ("t_star", "b_star", "bdot_star", "v_star", "z_star")

    def get_state_data(self) -> dict:
        """`get_state()` as plain data (see above). A run of scipy's methods holds scipy's
        objects and cannot be saved this way (ValueError)."""
        pen = self.penetration
        motion = self.motion.get_state()
        return {"version": self.STATE_VERSION, "n_modes": self.n_modes, "model": self.model,
                "method": self.method,
                "stepper": None if self.stepper is None else stepper_to_data(self.stepper),
                "motion": {k: (np.array(v) if isinstance(v, np.ndarray) else v)
                           for k, v in motion.items()},
                "step": None if self.step is None else step_to_data(self.step),
                "t_step_start": self.t_step_start, "t_step_end": self.t_step_end,
                "t_star": self.t_star,
                "penetration": None if pen is None else
                {k: (np.array(v) if isinstance(v, np.ndarray) else v)
                 for k, v in pen.inputs.items()},
                "status": self.status, "message": self.message}

    def set_state_data(self, data) -> None:
        """Inverse of get_state_data for a solver of the same settings (n_modes, model,
        method). Raises ValueError or TypeError naming the field for anything that is not
        such a state, and then leaves the solver as it was."""
        d = statedata.fields("solver state", data, self._STATE_FIELDS)
        if d["version"] != self.STATE_VERSION or type(d["version"]) is not int:
            raise ValueError(f"solver state of layout version {d['version']!r}; this solver "
                             f"reads version {self.STATE_VERSION}")
        for key in ("n_modes", "model", "method"):
            if d[key] != getattr(self, key) or type(d[key]) is not type(getattr(self, key)):
                raise ValueError(f"solver state of {key} = {d[key]!r}, this solver has "
                                 f"{getattr(self, key)!r}")
        N, n = self.n_modes, self.system.size
        motion = self.motion.checked_state(d["motion"])
        step = None if d["step"] is None else step_from_data(d["step"], n)
        start = statedata.real("solver state t_step_start", d["t_step_start"], 0.0)
        end = statedata.real("solver state t_step_end", d["t_step_end"], start)
        t_star = statedata.optional_real("solver state t_star", d["t_star"], 0.0)
        status = statedata.text("solver state status", d["status"], ("running", "failed"))
        message = statedata.text("solver state message", d["message"])
        pen = d["penetration"]
        if pen is not None:
            p = statedata.fields("solver state penetration", pen, self._PENETRATION_FIELDS)
            pen = {"t_star": statedata.real("penetration t_star", p["t_star"], 0.0),
                   "b_star": statedata.array("penetration b_star", p["b_star"], (N,)),
                   "bdot_star": statedata.array("penetration bdot_star", p["bdot_star"], (N,)),
                   "v_star": statedata.real("penetration v_star", p["v_star"]),
                   "z_star": statedata.real("penetration z_star", p["z_star"])}
            if t_star is None or pen["t_star"] != t_star:
                raise ValueError("solver state: a penetration stage that does not start at "
                                 "t_star")
        if self.closed_form and (d["stepper"] is not None or step is not None or pen):
            raise ValueError("solver state: steps or a stepper for a closed-form model")
        # the penetration stage this solver has goes on if it started from the same end of
        # the impact stage, with what it built from the pieces the state shares with it
        # (rebuilding an input run's segments cost ~65 us each at the next step)
        keep = None
        if pen is not None and self.penetration is not None and \
                self.penetration.inputs["t_star"] == pen["t_star"] and \
                all(np.array_equal(self.penetration.inputs[k], pen[k])
                    for k in ("b_star", "bdot_star", "v_star", "z_star")):
            keep = self.penetration.snapshot()
            # (a speed given in advance, not an input, has the same pieces in every state)
            shared = self.motion.pieces.first_difference(motion["breaks"], motion["coef"]) \
                if motion else math.inf
            if not keep.keep_segments(shared):
                keep = None
        before = self.motion.get_state()
        try:
            if motion:
                self.motion.set_state(motion)
            m = self.motion
            contact = not self.closed_form and m.t_contact is not None \
                and m.v_contact is not None
            stepper = stepper_state = None
            if d["stepper"] is not None:
                if not contact:
                    raise ValueError("solver state: a stepper before first contact")
                # checked against a fresh stepper of this solver, made once; the stepper this
                # solver has, if any, takes the state (an iterating master restores every
                # step: making a stepper anew cost ~1 ms of a 0.35 ms step)
                if self._stepper_template is None:
                    self._stepper_template = self._new_stepper()
                stepper_state = stepper_from_data(self._stepper_template, d["stepper"])
                stepper = self.stepper or self._new_stepper()
            elif contact:
                raise ValueError("solver state: no stepper after first contact")
            penetration_stage = keep if keep is not None or pen is None else penetration(
                self.tables, self.alpha, self.gamma, self.delta, pen["t_star"], pen["b_star"],
                pen["bdot_star"], pen["v_star"], pen["z_star"], self.system.motion)
        except BaseException:
            if before:
                self.motion.set_state(before)
            raise
        if stepper is not None:
            stepper.adopt_state(stepper_state)     # built from d for it: shares nothing
        self.stepper, self.step, self.penetration = stepper, step, penetration_stage
        self.t_step_start, self.t_step_end, self.t_star = start, end, t_star
        self.status, self.message = status, message
