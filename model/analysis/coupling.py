"""A partitioned drop test in pure Python: the cone and a rigid body exchanging values once per
communication step, Jacobi-style, as a fixed-step co-simulation master does it (libcosim's
fixed_step_algorithm, FMPy's SSP loop), without FMI. docs/coupling.md derives and measures
where this exchange fails; bench/coupling_stability.py draws the map.

The two sides:

* the cone is stepped exactly as ConeFMU's do_step steps it (conefmu/slaves/cone.py):
  `solver.motion.extend(t0, t1, V_in)` (model.dynamics.motion.InputSpeed: the input speed
  continued linearly with the slope of the last two values, held over the first step), then
  `solver.advance_to(t1)`; its outputs are the snapshot's F, m_added, acc and
  F_rest = F - m_added acc (issue 17's new output). For the study it also gives
  F_body = F + dP_e/dt (docs/physics.md (M40)), the force that moves a rigid body of the
  whole mass as the monolithic model moves it, with P_e = -rho_s h 2 pi R^2 P.b' (M18);
* `RigidCone`, the rigid-cone toy of the same exchange (b = 0, a = 4 z / pi, m_a = 4 a^3/3,
  F = d(m_a v)/dt, (M10)-(M12) with b = 0): the added-mass model whose amplification factor
  (M37)-(M38) docs/coupling.md derives;
* the body is model.dynamics.body.RigidBody: plain M V' = M g - F, or corrected
  (M + m_added) V' = M g - F_rest, its inputs held or extrapolated (its `extrapolate`).

Exchange (Jacobi): at t_k every input takes the other side's output at t_k, then both sides
step to t_{k+1}. The outputs before the first step are the FMUs' initial outputs: the body's
V0, the cone's zeros (F = m_added = F_rest = 0).

`coupled_drop` runs it, `reference_drop` is the monolithic model.FreeDrop of the same cone
(model.simulate), `compare` measures the difference. "Diverged" (DIVERGED) is: a breakdown
error of the model (WagnerBreakdown, SolverError, MotionError, any ArithmeticError), a
non-finite value, or a speed the monolithic system cannot reach,

    |V(t)| > V_BOUND_FACTOR sqrt(M / (M - M_s)) (V0 + g t):

the water only takes energy (M36), so the kinetic energy of the frame (mass M - M_s, the
shell M_s = rho_s h pi R^2 moving with it or not) stays below the body's initial energy plus
the work of gravity, 1/2 M (V0 + g t)^2 at most; V_BOUND_FACTOR = 1.05 allows for the
shell's weight term of (M36). For the rigid toy M_s = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..core.checks import check_finite_positive, check_real
from ..core.cone import Cone
from ..dynamics import loads
from ..dynamics.body import RigidBody
from ..dynamics.motion import FreeDrop, InputSpeed, MotionError
from ..integrate import DEFAULT_RTOL
from ..solver import Solver
from .fidelity import simulate

__all__ = ["SCHEMES", "FORCES", "ADDED_MASSES", "V_BOUND_FACTOR", "ElasticCone", "RigidCone",
           "Coupled", "CouplingError", "iterated_step", "IteratedExchange", "ITERATIONS",
           "ITERATION_TOL",
           "coupled_drop", "from_histories", "speed_bound", "reference_drop", "compare",
           "added_mass_R", "mass_for_ratio",
           "spurious_growth", "classify"]

SCHEMES = ("plain", "corrected", "iterated")
FORCES = ("F", "F_body")
ADDED_MASSES = ("m_added", "m_interface")
V_BOUND_FACTOR = 1.05
ITERATIONS = 12           # cone steps per communication step at most (iterated)
ITERATION_TOL = 1e-9      # |V_body - V_cone| at the step's end, relative to V0 (iterated)
BREAKDOWNS = (ArithmeticError, MotionError)     # WagnerBreakdown, SolverError are Arithmetic


def added_mass_R(cone: Cone) -> float:
    """m_a(R) = 4 rho R^3 / 3 [kg], the added mass of the fully wetted cone (M10)."""
    return float(loads.added_mass(1.0)) * cone.rho * cone.R**3


def mass_for_ratio(cone: Cone, ratio: float) -> float:
    """The body mass M [kg] of the mass ratio M / m_a(R)."""
    return check_finite_positive("ratio", ratio, "M / m_a(R)") * added_mass_R(cone)


# a cone's outputs before its first step (the FMUs' initial outputs: nothing has moved)
NO_OUTPUT = dict.fromkeys(("F", "m_added", "acc", "F_rest", "F_body", "m_interface", "P_fe"),
                          0.0)


class ElasticCone:
    """The cone as ConeFMU steps it with motion = input (see the module docstring)."""

    def __init__(self, cone: Cone, n_modes: int = 20, z0: float = 0.0,
                 rtol: float = DEFAULT_RTOL, model: str = "shell"):
        self.cone = cone
        self.solver = Solver(cone, n_modes=n_modes, model=model, motion=InputSpeed(), z0=z0,
                             rtol=rtol)
        # M18: P_e = c_pe P.b' (b' in m/s), so dP_e/dt = c_pe P.b''
        self._c_pe = -cone.rho_s * cone.h * 2 * math.pi * cone.R**2
        self.out = dict(NO_OUTPUT)

    def step(self, t0: float, t1: float, V_in: float, V_end: float | None = None) -> dict:
        """One communication step; V_end: the speed at t1 (linear from V_in), for the
        iterated scheme (else the input's slope of the last two values, as ConeFMU)."""
        self.solver.motion.extend(t0, t1, V_in, V_end)          # as ConeFMU.step
        s = self.solver.advance_to(t1)
        F_body = s.F + self._c_pe * float(self.solver.system.P @ s.bddot)
        self.out = {"F": s.F, "m_added": s.m_added, "acc": s.acc,
                    "F_rest": s.F - s.m_added * s.acc, "F_body": F_body,
                    "m_interface": s.m_interface, "P_fe": s.P_fe}
        return self.out

    def get_state(self):
        return self.solver.get_state(), dict(self.out)

    def set_state(self, state) -> None:
        self.solver.set_state(state[0])
        self.out = dict(state[1])


_NO_MODES = np.zeros(1)


class RigidCone:
    """The rigid-cone toy: the same input handling as InputSpeed (V linear over the step with
    the slope of the last two inputs, held over the first), z integrated exactly, then
    a = 4 z / pi (1 once wetted), m_a = 4 a^3 / 3, F = 2 pi a B + m_a v' with
    B = (2/pi) a a' v and a' = 4 v / pi before full wetting, all in the paper's scales
    (loads.rigid_wetted_radius, added_mass, singular_coefficient, force)."""

    def __init__(self, cone: Cone, z0: float = 0.0):
        self.cone = cone
        self.zeta = -check_real("z0", z0, ">= 0 m") / (cone.R * math.sin(cone.beta))
        self._last = None
        self.out = dict(NO_OUTPUT)

    def step(self, t0: float, t1: float, V_in: float, V_end: float | None = None) -> dict:
        c = self.cone
        T, V0 = c.T_sc, c.V
        tau0, tau1, v = t0 / T, t1 / T, V_in / V0
        if V_end is not None:
            slope = (V_end / V0 - v) / (tau1 - tau0)
        else:
            slope = 0.0 if self._last is None else (v - self._last[1]) / (tau0 - self._last[0])
        self._last = (tau0, v)
        h = tau1 - tau0
        self.zeta += v * h + slope * h * h / 2
        v1 = v + slope * h
        depth = max(self.zeta, 0.0)
        a = float(loads.rigid_wetted_radius(depth))
        m = float(loads.added_mass(a))
        adot = loads.RIGID_ADOT * v1 if 0.0 < a < 1.0 else 0.0
        B = loads.singular_coefficient(a, adot, v1)                  # (3.40), b = 0
        F = float(loads.force(a, B, _NO_MODES, _NO_MODES, slope))     # (M12): + m_a v'
        m_kg, acc = m * c.rho * c.R**3, slope * V0 / T
        F_N = F * c.F_scale
        self.out = {"F": F_N, "m_added": m_kg, "acc": acc, "F_rest": F_N - m_kg * acc,
                    "F_body": F_N, "m_interface": m_kg, "P_fe": m_kg * v1 * V0}
        return self.out

    def get_state(self):
        return self.zeta, self._last, dict(self.out)

    def set_state(self, state) -> None:
        self.zeta, self._last, out = state
        self.out = dict(out)


@dataclass
class Coupled:
    """A coupled run: the communication times t [s] (t[0] = 0), the body's V [m/s] and z [m],
    the cone's F [N] there; status "ok" or DIVERGED with `reason`."""

    t: np.ndarray
    V: np.ndarray
    z: np.ndarray
    F: np.ndarray
    status: str = "ok"
    reason: str = ""
    options: dict = field(default_factory=dict)
    iterations: np.ndarray | None = None       # the cone's steps per communication step

    @property
    def diverged(self) -> bool:
        return self.status == DIVERGED


DIVERGED = "diverged"


def _check_choice(name, value, allowed):
    if value not in allowed:
        raise ValueError(f"{name} must be one of {allowed}, got {value!r}")
    return value


class CouplingError(ArithmeticError):
    """The iterated coupling did not converge within its iterations."""


def iterated_step(side, body, t0: float, t1: float, guess: float, slope: float,
                  tol: float, max_iter: int = ITERATIONS) -> tuple[int, float]:
    """One communication step of the iterated (implicit) exchange: the body's speed at t1 is
    the root W of

        r(W) = V_body(t1; F = [P_fe(t1; W) - P_fe(t0)] / h) - W,

    the cone driven with V linear from the body's V(t0) to W over the step, the body with
    the step's mean force, the momentum the water and the shell took over it, so that
    M V + P_fe grows by M g h exactly, as in the monolithic model (M34) (docs/coupling.md
    §5). Each evaluation but the first restarts both sides from their saved states (a
    master's fmi2GetFMUstate / fmi2SetFMUstate; the first runs from where they were saved,
    which a restore would give to the last bit at the price of a step). Secant iterations
    from `guess` with the slope dr/dW `slope` (the last step's, carried over: an interface
    quasi-Newton method of one unknown) until |r| <= tol [m/s]; a trial on which the cone
    breaks down (WagnerBreakdown: a speed far off) is retried halfway back to the last speed
    that ran. Returns (cone steps taken, the last secant slope); CouplingError if max_iter
    steps leave |r| > tol, the cone's error if it breaks down at the step's start speed."""
    h = t1 - t0
    cone_state, body_state = side.get_state(), body.get_state()
    V0, P0 = body.V, side.out["P_fe"]

    moved = []

    def residual(W):
        if moved:
            side.set_state(cone_state)
            body.set_state(body_state)
        moved.append(W)
        out = side.step(t0, t1, V0, V_end=W)
        body.step(t0, h, F=(out["P_fe"] - P0) / h)
        return body.V - W

    # A trial speed far off (a coarse step, a light body) may make the Wagner condition
    # break on the trial: halve the way back toward the last speed that ran (the step's
    # start speed at first); a breakdown at that speed itself is the run's.
    n, W_ok, W, r = 0, V0, None, None
    trial = guess
    while True:
        n += 1
        try:
            r_new = residual(trial)
        except BREAKDOWNS:
            if n >= max_iter or trial == W_ok:
                raise
            trial = W_ok if abs(trial - W_ok) <= tol else 0.5 * (trial + W_ok)
            continue
        if W is not None and trial != W and r_new != r:
            slope = (r_new - r) / (trial - W)
        W, r, W_ok = trial, r_new, trial
        if abs(r) <= tol:
            return n, slope
        if n >= max_iter:
            raise CouplingError(f"the iterated coupling left |V_body - V_cone| = {abs(r):.3g} "
                                f"m/s > {tol:.3g} m/s after {n} cone steps over "
                                f"[{t0:.6g}, {t1:.6g}] s")
        trial = W - r / slope


class IteratedExchange:
    """The iterated exchange of `side` (the cone) and `body` over a run, one iterated_step
    per communication step: the guess is the body's speed continued linearly (g h over the
    first step), the secant slope carries over from step to step, reset to dr/dW = -1 while
    the cone is dry (no water: the body's speed does not depend on the cone's). tol [m/s].
    The library's master (coupled_drop) and the FMUs' (conefmu.cosim.run_fmpy_iterated)
    both run it."""

    def __init__(self, side, body, g: float, tol: float, max_iter: int = ITERATIONS):
        self.side, self.body, self.g, self.tol, self.max_iter = side, body, g, tol, max_iter
        self.slope, self.V_prev = -1.0, None

    def step(self, t0: float, t1: float) -> int:
        """Both sides to t1; returns the cone steps it took."""
        V_in = self.body.V
        guess = V_in + (V_in - self.V_prev if self.V_prev is not None else self.g * (t1 - t0))
        if self.side.out["m_added"] == 0.0:
            self.slope = -1.0
        self.V_prev = V_in
        n, self.slope = iterated_step(self.side, self.body, t0, t1, guess, self.slope,
                                      self.tol, self.max_iter)
        return n


def coupled_drop(cone: Cone, mass: float, step: float, t_end: float, scheme: str = "plain",
                 extrapolate: int = 0, g: float = 9.81, z0: float = 0.0,
                 cone_model: str = "elastic", n_modes: int = 20, rtol: float = DEFAULT_RTOL,
                 force: str = "F", mass_factor: float = 1.0,
                 added_mass: str = "m_added", tol: float = ITERATION_TOL) -> Coupled:
    """The Jacobi co-simulation of `cone` (speed cone.V at t = 0, vertex z0 [m] above the
    water) and a body of `mass` [kg], communication step `step` [s] up to t_end [s].

    scheme: "plain" (the body gets `force`, M V' = M g - F) or "corrected" (it also gets
    m_added and F_rest = force - m_added acc, (M + m_added) V' = M g - F_rest) or
    "iterated" (each step repeated until the body and the cone agree on the speed at its
    end, `iterated_step`; force, added_mass, mass_factor and extrapolate do not apply; tol
    its residual tolerance relative to V0); extrapolate:
    the body's (0 held, 1 linear); cone_model: "elastic" (ConeFMU's Solver, shell model,
    n_modes, rtol) or "rigid" (RigidCone); force: "F" (ConeFMU's output) or "F_body" (M40);
    mass_factor: the corrected body is given m = mass_factor m_added (1: the scheme; other
    values test (M38), whose spurious root is sqrt(|m_a - m| / (M + m))); added_mass: which
    mass the corrected body takes, "m_added" (the water's, 4 rho a^3 / 3) or "m_interface"
    (M41, the mass the body feels at an instant; with force "F_body", the pair whose
    F_rest = F_body - m acc leaves no acceleration in the exchanged force)."""
    mass = check_finite_positive("mass", mass, "kg")
    mass_factor = check_finite_positive("mass_factor", mass_factor, "> 0")
    step = check_finite_positive("step", step, "s")
    t_end = check_finite_positive("t_end", t_end, "s")
    _check_choice("scheme", scheme, SCHEMES)
    _check_choice("force", force, FORCES)
    _check_choice("cone_model", cone_model, ("elastic", "rigid"))
    _check_choice("added_mass", added_mass, ADDED_MASSES)
    n = int(round(t_end / step))
    if n < 1 or abs(n * step - t_end) > 1e-9 * t_end:
        raise ValueError(f"t_end = {t_end!r} s must be a whole number of steps of {step!r} s")
    side = ElasticCone(cone, n_modes, z0, rtol) if cone_model == "elastic" else \
        RigidCone(cone, z0)
    # the iterated body holds the step's mean force (its impulse), whatever `extrapolate`
    body = RigidBody(mass, g=g, V0=cone.V, z0=-z0,
                     extrapolate=0 if scheme == "iterated" else extrapolate)
    t = np.arange(n + 1) * step
    V, z, F = np.full(n + 1, np.nan), np.full(n + 1, np.nan), np.full(n + 1, np.nan)
    V[0], z[0], F[0] = body.V, body.z, 0.0
    iterations = np.zeros(n, dtype=int) if scheme == "iterated" else None
    tol = check_finite_positive("tol", tol, "> 0, relative to V0") * abs(cone.V)
    exchange = IteratedExchange(side, body, g, tol)
    bound = speed_bound(cone, mass, cone_model)
    opts = dict(mass=mass, step=step, t_end=t_end, scheme=scheme, extrapolate=extrapolate,
                g=g, z0=z0, cone_model=cone_model, n_modes=n_modes, force=force,
                mass_factor=mass_factor, added_mass=added_mass, tol=tol / abs(cone.V))
    def stopped(reason: str) -> Coupled:
        return Coupled(t, V, z, F, DIVERGED, reason, opts, iterations)

    k = 0
    try:
        for k in range(n):
            t0, t1 = t[k], t[k + 1]
            V_in, out = body.V, side.out                 # Jacobi: both at t_k
            if scheme == "iterated":
                iterations[k] = exchange.step(t0, t1)
            elif scheme == "plain":
                side.step(t0, t1, V_in)
                body.step(t0, step, F=out[force])
            else:
                side.step(t0, t1, V_in)
                m_hat = mass_factor * out[added_mass]
                body.step(t0, step, F=out[force], m_added=m_hat,
                          F_rest=out[force] - m_hat * out["acc"])
            V[k + 1], z[k + 1], F[k + 1] = body.V, body.z, side.out["F"]
            if not (math.isfinite(body.V) and math.isfinite(side.out["F"])):
                return stopped(f"non-finite value at t = {t1:.6g} s")
            limit = bound * (cone.V + g * t1)
            if abs(body.V) > limit:
                return stopped(f"|V| = {abs(body.V):.4g} m/s > {limit:.4g} m/s at t = "
                               f"{t1:.6g} s (energy bound)")
    except BREAKDOWNS as exc:     # CouplingError too
        return stopped(f"{type(exc).__name__} at t = {t[k + 1]:.6g} s: {exc}")
    except ValueError as exc:       # the body refuses a non-finite input from the cone
        return stopped(f"ValueError at t = {t[k + 1]:.6g} s: {exc}")
    return Coupled(t, V, z, F, "ok", "", opts, iterations)


def speed_bound(cone: Cone, mass: float, cone_model: str = "elastic") -> float:
    """V_BOUND_FACTOR sqrt(M / (M - M_s)): |V(t)| above this times (V0 + g t) is a speed
    the monolithic system cannot reach (the module docstring); M_s = 0 for the rigid toy."""
    m_s = cone.rho_s * cone.h * math.pi * cone.R**2 if cone_model == "elastic" else 0.0
    if mass <= m_s:
        raise ValueError(f"mass = {mass!r} kg must exceed the shell's mass {m_s:.6g} kg")
    return V_BOUND_FACTOR * math.sqrt(mass / (mass - m_s))


def from_histories(cone: Cone, mass: float, t, V, z, F, g: float = 9.81, z0: float = 0.0,
                   stopped: str = "", t_end: float | None = None,
                   cone_model: str = "elastic", options: dict | None = None) -> Coupled:
    """A Coupled from another master's histories at its communication points t [s] after
    t = 0 (e.g. conefmu.cosim's CoupledRun): the initial point (0, V0, -z0, F = 0) put in
    front, classified with coupled_drop's criterion (a non-finite value, the speed bound
    speed_bound, or `stopped`: why the master ended the run early, e.g. a discarded step);
    if t_end is given and the run ends more than half a step before it, the rest is NaN on
    the fixed grid of its first step (a fixed-step run) and the run is DIVERGED."""
    t = np.r_[0.0, np.asarray(t, dtype=float)]
    V = np.r_[cone.V, np.asarray(V, dtype=float)]
    z = np.r_[-z0, np.asarray(z, dtype=float)]
    F = np.r_[0.0, np.asarray(F, dtype=float)]
    bound = speed_bound(cone, mass, cone_model)
    opts = dict(options or {}, mass=mass, g=g, z0=z0, cone_model=cone_model)
    reason = ""
    for k in range(1, len(t)):
        if not (math.isfinite(V[k]) and math.isfinite(F[k])):
            reason = f"non-finite value at t = {t[k]:.6g} s"
        elif abs(V[k]) > bound * (cone.V + g * t[k]):
            reason = (f"|V| = {abs(V[k]):.4g} m/s > {bound * (cone.V + g * t[k]):.4g} m/s "
                      f"at t = {t[k]:.6g} s (energy bound)")
        if reason:
            V[k + 1:], z[k + 1:], F[k + 1:] = np.nan, np.nan, np.nan
            break
    if not reason and stopped:
        reason = stopped
    # a fixed-step master ends on the step nearest t_end (libcosim: a whole-ns step)
    early = t_end is not None and len(t) > 1 and t[-1] < t_end - 0.5 * t[1]
    if not reason and (early or (t_end is not None and len(t) == 1)):
        reason = f"the run ended at t = {t[-1]:.6g} s before t_end = {t_end:.6g} s"
    if reason and early:
        h = t[1]
        n = int(round(t_end / h))
        full = np.arange(n + 1) * h
        pad = np.full(n + 1 - len(t), np.nan)
        t, V, z, F = full, np.r_[V, pad], np.r_[z, pad], np.r_[F, pad]
    return Coupled(t, V, z, F, DIVERGED if reason else "ok", reason, opts)


def reference_drop(cone: Cone, mass: float, times, g: float = 9.81, z0: float = 0.0,
                   cone_model: str = "elastic", n_modes: int = 20,
                   rtol: float = DEFAULT_RTOL) -> dict:
    """The monolithic free drop of the same cone and body at the times [s]: V, z, F (arrays).
    For the rigid toy the rigid model's closed form (model.simulate(model="rigid"))."""
    times = np.asarray(times, dtype=float)
    if cone_model == "rigid":
        # the toy's body is all frame: a massless shell (FreeDrop refuses a body lighter than
        # its shell; the rigid model does not depend on the shell otherwise)
        light = cone.replace(rho_s=1e-6 * cone.rho_s)
        res = simulate(light, 1, t_eval=times, model="rigid", motion=FreeDrop(mass, g=g),
                       z0=z0)
    else:
        res = simulate(cone, n_modes, t_eval=times, motion=FreeDrop(mass, g=g), z0=z0,
                       rtol=rtol)
    return {"t": times, "V": np.asarray(res.V), "z": np.asarray(res.z), "F": np.asarray(res.F),
            "t_star": res.t_star}


def classify(run: Coupled, err: dict, tol: float = 0.01) -> str:
    """"diverged", "inaccurate" (e_V or e_F of compare() above tol) or "accurate"."""
    if run.diverged:
        return DIVERGED
    return "accurate" if max(err["e_V"], err["e_F"]) <= tol else "inaccurate"


def compare(run: Coupled, ref: dict, t_max: float | None = None, before: int = 2,
            after: int = 4) -> dict:
    """Largest differences of a run that did not diverge, over 0 < t <= t_max (all by
    default): e_V = max |V - V_ref| / max |V_ref|, e_F = max |F - F_ref| / max |F_ref| with
    the samples from `before` steps before the reference's t* to `after` steps after it
    left out: the force drops there, and a sampled difference measures the timing of the
    drop and the exchange's answer to it, not the force: the body learns of the drop one
    step late, the cone of the body's new acceleration one step later, through the slope of
    its last two inputs (4 steps). e_F_all keeps them."""
    if run.diverged:
        return {"e_V": math.inf, "e_F": math.inf, "e_F_all": math.inf}
    sel = np.ones(len(run.t), bool) if t_max is None else run.t <= t_max * (1 + 1e-12)
    eV = np.abs(run.V[sel] - ref["V"][sel]).max() / np.abs(ref["V"][sel]).max()
    dF = np.abs(run.F - ref["F"])
    scale = np.abs(ref["F"][sel]).max()
    keep = sel.copy()
    if ref.get("t_star") is not None:
        h = run.t[1] - run.t[0]
        dt = run.t - ref["t_star"]
        keep &= (dt < -before * h) | (dt > after * h)
    eF = dF[keep].max() / scale if keep.any() else 0.0
    return {"e_V": float(eV), "e_F": float(eF), "e_F_all": float(dF[sel].max() / scale)}


def spurious_growth(run: Coupled, t_from: float, t_to: float | None = None) -> float:
    """Growth per communication step of the exchange's spurious mode over t_from < t <= t_to
    [s] (to the end or the divergence by default): the second differences of V vanish for
    a motion of constant acceleration (the rigid cone after t*, (M32)), so whatever they
    hold is the spurious mode; its envelope (the largest |.| of each 4 steps, the period of
    the Jacobi mode (M37)) is fitted by exp(n log lambda). Compare with |lambda| =
    sqrt(m_a / M) (plain, (M37)) or sqrt(|m_a - m| / (M + m)) (corrected, (M38)). NaN if
    fewer than 4 envelope points stand above rounding."""
    ok = np.isfinite(run.V)
    V, t = run.V[ok], run.t[ok]
    E = np.abs(np.diff(V, 2))
    tE = t[2:]
    sel = tE > t_from
    if t_to is not None:
        sel &= tE <= t_to
    E = E[sel]
    nb = len(E) // 4
    env = np.array([E[4 * i:4 * i + 4].max() for i in range(nb)])
    k = 4.0 * np.arange(nb)
    keep = env > 1e-13 * max(np.abs(V).max(), 1.0)
    if keep.sum() < 4:
        return math.nan
    return float(math.exp(np.polyfit(k[keep], np.log(env[keep]), 1)[0]))
