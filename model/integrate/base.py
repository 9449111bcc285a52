"""The contracts between the integrators and what they integrate, and the dense output.

System (what a stepper integrates in the variable a from 0 to 1; dynamics.ImpactSystem):
    size                       number of unknowns n
    rhs(a, Y) -> (K, n)        dy/da at K points (a (K,), Y (K, n)); a row of NaN where the
                               right-hand side is undefined (the stepper then shrinks its step)
    point(a, y) -> Point       the state at one point: time, Wagner terms, slope (dy/da)
    jacobian(a, y) -> (n, n)   d(dy/da)/dy
    typical_scales() -> (b, q) expected magnitudes of the two halves of y (error floors)
A system that also offers `jacobian_parts` and `compiled_inputs` can be stepped by the
compiled Radau kernel (kernel.py).

Stepper (every integrator): `step() -> Step`, the last accepted step from a0 to a1 with its
dense output and `end`, the system's Point at a1; attributes a, y (where the next step
starts) and the counters nsteps, nfev, njev, nlu; `get_state()` / `set_state(data)` give
and take what continues the run (plain data and numpy arrays, no reference to the system;
`adopt_state(data)` takes it without a copy, for data made for the stepper alone).
The stepping sequence depends on the error control only, never on where the caller wants
output, so results do not depend on the output grid.
"""

from __future__ import annotations

import copy

import numpy as np

from ..core.checks import check_real

__all__ = ["Step", "Stepper", "check_options", "check_rtol", "check_atol", "check_da",
           "DEFAULT_RTOL", "RTOL_RANGE", "ATOL_RANGE", "DA_RANGE"]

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


class Stepper:
    """What every integrator shares: the system, the counters and the saved state."""

    _not_state = ("sys",)          # attributes that are not part of the saved state
    # saved, but fixed by the method and the system: a restored state must hold the values
    # of a fresh stepper of the same solver (state_data.stepper_from_data; the length n is
    # checked against y there for every stepper)
    _fixed: tuple = ()
    can_restart = False            # restart() goes on from a new (a, y) in the middle of a run

    def __init__(self, system, y0):
        self.sys = system
        self.a, self.y = 0.0, np.array(y0, float)
        self.nsteps = self.nfev = self.njev = self.nlu = 0

    def step(self) -> "Step":
        raise NotImplementedError

    def restart(self, a, y, end=None):
        """Go on from (a, y) (`end` the system's Point there, made by the stepper if None)
        with no memory of the steps before: where the right-hand side changes (an input
        speed's next interval). Returns the Point it goes on from."""
        raise NotImplementedError(f"{type(self).__name__} cannot restart in the middle of the "
                                  "run (an input speed needs a Radau IIA method)")

    def get_state(self) -> dict:
        return copy.deepcopy({k: v for k, v in self.__dict__.items()
                              if k not in self._not_state})

    def set_state(self, data: dict) -> None:
        self.adopt_state(copy.deepcopy(data))

    def adopt_state(self, data: dict) -> None:
        """set_state for a `data` made for this stepper alone, taken as it is (no copy): what
        state_data.stepper_from_data builds from a saved state, which shares nothing."""
        self.__dict__.update(data)


class Step:
    """An accepted step from a0 to a1 with y(a) = sum_k coef[k] s^k, s = (a - a0)/(a1 - a0),
    or with a scipy DenseOutput; `end` is the system's Point at (a1, y1)."""

    def __init__(self, a0, a1, y0, y1, coef=None, dense=None, end=None):
        self.a0, self.a1, self.y0, self.y1 = a0, a1, y0, y1
        self.coef, self.dense, self.end = coef, dense, end

    def y_many(self, a) -> np.ndarray:
        """y at the abscissae a, shape (K,) -> (K, n), y0 at or before a0, y1 at or after a1.

        One Horner pass over (K, n) (or one call of scipy's DenseOutput, which takes arrays);
        DenseOutput's matrix product over the abscissae agrees with it to rounding."""
        a = np.asarray(a, dtype=float).reshape(-1)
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
        step and root-finding iterate would cost more than the arithmetic: polynomial steps
        of one shape are stacked once and evaluated in one Horner pass, point by point the
        operations of y_many; others (scipy's DenseOutput) by their own y_many."""
        starts = np.asarray(starts)
        if not (all(st.coef is not None for st in steps)
                and len({st.coef.shape for st in steps}) == 1):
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
    (s of shape (K, 1))."""
    out = coef[-1] * np.ones_like(s)
    for c in coef[-2::-1]:
        out = out * s + c
    return out


def _clamp(out, a, a0, a1, y0, y1):
    """The ends: y0 at or before a0, y1 at or after a1 (a1 wins if a0 = a1)."""
    out = np.asarray(out, dtype=float)              # a new array: written in place
    for mask, end in ((a <= a0, y0), (a >= a1, y1)):
        if mask.any():
            out[mask] = end if np.ndim(end) == 1 else end[mask]
    return out


def hermite(a0, a1, y0, y1, f0, f1):
    """Cubic Hermite coefficients in s from end values and slopes dy/da."""
    h = a1 - a0
    d = y1 - y0
    return np.array([y0, h * f0, 3 * d - h * (2 * f0 + f1), -2 * d + h * (f0 + f1)])
