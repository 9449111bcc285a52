"""The expensive tables of one truncation (N modes, Poisson ratio nu), built once and shared.

Holds the plate modes (3.1)-(3.4), the hydrodynamic tables Q, Q', S, f (3.13)-(3.15), (3.36),
(3.38), and the stiffness K0 = D and T (3.18), so that K = D + delta T for any cone. The
hydrodynamic part depends on N only and the stiffness on (N, nu): each is cached in memory
for the process and on disk (see cache.py).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from .cache import load_or_build
from .checks import check_positive_int, check_real
from .hydro import HydroTables
from .modes import PlateModes
from .shell import ModeIntegrals, stiffness_T

__all__ = ["Tables", "get_tables", "clear_memory_cache", "memory_cache_info", "N_MAX"]

N_MAX = 200     # beyond this C_n = e^-lambda underflows in the small-argument branches


@dataclass(frozen=True, eq=False)
class Tables:
    n_modes: int
    nu: float
    modes: PlateModes
    hydro: HydroTables
    T: np.ndarray
    _points: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    POINT_SETS = 32        # point sets remembered per Tables (gauges, plot grids)

    def _at_points(self, kind: str, x, build):
        """`build(x)` for a set of points x/R, remembered: every run of a sweep evaluates
        the same gauges and the same w_max grid, and the Bessel functions of psi and the
        integrals of (2.17)-(2.18) cost more than a loose-tolerance integration."""
        x = np.ascontiguousarray(x, dtype=float)
        key = (kind, x.shape, x.tobytes())
        hit = self._points.get(key)
        if hit is None:
            hit = build(x)
            if len(self._points) >= self.POINT_SETS:
                self._points.pop(next(iter(self._points)))
            self._points[key] = hit
        return hit

    def psi(self, x) -> np.ndarray:
        """psi_n(x/R), shape (N, *x.shape), read-only and shared (see _at_points)."""
        def build(x):
            out = self.modes.psi(x)
            out.setflags(write=False)
            return out
        return self._at_points("psi", x, build)

    def mode_integrals(self, x) -> ModeIntegrals:
        """ModeIntegrals at the points x/R in (0, 1] (shell.py), shared (see _at_points);
        its arrays are read-only."""
        def build(x):
            mi = ModeIntegrals(self.modes, self.nu, x)
            for v in vars(mi).values():
                if isinstance(v, np.ndarray):
                    v.setflags(write=False)
            return mi
        return self._at_points("integrals", x, build)

    @property
    def lam4(self) -> np.ndarray:
        """diagonal of D = diag(lambda_n^4)"""
        return self.modes.lam**4

    def K(self, delta: float) -> np.ndarray:
        """stiffness D + delta T of (3.19)"""
        return np.diag(self.lam4) + delta * self.T

    def M(self, gamma: float, a: float = 1.0) -> np.ndarray:
        """mass I + gamma S(a) of (3.19)"""
        S = self.hydro.S1 if a == 1.0 else self.hydro.S(a)
        return np.eye(self.n_modes) + gamma * S


def _check_arrays(arrays: dict, shapes: dict) -> None:
    """Raise ValueError unless each array is real, finite and of the expected shape (None: any
    length on that axis); the cache then rebuilds the file."""
    for name, shape in shapes.items():
        x = arrays[name]
        if x.dtype.kind != "f" or x.ndim != len(shape) or any(
                n is not None and n != m for n, m in zip(shape, x.shape, strict=True)):
            raise ValueError(f"array {name} has dtype {x.dtype} and shape {x.shape}, expected "
                             f"floats of shape {shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"array {name} holds non-finite values")


def _check_hydro(n_modes: int, d: dict) -> None:
    N, P = n_modes, len(d["breaks"])
    _check_arrays(d, {"lam": (N,), "A": (N,), "breaks": (None,), "coef": (P - 1, None, N, 2),
                      "S_breaks": (P, N, N), "f_breaks": (P, N)})
    b = d["breaks"]
    if not (P >= 2 and b[0] == 0.0 and b[-1] == 1.0 and np.all(np.diff(b) > 0)):
        raise ValueError("panel breaks do not increase from 0 to 1")


@functools.lru_cache(maxsize=None)
def _hydro(n_modes: int) -> HydroTables:
    def build():
        modes = PlateModes(n_modes)
        h = HydroTables(modes)
        return {"lam": modes.lam, "A": modes.A, "breaks": h.interp.breaks,
                "coef": h.interp.coef, "S_breaks": h.S_breaks, "f_breaks": h.f_breaks}
    d = load_or_build("hydro", f"N{n_modes}", build,
                      required=("lam", "A", "breaks", "coef", "S_breaks", "f_breaks"),
                      check=lambda d: _check_hydro(n_modes, d))
    modes = PlateModes(n_modes, lam=d["lam"], amplitude=d["A"])
    return HydroTables(modes, d["breaks"], d["coef"], d["S_breaks"], d["f_breaks"])


@functools.lru_cache(maxsize=None)
def _tables(n_modes: int, nu: float) -> Tables:
    hydro = _hydro(n_modes)
    T = load_or_build("shell", f"N{n_modes}-nu{nu!r}",
                      lambda: {"T": stiffness_T(hydro.modes, nu)}, required=("T",),
                      check=lambda d: _check_arrays(d, {"T": (n_modes, n_modes)}))["T"]
    return Tables(n_modes, nu, hydro.modes, hydro, T)


def clear_memory_cache() -> None:
    """Forget the tables held in memory (the disk cache stays): the next get_tables call
    loads or builds them again, e.g. after pointing CONEFMU_CACHE_DIR elsewhere."""
    _tables.cache_clear()
    _hydro.cache_clear()


def memory_cache_info() -> dict:
    """How many tables this process has built or loaded into memory since it started (or
    since clear_memory_cache): {"tables": per (N, nu), "hydro": per N}, from the caches'
    own miss counters (functools.lru_cache), so a sweep can show they are made once per
    worker process, not once per scene."""
    return {"tables": _tables.cache_info().misses, "hydro": _hydro.cache_info().misses}


def get_tables(n_modes: int = 20, nu: float = 0.3) -> Tables:
    """The shared tables for N modes and Poisson ratio nu (built on first use)."""
    n_modes = check_positive_int("n_modes", n_modes, 1, N_MAX)
    value = check_real("nu", nu, "in (0, 0.5)")
    if not (0.0 < value < 0.5):
        raise ValueError(f"nu must be in (0, 0.5), got {nu!r}")
    return _tables(n_modes, value)
