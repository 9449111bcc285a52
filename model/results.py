"""A run of the Solver sampled at given times (`run`), and its `Result`: loads, deflections
and strains in SI units.

Loads (§3.3, dynamics/loads.py): the pressure by the improved series (3.41)-(3.42), the plain
series (3.33)-(3.34) and the rigid cone (3.43); the force exactly, F = 2 pi (a B + sum b''_n
f_n(a)) (NOTES), and by the series (3.44). Strains by (2.19)-(2.20) with NOTES erratum 3
(tension positive). See shared INTERFACE conventions: fields of time have shape (T,), fields
of time and position (T, X), modal amplitudes (T, N) in metres.

`model.simulate` (analysis/fidelity.py) is `run` with the choice of a fidelity on top.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ._version import __version__
from .core.checks import check_positions, check_positive_int, check_real, check_times
from .core.cone import Cone
from .dynamics import loads
from .solver import W_MAX_POINTS, Solver, States

__all__ = ["run", "Result", "default_times", "check_t_end", "UNITS"]

UNITS = {"t": "s", "a": "m", "adot": "m/s", "b": "m", "bdot": "m/s", "F": "N",
         "F_series": "N", "t_star": "s", "stage": "1", "w": "m", "strain": "1", "p": "Pa",
         "V": "m/s", "z": "m", "acc": "m/s2", "m_added": "kg", "P_e": "kg m/s"}


def default_times(cone: Cone, t_end: float | None = None, n: int = 601) -> np.ndarray:
    t_end = 3.0 * cone.T_sc if t_end is None else check_t_end(t_end)
    n = check_positive_int("n", n, 1)
    return np.linspace(0.0, t_end, n)


def check_t_end(t_end) -> float:
    value = check_real("t_end", t_end, "(a finite time > 0 s)")
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"t_end must be a finite time > 0 s, got {t_end!r}")
    return value


def run(cone: Cone, n_modes: int = 20, t_end: float | None = None, t_eval=None,
        model: str = "shell", **solver_options) -> "Result":
    """A Solver for `cone` (`model`, `solver_options`) sampled at `t_eval` [s] (default: 601
    points up to t_end, which defaults to 3 T_sc)."""
    if not isinstance(cone, Cone):
        raise TypeError(f"cone must be a model.Cone, got {type(cone).__name__}")
    if t_end is not None:
        t_end = check_t_end(t_end)
    t_eval = check_times(default_times(cone, t_end) if t_eval is None else t_eval, "t_eval",
                         t_end=t_end, allow_empty=False)
    solver = Solver(cone, n_modes=n_modes, model=model, **solver_options)
    return Result(cone, solver, t_eval, solver.states(t_eval))


@dataclass
class Result:
    cone: Cone
    solver: Solver = field(repr=False)
    t: np.ndarray
    snapshots: States = field(repr=False)
    plan: object = field(default=None, repr=False)

    def __post_init__(self):
        s = self.snapshots
        self.a, self.adot, self.b, self.bdot, self.F = s.a, s.adot, s.b, s.bdot, s.F
        # the body: speed (down), vertex depth below the undisturbed surface (negative
        # before contact), acceleration dV/dt and the added mass of the wetted disc
        self.V, self.z, self.acc, self.m_added = s.V, s.z, s.acc, s.m_added
        self.stage = np.asarray(s.stage, dtype=int)
        star = self.solver.t_star
        self.t_star = None if star is None else star * self.cone.T_sc
        self.n_modes = self.solver.n_modes
        self.attrs = {"conefmu_version": __version__, "method": self.solver.method,
                      "model": self.solver.model, "n_modes": self.n_modes, "units": UNITS}

    @property
    def tables(self):
        return self.solver.tables

    @property
    def P_e(self) -> np.ndarray:
        """Momentum of the shell's elastic motion relative to the body [kg m/s], downward
        positive: -rho_s h int w_t dS = -rho_s h 2 pi R^2 sum_n b'_n int_0^1 psi_n r dr (M18)."""
        return self.bdot @ self.solver.elastic_momentum_operator()

    # ----------------------------------------------------------- structure

    def w(self, x) -> np.ndarray:
        """Normal deflection w(x, t) [m] (positive up), shape (T, X)."""
        x = check_positions("x", x, self.cone.R, include_zero=True)
        return self.b @ self.tables.psi(np.minimum(x / self.cone.R, 1.0))

    def w_max(self, n_points: int = W_MAX_POINTS) -> np.ndarray:
        """Largest |w| over the shell at each time [m], shape (T,)."""
        n_points = check_positive_int("n_points", n_points, 2)
        x = np.linspace(0.0, self.cone.R, n_points)
        return np.abs(self.w(x)).max(axis=1)

    def strains(self, x) -> dict:
        """Physical strains (tension positive) at x [m] along the generator, each (T, X):
        xx_inner, xx_outer, tt_inner, tt_outer, and the membrane/bending parts (2.20)."""
        x = check_positions("x", x, self.cone.R, include_zero=False)
        ops = self.solver.strain_operators(np.minimum(x / self.cone.R, 1.0))
        return {k: self.b @ v for k, v in ops.items()}

    # --------------------------------------------------------------- loads
    def _loads(self):
        """a/R, B, p_n (3.34) and Q(a) of every time, in the paper's scales."""
        d = self.snapshots.dimless
        a = d["a"]
        Q = self.tables.hydro.Q(np.minimum(a, 1.0))
        if self.solver.model == "rigid":         # no shell equation: the rigid pressure's
            p_n = (a * d["B"])[:, None] * Q - d["vdot"][:, None] * d["f"]    # moments (M10)
            return a, d["B"], p_n, Q
        frame = None
        if d.get("moving") is not None:          # the frame's d'Alembert load (M7), wetted
            gs = self.solver.motion.gs
            frame = ((d["vdot"] - gs) * (d["stage"] > 0))[:, None] * self.solver.system.P
        p_n = loads.pressure_modes(d["bddot"], d["K_alpha_b"], self.snapshots.gamma, frame)
        return a, d["B"], p_n, Q

    def pressure(self, r, method: str = "improved") -> np.ndarray:
        """Hydrodynamic pressure p(r, t) [Pa] at radii r [m], shape (T, X).

        'improved' (3.41): singular term plus the series of p~_n (3.42); 'series' (3.33): the
        plain modal series (slow near the contact line); 'rigid' (3.43): the rigid cone's
        pressure at the same wetted radius a."""
        if not isinstance(method, str) or method not in ("improved", "series", "rigid"):
            raise ValueError(f"method must be 'improved', 'series' or 'rigid', got {method!r}")
        r = check_positions("r", r, self.cone.R, include_zero=True)
        rr = np.minimum(r / self.cone.R, 1.0)
        a, B, p_n, Q = self._loads()
        p = loads.pressure(rr, a, B, p_n, Q, self.tables.modes.psi(rr), self.stage == 1, method)
        return p * self.cone.p_scale

    @property
    def F_series(self) -> np.ndarray:
        """Force by the series (3.44) [N]; converges slowly near a = R (NOTES)."""
        a, B, p_n, Q = self._loads()
        moments = loads.psi_moments(self.tables.modes, a)            # int_0^a psi r dr
        return loads.force_series(a, B, p_n, Q, moments) * self.cone.F_scale

    def as_dict(self) -> dict:
        return {"t": self.t, "a": self.a, "adot": self.adot, "b": self.b, "stage": self.stage,
                "F": self.F, "V": self.V, "z": self.z, "acc": self.acc,
                "m_added": self.m_added}
