"""A stepper's state and a step as plain data, and back, checked (`Solver.get_state_data`).

A saved state may be written to a file and come back from anyone (an FMU's serialised
state), so it must be data that cannot run code when it is read: numbers, strings, None,
numpy arrays and lists, tuples and dicts of them. A stepper's state (its attributes but the
system, `Stepper.get_state`) also holds a few objects, each turned into a dict naming its
kind: the step's end `Point` (dynamics/impact.py), the compiled kernel's
`IterationMatrices` (kernel.py: the constructor's arguments and the byte buffer), slices
(the error blocks); numpy's LU factors are (lu, piv) pairs of arrays.

Back from data, everything is checked against a fresh stepper of the same solver before the
state is given to it: the attribute names (no name that would hide a method or a class
constant), the types of what the fresh stepper holds, the shapes of the known fields (y, f,
Z_prev, the Jacobian and its parts, the factors), finiteness, ranges (0 <= a <= 1, h > 0,
counters), that the factors fit the backend named in the state, and the kernel's matrices
before the C code ever sees them: their buffer exactly of the layout of their arguments,
every integer (pivot) an index in [0, N), every floating value finite. Anything else raises
ValueError or TypeError naming the field.
"""

from __future__ import annotations

import functools
import inspect

import numpy as np

from ..core import statedata
from ..core.tables import N_MAX
from ..dynamics.impact import Point
from . import kernel
from .base import Step

__all__ = ["to_plain", "step_to_data", "step_from_data", "stepper_to_data",
           "stepper_from_data"]

_POINT_FIELDS = Point.__slots__
_MAX_SIZE = 1000                     # bound on the integer arguments of IterationMatrices
_BACKENDS = ("numpy", "compiled")


# ---------------------------------------------------------------------------- to data
@functools.cache
def _matrices_args() -> tuple:
    # once: inspect.signature cost ~0.1 ms of every restore
    return tuple(inspect.signature(kernel.IterationMatrices).parameters)


def to_plain(x):
    """x as plain data: arrays copied, the known objects as dicts naming their kind;
    ValueError for anything else."""
    if isinstance(x, kernel.IterationMatrices):
        return {"kind": "IterationMatrices",
                "args": {name: getattr(x, name) for name in _matrices_args()},
                "buf": x.buf.copy()}
    if isinstance(x, Point):
        return {"kind": "Point", **{k: to_plain(getattr(x, k)) for k in _POINT_FIELDS}}
    if isinstance(x, slice):
        return {"kind": "slice", "start": x.start, "stop": x.stop, "step": x.step}
    if isinstance(x, np.ndarray):
        return np.array(x)
    if isinstance(x, (list, tuple)):
        return type(x)(to_plain(v) for v in x)
    if x is None or isinstance(x, (bool, int, float, str, np.generic)):
        return x
    raise ValueError(f"a {type(x).__name__} cannot be saved as data")


def step_to_data(step: Step) -> dict:
    """A step with polynomial dense output (scipy's DenseOutput cannot be saved: ValueError)."""
    if step.dense is not None or step.coef is None:
        raise ValueError("a step with scipy's dense output cannot be saved as data")
    return {"a0": step.a0, "a1": step.a1, "y0": np.array(step.y0), "y1": np.array(step.y1),
            "coef": np.array(step.coef), "end": None if step.end is None else to_plain(step.end)}


def stepper_to_data(stepper) -> dict:
    """The stepper's attributes but the system (those `get_state` saves) as plain data;
    ValueError for a stepper holding other objects (scipy's solvers)."""
    out = {}
    for key, value in stepper.__dict__.items():
        if key in stepper._not_state:
            continue
        try:
            out[key] = to_plain(value)
        except ValueError:
            raise ValueError(f"the state of {type(stepper).__name__} cannot be saved as data "
                             f"(its {key!r} is a {type(value).__name__})") from None
    return out


# -------------------------------------------------------------------------- from data
def _from_plain(what: str, x):
    """Inverse of to_plain, checked: numbers and arrays finite, known kinds only."""
    if isinstance(x, dict):
        kind = x.get("kind")
        if kind == "IterationMatrices":
            return _matrices_from_data(what, x)
        if kind == "Point":
            return _point_from_data(what, x)
        if kind == "slice":
            d = statedata.fields(what, x, ("kind", "start", "stop", "step"))
            ends = [None if d[k] is None else statedata.count(f"{what} {k}", d[k])
                    for k in ("start", "stop", "step")]
            return slice(*ends)
        raise ValueError(f"{what}: unknown object {str(kind)[:40]!r}")
    if isinstance(x, np.ndarray):
        return statedata.array(what, x, (None,) * x.ndim, "fcib")
    if isinstance(x, (list, tuple)):
        return type(x)(_from_plain(f"{what}[{i}]", v) for i, v in enumerate(x))
    if x is None or isinstance(x, (bool, np.bool_, str)):
        return x
    if isinstance(x, (int, np.integer)):
        return x
    if isinstance(x, (float, np.floating)):
        return statedata.real(what, x)
    raise TypeError(f"{what}: a {type(x).__name__} is not plain data")


