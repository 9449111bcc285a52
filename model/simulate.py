"""`simulate`: a run of the Solver sampled at given times, with loads, deflections, strains.

Loads (§3.3): the pressure by the improved series (3.41)-(3.42), the plain series (3.33)-(3.34)
and the rigid cone (3.43); the force exactly, F = 2 pi (a B + sum b''_n f_n(a)) (NOTES), and
by the series (3.44). Strains by (2.19)-(2.20) with NOTES erratum 3 (tension positive).
All results in SI units; see shared INTERFACE conventions: fields of time have shape (T,),
fields of time and position (T, X), modal amplitudes (T, N) in metres.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field

import numpy as np
from scipy import special

from ._version import __version__
from .cone import Cone, check_positive_int, check_real
from .fidelity import resolve
from .solver import W_MAX_POINTS, Solver

__all__ = ["simulate", "Result", "default_times", "UNITS"]

UNITS = {"t": "s", "a": "m", "adot": "m/s", "b": "m", "bdot": "m/s", "F": "N",
         "F_series": "N", "t_star": "s", "stage": "1", "w": "m", "strain": "1", "p": "Pa"}


def default_times(cone: Cone, t_end: float | None = None, n: int = 601) -> np.ndarray:
    t_end = 3.0 * cone.T_sc if t_end is None else _check_t_end(t_end)
    n = check_positive_int("n", n, 1)
    return np.linspace(0.0, t_end, n)


def _check_t_end(t_end) -> float:
    value = check_real("t_end", t_end, "(a finite time > 0 s)")
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"t_end must be a finite time > 0 s, got {t_end!r}")
    return value


def _real_array(name: str, values, allowed: str) -> np.ndarray:
    """values as a float array; TypeError for bools, strings, complex or other non-reals."""
    raw = values if isinstance(values, np.ndarray) else np.asarray(values, dtype=object)
    kind = raw.dtype.kind
    if kind == "O":
        flat = raw.reshape(-1)
        for i, v in enumerate(flat):
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real):
                raise TypeError(f"{name} must hold real numbers {allowed}, got {name}[{i}] = "
                                f"{v!r} ({type(v).__name__})")
    elif kind not in "iuf":
        raise TypeError(f"{name} must hold real numbers {allowed}, got an array of dtype "
                        f"{raw.dtype}: {values!r}")
    return raw.astype(float)


def _first_bad(values: np.ndarray, bad: np.ndarray) -> str:
    i = int(np.flatnonzero(bad)[0])
    return f"{float(values.reshape(-1)[i])!r} at index {i}"


def _check_times(t_end, t_eval):
    t_eval = _real_array("t_eval", t_eval, "(times >= 0 s)")
    if t_eval.ndim != 1 or t_eval.size == 0:
        raise ValueError("t_eval must be a non-empty 1-D array of times in s, got shape "
                         f"{t_eval.shape}")
    bad = ~np.isfinite(t_eval) | ~(t_eval >= 0)
    if np.any(bad):
        raise ValueError(f"t_eval must hold finite times >= 0 s, got {_first_bad(t_eval, bad)}")
    if np.any(np.diff(t_eval) < 0):
        i = int(np.flatnonzero(np.diff(t_eval) < 0)[0])
        raise ValueError("t_eval must be sorted in increasing order, got t_eval[%d] = %r > "
                         "t_eval[%d] = %r" % (i, float(t_eval[i]), i + 1, float(t_eval[i + 1])))
    if t_end is not None and t_eval[-1] > t_end * (1 + 1e-12):
        raise ValueError(f"t_eval must lie in [0, t_end] = [0, {t_end}] s, got t_eval[-1] = "
                         f"{float(t_eval[-1])!r}")
    return t_eval


def _check_positions(name: str, values, R: float, include_zero: bool) -> np.ndarray:
    """Positions along the generator or radii in m: a scalar or a 1-D array within [0, R]
    (or (0, R]), returned as a 1-D float array."""
    interval = f"[0, R] = [0, {R}] m" if include_zero else f"(0, R] = (0, {R}] m"
    x = np.atleast_1d(_real_array(name, values, f"in {interval}"))
    if x.ndim != 1:
        raise ValueError(f"{name} must be a number or a 1-D array in {interval}, got shape "
                         f"{x.shape}")
    low_bad = ~(x >= 0) if include_zero else ~(x > 0)
    bad = ~np.isfinite(x) | low_bad | (x > R * (1 + 1e-12))
    if np.any(bad):
        raise ValueError(f"{name} must lie in {interval}, got {_first_bad(x, bad)}")
    return x


def simulate(cone: Cone, n_modes: int = 20, t_end: float | None = None, t_eval=None,
             method: str | None = None, model: str = "shell", fidelity=None,
             tolerance: float = 0.05, **options) -> "Result":
    """Run the water entry of `cone` and sample it at `t_eval` [s] (default: 601 points up to
    t_end, which defaults to 3 T_sc). `method` and `options` go to `Solver`.

    fidelity: None (use `model`); "rigid", "quasistatic", "plate" or "shell" (as model=);
    "auto": model.fidelity.plan(cone, rtol=tolerance, n_modes_max=n_modes) chooses the model,
    N and the solver rtol, and `result.plan` says why; or a model.fidelity.Plan to use.
    tolerance: relative error in (0, 1) for "auto" (model/fidelity.py defines it).

    Raises ValueError or TypeError for an invalid input (the message names the parameter,
    its value and the allowed range), WagnerBreakdown if the Wagner condition fails during the
    impact stage and SolverError if the integration fails."""
    if not isinstance(cone, Cone):
        raise TypeError(f"cone must be a model.Cone, got {type(cone).__name__}")
    if t_end is not None:
        t_end = _check_t_end(t_end)
    t_eval = _check_times(t_end, default_times(cone, t_end) if t_eval is None else t_eval)
    kwargs = dict(options)
    if method is not None:
        kwargs["method"] = method
    model, n_modes, kwargs, plan = resolve(cone, fidelity, tolerance, model, n_modes, kwargs)
    solver = Solver(cone, n_modes=n_modes, model=model, **kwargs)
    snaps = solver.sample(t_eval)
    result = Result(cone, solver, t_eval, snaps)
    result.plan = plan
    return result


@dataclass
class Result:
    cone: Cone
    solver: Solver = field(repr=False)
    t: np.ndarray
    snapshots: list = field(repr=False)

    def __post_init__(self):
        s = self.snapshots
        self.a = np.array([x.a for x in s])
        self.adot = np.array([x.adot for x in s])
        self.b = np.array([x.b for x in s])
        self.bdot = np.array([x.bdot for x in s])
        self.stage = np.array([x.stage for x in s], dtype=int)
        self.F = np.array([x.F for x in s])
        star = self.solver.t_star
        self.t_star = None if star is None else star * self.cone.T_sc
        self.n_modes = self.solver.n_modes
        self.attrs = {"conefmu_version": __version__, "method": self.solver.method,
                      "model": self.solver.model, "n_modes": self.n_modes, "units": UNITS}

    @property
    def tables(self):
        return self.solver.tables

    def _dimless(self, key):
        return np.array([x.dimless[key] for x in self.snapshots])

    # ----------------------------------------------------------- structure

    def w(self, x) -> np.ndarray:
        """Normal deflection w(x, t) [m] (positive up), shape (T, X)."""
        x = _check_positions("x", x, self.cone.R, include_zero=True)
        return self.b @ self.tables.psi(np.minimum(x / self.cone.R, 1.0))

    def w_max(self, n_points: int = W_MAX_POINTS) -> np.ndarray:
        """Largest |w| over the shell at each time [m], shape (T,)."""
        n_points = check_positive_int("n_points", n_points, 2)
        x = np.linspace(0.0, self.cone.R, n_points)
        return np.abs(self.w(x)).max(axis=1)

    def strains(self, x) -> dict:
        """Physical strains (tension positive) at x [m] along the generator, each (T, X):
        xx_inner, xx_outer, tt_inner, tt_outer, and the membrane/bending parts (2.20)."""
        x = _check_positions("x", x, self.cone.R, include_zero=False)
        ops = self.solver.strain_operators(np.minimum(x / self.cone.R, 1.0))
        return {k: self.b @ v for k, v in ops.items()}

    # --------------------------------------------------------------- loads
    def pressure(self, r, method: str = "improved") -> np.ndarray:
        """Hydrodynamic pressure p(r, t) [Pa] at radii r [m], shape (T, X).

        'improved' (3.41): singular term plus the series of p~_n (3.42); 'series' (3.33): the
        plain modal series (slow near the contact line); 'rigid' (3.43): the rigid cone's
        pressure at the same wetted radius a."""
        if not isinstance(method, str) or method not in ("improved", "series", "rigid"):
            raise ValueError(f"method must be 'improved', 'series' or 'rigid', got {method!r}")
        r = _check_positions("r", r, self.cone.R, include_zero=True)
        rr = np.minimum(r / self.cone.R, 1.0)
        a = self.a / self.cone.R
        B = self._dimless("B")
        inside = rr[None, :] < a[:, None]
        gap = np.sqrt(np.where(inside, a[:, None] ** 2 - rr[None, :] ** 2, 1.0))
        singular = np.where(inside & (self.stage[:, None] == 1), 1.0 / gap, 0.0)
        if method == "rigid":
            p = np.where(self.stage[:, None] == 1, 8 * a[:, None] / np.pi**2 * singular, 0.0)
            return p * self.cone.p_scale
        p_n = self._p_n()
        psi = self.tables.modes.psi(rr)
        if method == "series":
            # (3.33) as printed, over the whole cone: its non-zero values on the dry part
            # are the truncation error the paper shows in fig. 11.
            return (p_n @ psi) * self.cone.p_scale
        Q = self.tables.hydro.Q(np.minimum(a, 1.0))
        p_tilde = p_n - (a * B)[:, None] * Q
        p = B[:, None] * singular + p_tilde @ psi
        # (3.41) holds on the wetted disc; p = 0 on the dry part during the impact stage
        p = np.where((self.stage[:, None] == 1) & ~inside, 0.0, p)
        return p * self.cone.p_scale

    def _p_n(self):
        """p_n of (3.34): (b'' + K b / alpha) / gamma in the paper's scales."""
        g = self._dimless("gamma")[0]
        return (self._dimless("bddot") + self._dimless("K_alpha_b")) / g

    @property
    def F_series(self) -> np.ndarray:
        """Force by the series (3.44) [N]; converges slowly near a = R (NOTES)."""
        a = self.a / self.cone.R
        B = self._dimless("B")
        Q = self.tables.hydro.Q(np.minimum(a, 1.0))
        p_tilde = self._p_n() - (a * B)[:, None] * Q
        moment = _psi_moments(self.tables.modes, a)                 # int_0^a psi r dr
        F = 2 * np.pi * (a * B * (a < 1) + (p_tilde * moment).sum(axis=1))
        return F * self.cone.F_scale

    def as_dict(self) -> dict:
        return {"t": self.t, "a": self.a, "adot": self.adot, "b": self.b, "stage": self.stage,
                "F": self.F}


def _psi_moments(modes, a):
    """int_0^a psi_n(r) r dr, shape (len(a), N), from int z Z0(z) dz = z Z1(z) for the Bessel
    parts (Y0 and K0 with their limits at 0 subtracted)."""
    a = np.atleast_1d(a)
    lam = modes.lam[None, :]
    z = lam * a[:, None]
    zs = np.maximum(z, 1e-300)
    # C_n [a J1 - a I1] / lam, with I1 scaled against C_n ~ e^-lam
    ci = modes.C_scaled[None, :] * np.exp(zs - lam) * special.ive(1, zs)
    cj = modes.C[None, :] * special.j1(zs)
    bessel = a[:, None] * (cj - ci - special.y1(zs) + (2 / np.pi) * special.k1(zs)) / lam
    out = modes.A[None, :] * (bessel - 4.0 / (np.pi * lam**2))
    return np.where(z > 1e-8, out, 0.0)
