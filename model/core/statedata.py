"""Checks for the plain data of a saved state (`Solver.get_state_data`, the FMU's state).

A saved state may come back from a file someone else wrote. It holds only numbers, strings,
None, numpy arrays and lists, tuples and dicts of them; every `from_data` / `set_state_data`
checks what it is given with these helpers (types, shapes, dtypes, finiteness, ranges) and
raises TypeError or ValueError naming the field before anything is built from it; arrays
come back copied.
"""

from __future__ import annotations

import math
import numbers

import numpy as np

__all__ = ["fields", "real", "optional_real", "count", "text", "shaped", "array"]


def fields(what: str, data, names) -> dict:
    """data as a dict with exactly the keys `names`."""
    if not isinstance(data, dict):
        raise TypeError(f"{what}: expected a dict, got {type(data).__name__}")
    if set(data) != set(names):
        missing, extra = sorted(set(names) - set(data)), sorted(map(str, set(data) - set(names)))
        raise ValueError(f"{what}: fields do not match (missing {missing}, unexpected {extra})")
    return data


def real(what: str, x, low: float = -math.inf, high: float = math.inf):
    """A finite real number (float, int or numpy real scalar, not bool) in [low, high],
    returned as it is (a numpy float64 stays one: a restored run repeats to the last bit)."""
    if type(x) is not float and (isinstance(x, (bool, np.bool_)) or  # (float: no ABC check)
                                 not isinstance(x, numbers.Real)):
        raise TypeError(f"{what}: expected a real number, got {type(x).__name__}")
    if not (math.isfinite(x) and low <= x <= high):
        raise ValueError(f"{what} = {x!r} is not a finite number in [{low}, {high}]")
    return x


def optional_real(what: str, x, low: float = -math.inf, high: float = math.inf):
    """None, or a number as `real` checks it."""
    return None if x is None else real(what, x, low, high)


def count(what: str, x, high: int = 2**62) -> int:
    """An int (not bool) in [0, high]."""
    if type(x) is not int and not isinstance(x, np.integer):
        raise TypeError(f"{what}: expected an integer count, got {type(x).__name__}")
    if not 0 <= x <= high:
        raise ValueError(f"{what} = {x!r} is not a count in [0, {high}]")
    return x


def text(what: str, x, choices=None) -> str:
    """A str, one of `choices` if given."""
    if not isinstance(x, str):
        raise TypeError(f"{what}: expected a string, got {type(x).__name__}")
    if choices is not None and x not in choices:
        raise ValueError(f"{what} = {x!r} is not one of {', '.join(map(repr, choices))}")
    return x


_all = np.logical_and.reduce     # ndarray.all without its Python wrapper (~1 us a call)
_ITEMSIZE = {"f": (8,), "c": (16,), "i": (4, 8), "u": (1,), "b": (1,)}


def shaped(what: str, x, shape, kinds: str = "f") -> np.ndarray:
    """x itself, checked to be a numpy array of the given shape (None: any size on that
    axis) and dtype kind (f float64, c complex128, i int32/int64, u uint8, b bool): for what
    `array` has checked and copied already, looked at again for its place in the state."""
    if not isinstance(x, np.ndarray):
        raise TypeError(f"{what}: expected a numpy array, got {type(x).__name__}")
    kind = x.dtype.kind
    if kind not in kinds or x.dtype.itemsize not in _ITEMSIZE.get(kind, ()):
        raise TypeError(f"{what}: dtype {x.dtype} is not of kind {kinds!r}")
    if x.shape != shape and (x.ndim != len(shape) or any(
            n is not None and n != m for n, m in zip(shape, x.shape, strict=True))):
        raise ValueError(f"{what}: shape {x.shape} is not {tuple(shape)}")
    return x


def array(what: str, x, shape, kinds: str = "f") -> np.ndarray:
    """A copy of x, a numpy array as `shaped` checks it, finite if floating. A copy (in x's
    memory order), so what is built from a state never shares memory with it: the same
    state can be restored again, and a stepper takes what it is given as its own
    (Stepper.adopt_state) without a deep copy."""
    shaped(what, x, shape, kinds)
    if x.dtype.kind in "fc" and not _all(np.isfinite(x), axis=None):
        raise ValueError(f"{what}: values that are not finite")
    return x.copy(order="K")