def _matrices_from_data(what, d) -> kernel.IterationMatrices:
    d = statedata.fields(what, d, ("kind", "args", "buf"))
    names = _matrices_args()
    args = statedata.fields(f"{what} args", d["args"], names)
    for name in names:
        value = args[name]
        if isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)):
            statedata.count(f"{what} {name}", value, _MAX_SIZE)
        else:
            statedata.real(f"{what} {name}", value)
    N, K = args.get("N"), args.get("K")
    if not (isinstance(N, int) and 1 <= N <= N_MAX and isinstance(K, int) and 1 <= K <= 64):
        raise ValueError(f"{what}: N = {N!r}, K = {K!r} out of range")
    it = kernel.IterationMatrices(**{k: args[k] for k in names})
    buf = statedata.shaped(f"{what} buf", d["buf"], (len(it.buf),), "u")   # copied below
    it.buf[:] = buf
    for name in it.offsets:
        view = it.view(name)
        if view.dtype.kind in "fc" and not np.isfinite(view).all():
            raise ValueError(f"{what} {name}: values that are not finite")
        if view.dtype.kind == "i" and not ((view >= 0) & (view < N)).all():
            raise ValueError(f"{what} {name}: pivot indices out of range")
    return it


def _parts(what, parts, n):
    """The Jacobian in parts (ImpactSystem.jacobian_parts): (a', M0, u, g), with motion
    (a', G^-1, u, g, w)."""
    N = n // 2
    if not (isinstance(parts, tuple) and len(parts) in (4, 5)):
        raise ValueError(f"{what}: not the Jacobian's parts (a', M0, u, g[, w])")
    statedata.real(f"{what} a'", parts[0])
    statedata.shaped(f"{what} M0", parts[1], (N, N))
    statedata.shaped(f"{what} u", parts[2], (n,))
    statedata.shaped(f"{what} g", parts[3], (n,))
    if len(parts) == 5:
        statedata.shaped(f"{what} w", parts[4], (N,))
    return parts


def _point_from_data(what, d, n=None) -> Point:
    d = statedata.fields(what, d, ("kind",) + _POINT_FIELDS)
    y = statedata.array(f"{what} y", d["y"], (n,))
    n = len(y)
    parts = d["parts"]
    if parts is not None:
        parts = _parts(f"{what} parts", _from_plain(f"{what} parts", parts), n)
    return Point(statedata.real(f"{what} a", d["a"], 0.0, 1.0), y,
                 statedata.real(f"{what} t", d["t"]), statedata.real(f"{what} num", d["num"]),
                 statedata.real(f"{what} den", d["den"]),
                 statedata.array(f"{what} slope", d["slope"], (n,)), parts)


def step_from_data(data, n: int) -> Step:
    """Inverse of step_to_data for states of length n, checked: 0 <= a0 <= a1 <= 1, y0, y1
    finite (n,), coef finite (m, n) with 1 <= m <= 64, end None or a Point."""
    d = statedata.fields("step", data, ("a0", "a1", "y0", "y1", "coef", "end"))
    a0 = statedata.real("step a0", d["a0"], 0.0, 1.0)
    a1 = statedata.real("step a1", d["a1"], a0, 1.0)
    coef = statedata.array("step coef", d["coef"], (None, n))
    if not 1 <= len(coef) <= 64:
        raise ValueError(f"step coef: {len(coef)} coefficients")
    end = None if d["end"] is None else _point_from_data("step end", d["end"], n)
    return Step(a0, a1, statedata.array("step y0", d["y0"], (n,)),
                statedata.array("step y1", d["y1"], (n,)), coef=coef, end=end)


def _kind(x) -> str:
    if isinstance(x, (bool, np.bool_)):
        return "bool"
    if isinstance(x, (int, float, np.integer, np.floating)):
        return "number"
    return type(x).__name__


