"""Validation of inputs, shared by every layer: each check names the parameter, its value and
the allowed range (TypeError for a non-number, bools included; ValueError for a number out of
range)."""

from __future__ import annotations

import math
import numbers

import numpy as np

__all__ = ["check_real", "check_positive_int", "check_finite_positive", "real_array",
           "check_times", "check_positions"]


def check_real(name: str, value, allowed: str = "") -> float:
    """`value` as a float if it is a real number: int, float, a numpy real scalar or a 0-d real
    array; never a bool (True is not 1 m/s). TypeError naming `name` and `allowed` otherwise."""
    if type(value) is float:            # the common case, before the slower ABC checks
        return value
    if isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "iuf":
        return float(value)
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        where = f" {allowed}" if allowed else ""
        raise TypeError(f"{name} must be a real number{where}, got {value!r} "
                        f"({type(value).__name__})")
    return float(value)


def check_finite_positive(name: str, value, unit: str) -> float:
    value = check_real(name, value, f"> 0 {unit}")
    if not math.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name} must be finite and > 0 {unit}, got {value!r}")
    return value


def check_positive_int(name: str, value, low: int = 1, high: int | None = None) -> int:
    """Validate an integer count such as the number of modes; return it as int.

    Accepts ints, numpy integers and integral floats (20.0); rejects bools, strings, NaN."""
    allowed = f"in {low}..{high}" if high is not None else f">= {low}"
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value[()]
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be an integer {allowed}, got {value!r} "
                        f"({type(value).__name__})")
    if not float(value).is_integer():
        raise ValueError(f"{name} must be an integer {allowed}, got {value!r}")
    value = int(value)
    if value < low or (high is not None and value > high):
        raise ValueError(f"{name} must be {allowed}, got {value}")
    return value


def real_array(name: str, values, allowed: str) -> np.ndarray:
    """values as a float array; TypeError for bools, strings, complex or other non-reals."""
    raw = values if isinstance(values, np.ndarray) else np.asarray(values, dtype=object)
    kind = raw.dtype.kind
    if kind == "O":
        for i, v in enumerate(raw.reshape(-1)):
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


def check_times(times, name: str = "times", t_end: float | None = None,
                allow_empty: bool = True) -> np.ndarray:
    """A 1-D float array of finite times >= 0 s in increasing order (and <= t_end if given)."""
    t = real_array(name, times, "(times >= 0 s)")
    if t.ndim != 1 or (t.size == 0 and not allow_empty):
        what = "a" if allow_empty else "a non-empty"
        raise ValueError(f"{name} must be {what} 1-D array of times in s, got shape {t.shape}")
    bad = ~np.isfinite(t) | ~(t >= 0)
    if np.any(bad):
        raise ValueError(f"{name} must hold finite times >= 0 s, got {_first_bad(t, bad)}")
    if np.any(np.diff(t) < 0):
        i = int(np.flatnonzero(np.diff(t) < 0)[0])
        raise ValueError(f"{name} must be sorted in increasing order, got {name}[{i}] = "
                         f"{float(t[i])!r} > {name}[{i + 1}] = {float(t[i + 1])!r}")
    if t_end is not None and t.size and t[-1] > t_end * (1 + 1e-12):
        raise ValueError(f"{name} must lie in [0, t_end] = [0, {t_end}] s, got "
                         f"{name}[-1] = {float(t[-1])!r}")
    return t


def check_positions(name: str, values, R: float, include_zero: bool) -> np.ndarray:
    """Positions along the generator or radii in m: a scalar or a 1-D array within [0, R]
    (or (0, R]), returned as a 1-D float array."""
    interval = f"[0, R] = [0, {R}] m" if include_zero else f"(0, R] = (0, {R}] m"
    x = np.atleast_1d(real_array(name, values, f"in {interval}"))
    if x.ndim != 1:
        raise ValueError(f"{name} must be a number or a 1-D array in {interval}, got shape "
                         f"{x.shape}")
    low_bad = ~(x >= 0) if include_zero else ~(x > 0)
    bad = ~np.isfinite(x) | low_bad | (x > R * (1 + 1e-12))
    if np.any(bad):
        raise ValueError(f"{name} must lie in {interval}, got {_first_bad(x, bad)}")
    return x