def stepper_from_data(stepper, data) -> dict:
    """The attributes to give `stepper.set_state`, from `data` (stepper_to_data of a stepper
    of the same solver), checked against `stepper`, a fresh one of that solver (see the
    module docstring)."""
    if not isinstance(data, dict):
        raise TypeError("stepper: expected a dict")
    cls, fresh, n = type(stepper), stepper.__dict__, len(stepper.y)
    out = {}
    for key, value in data.items():
        if not (isinstance(key, str) and key.isidentifier()) or key.startswith("__") or \
                key in stepper._not_state or (key not in fresh and hasattr(cls, key)):
            raise ValueError(f"stepper: {str(key)[:40]!r} is not a field of {cls.__name__}")
        value = _from_plain(f"stepper {key}", value)
        mine = fresh.get(key)
        if mine is not None and _kind(mine) != _kind(value):
            raise TypeError(f"stepper {key}: a {_kind(value)} where {cls.__name__} holds a "
                            f"{_kind(mine)}")
        out[key] = value
    missing = sorted(k for k in fresh if k not in stepper._not_state and k not in out)
    if missing:
        raise ValueError(f"stepper: fields missing: {missing}")
    _check_fields(out, n, cls.__name__, getattr(stepper, "stages", None))
    for key in stepper._fixed:
        if key in fresh and out.get(key) != fresh[key]:
            raise ValueError(f"stepper {key}: {str(out.get(key))[:60]} is not this solver's "
                             f"{str(fresh[key])[:60]} (fixed by its method and system)")
    return out


def _check_fields(d: dict, n: int, name: str, stages=None) -> None:
    """The fields every stepper of the Stepper contract has, and Radau IIA's."""
    statedata.real("stepper a", d["a"], 0.0, 1.0)
    statedata.shaped("stepper y", d["y"], (n,))
    for key in ("nsteps", "nfev", "njev", "nlu", "nrejected", "n_steps", "k_step", "n"):
        if key in d:
            statedata.count(f"stepper {key}", d[key])
    if "n" in d and d["n"] != n:
        raise ValueError(f"stepper n = {d['n']!r}, not {n}")
    if "f" in d:
        statedata.shaped("stepper f", d["f"], (n,))
    for key in ("h", "h_prev", "h_lu"):
        if d.get(key) is not None and not statedata.real(f"stepper {key}", d[key]) > 0:
            raise ValueError(f"stepper {key} = {d[key]!r} is not a step size > 0")
    if d.get("Z_prev") is not None:
        # the previous step's stages, extrapolated from its length h_prev
        statedata.shaped("stepper Z_prev", d["Z_prev"], (stages, n))
        if d.get("h_prev") is None:
            raise ValueError("stepper h_prev: None, but Z_prev holds a previous step")
    if "end" in d and not isinstance(d["end"], Point):
        raise TypeError("stepper end: not a Point")
    if isinstance(d.get("end"), Point) and len(d["end"].y) != n:
        raise ValueError(f"stepper end: a point of {len(d['end'].y)} unknowns, not {n}")
    if "blocks" in d:
        blocks = d["blocks"]
        if not (isinstance(blocks, list) and all(isinstance(b, slice) for b in blocks)
                and all(b.stop is not None and b.stop <= n for b in blocks)):
            raise ValueError("stepper blocks: not slices of the state")
        atol = d.get("atol_blocks")
        if not (isinstance(atol, tuple) and len(atol) == len(blocks)
                and all(statedata.real("stepper atol_blocks", x) > 0 for x in atol)):
            raise ValueError("stepper atol_blocks: not one floor > 0 per block")
    if "backend_name" not in d:
        return
    backend = statedata.text("stepper backend_name", d["backend_name"], _BACKENDS)
    J, LU = d.get("J"), d.get("LU")
    if J is not None:
        if not isinstance(d.get("jac_fresh"), (bool, np.bool_)):
            # a step that keeps J reads whether it is fresh (a fuzzed state without it: an
            # AttributeError at the first rejected step)
            raise ValueError("stepper jac_fresh: missing or not a bool, though J holds a "
                             "Jacobian")
        if backend == "compiled":
            _parts("stepper J", J, n)
        else:
            statedata.shaped("stepper J", J, (n, n))
    if LU is None:
        return
    if backend == "compiled":
        if not isinstance(LU, kernel.IterationMatrices) or LU.N != n // 2:
            raise ValueError(f"stepper LU: not the compiled iteration matrices of {name}")
        return
    if not isinstance(LU, list) or not LU:
        raise ValueError("stepper LU: not a list of LU factors")
    for i, pair in enumerate(LU):
        if not (isinstance(pair, tuple) and len(pair) == 2):
            raise ValueError(f"stepper LU {i}: not (lu, piv)")
        statedata.shaped(f"stepper LU {i}", pair[0], (n, n), "fc")
        piv = statedata.shaped(f"stepper LU {i} pivots", pair[1], (n,), "i")
        if not ((piv >= 0) & (piv < n)).all():
            raise ValueError(f"stepper LU {i}: pivot indices out of range")

