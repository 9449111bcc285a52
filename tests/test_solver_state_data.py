"""A solver state as plain data (Solver.get_state_data / set_state_data, issue 16 Build 4).

The FMU writes this data in a byte format that holds nothing but numbers, strings and arrays
(conefmu/fmi/state.py); here the model's side: every kind of run continues bit for bit in a
new solver from its data (compiled kernel with its iteration matrices, the numpy fallback,
radau of order 5 with numpy's LU factors, RK4; constant speed, a free drop, an input speed;
saved in the impact and in the penetration stage), and data that could hurt or does not fit
is refused with ValueError/TypeError naming the field, the solver left as it was.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

import model
from model.dynamics.motion import InputSpeed
from model.integrate import kernel

CONE = model.Cone()
TIMES = np.linspace(0.0, 0.02, 41)          # t* = 0.0115 s: steps 23.. are the penetration
MASS = 1500.0


def _speed(t):
    return CONE.V * (1 - 5.0 * t)


MOTIONS = {"constant": (lambda: None, None), "free_drop": (lambda: model.FreeDrop(MASS), None),
           "input": (InputSpeed, _speed), "input_above": (InputSpeed, _speed)}
Z0 = {"input_above": 8e-3}      # contact in the second interval: gs = its slope, not 0


def _solver(method, motion, **options):
    make, _ = MOTIONS[motion]
    return model.Solver(CONE, n_modes=8, method=method, motion=make(), z0=Z0.get(motion, 0.0),
                        **options)


def _advance(solver, motion, i):
    speed = MOTIONS[motion][1]
    if speed is not None:
        solver.motion.extend(TIMES[i - 1], TIMES[i], speed(TIMES[i - 1]))
    return solver.advance_to(TIMES[i])


def _same(x, y):
    return (x.F == y.F and x.a == y.a and x.V == y.V and x.z == y.z
            and np.array_equal(x.b, y.b) and np.array_equal(x.bddot, y.bddot))


CASES = [("radau13", "constant", False), ("radau13", "constant", True),
         ("radau", "constant", False), ("paper-rk4", "constant", False),
         ("radau13", "free_drop", False), ("radau13", "input", False),
         ("radau13", "input_above", False)]


@pytest.mark.parametrize("k", [8, 30], ids=["impact", "penetration"])
@pytest.mark.parametrize("method, motion, numpy_kernel", CASES,
                         ids=[f"{m}-{mo}{'-numpy' if n else ''}" for m, mo, n in CASES])
def test_state_data_continues_bit_for_bit(method, motion, numpy_kernel, k, monkeypatch):
    """Saved after step k (mid-impact or in the penetration stage), the data deep-copied (it
    owns its arrays), restored in a new solver: every later output equal to the last bit, and
    the counters too. A stepper that keeps its factorisation is forced for the kernel and
    numpy paths (radau13 usually refreshes it after a step)."""
    if numpy_kernel:
        monkeypatch.setenv("CONEFMU_KERNEL", "numpy")
    options = {"da": 2e-3} if method == "paper-rk4" else {}
    a = _solver(method, motion, **options)
    for i in range(1, k + 1):
        _advance(a, motion, i)
    if k < 20 and getattr(a.stepper, "J", None) is not None:
        a.stepper._factor(a.stepper.h)
    data = copy.deepcopy(a.get_state_data())
    ref = [_advance(a, motion, i) for i in range(k + 1, len(TIMES))]
    b = _solver(method, motion, **options)
    b.set_state_data(data)
    got = [_advance(b, motion, i) for i in range(k + 1, len(TIMES))]
    assert all(_same(x, y) for x, y in zip(ref, got, strict=True))
    assert (b.nsteps, b.nfev, b.njev, b.nlu) == (a.nsteps, a.nfev, a.njev, a.nlu)
    if k > 23:
        assert b.penetration is not None and b.t_star == a.t_star


def _arrays(x, seen=None):
    """Every numpy array reachable from x (containers, objects' __dict__ and __slots__)."""
    seen = set() if seen is None else seen
    if id(x) in seen or x is None or isinstance(x, (str, bytes, int, float, type)):
        return []
    seen.add(id(x))
    if isinstance(x, np.ndarray):
        return [x]
    if isinstance(x, dict):
        items = list(x.values())
    elif isinstance(x, (list, tuple, set)):
        items = list(x)
    else:
        items = list(getattr(x, "__dict__", {}).values())
        items += [getattr(x, k) for k in getattr(type(x), "__slots__", ()) if hasattr(x, k)]
    return [a for item in items for a in _arrays(item, seen)]


@pytest.mark.parametrize("method, motion, numpy_kernel", CASES,
                         ids=[f"{m}-{mo}{'-numpy' if n else ''}" for m, mo, n in CASES])
def test_a_restored_solver_shares_no_memory_with_its_data(method, motion, numpy_kernel,
                                                         monkeypatch):
    """What set_state_data builds owns its arrays (statedata.array copies; the stepper takes
    what stepper_from_data built without a second copy, Stepper.adopt_state): the solver
    then runs on without touching the data, which restores the same run again."""
    if numpy_kernel:
        monkeypatch.setenv("CONEFMU_KERNEL", "numpy")
    options = {"da": 2e-3} if method == "paper-rk4" else {}
    a = _solver(method, motion, **options)
    for i in range(1, 9):
        _advance(a, motion, i)
    if getattr(a.stepper, "J", None) is not None:
        a.stepper._factor(a.stepper.h)
    data = a.get_state_data()
    kept = copy.deepcopy(data)
    b = _solver(method, motion, **options)
    b.set_state_data(data)
    mine = _arrays(data)
    assert len(mine) > 5
    shared = [x for x in _arrays(b) if any(np.may_share_memory(x, y) for y in mine)]
    assert not shared, [x.shape for x in shared]
    first = [_advance(b, motion, i) for i in range(9, 30)]
    assert all(np.array_equal(x, y) for x, y in zip(_arrays(data), _arrays(kept),
                                                     strict=True))
    b.set_state_data(data)
    assert all(_same(x, y) for x, y in zip(first, (_advance(b, motion, i)
                                                   for i in range(9, 30)), strict=True))


def test_an_input_speed_before_its_first_value_has_no_stepper():
    a = _solver("radau13", "input")
    data = a.get_state_data()
    assert data["stepper"] is None and data["motion"]["v_contact"] is None
    b = _solver("radau13", "input")
    _advance(b, "input", 1)
    b.set_state_data(copy.deepcopy(data))                 # back to before the first input
    assert b.stepper is None and b.motion.last_input is None
    ref = [_advance(a, "input", i) for i in range(1, 6)]
    assert all(_same(x, y) for x, y in zip(ref, (_advance(b, "input", i) for i in range(1, 6)),
                                           strict=True))


def test_scipy_runs_cannot_be_saved_as_data():
    s = model.Solver(CONE, n_modes=4, method="LSODA")
    s.advance_to(0.002)
    with pytest.raises(ValueError, match="cannot be saved as data"):
        s.get_state_data()


def _good(**kw):
    a = _solver("radau13", "constant", **kw)
    a.advance_to(0.004)
    a.stepper._factor(a.stepper.h)
    assert isinstance(a.stepper.LU, kernel.IterationMatrices) or not kernel.available()
    return a.get_state_data()


def _bad_pivot(d):
    lu = d["stepper"]["LU"]
    off = kernel.IterationMatrices(**lu["args"]).offsets["piv"][0]
    lu["buf"][off:off + 4] = np.frombuffer(np.int32(10**6).tobytes(), np.uint8)


def _set(path, value):
    def edit(d):
        for key in path[:-1]:
            d = d[key]
        d[path[-1]] = value
    return edit


BAD = {
    "pivot out of range": (_bad_pivot, "pivot"),
    "buffer of another size": (_set(["stepper", "LU", "buf"], np.zeros(8, np.uint8)), "shape"),
    "huge N": (_set(["stepper", "LU", "args", "N"], 10**6), "N ="),
    "h not finite": (_set(["stepper", "h"], float("inf")), "stepper h"),
    "h negative": (_set(["stepper", "h"], -1e-3), "step size"),
    "a past 1": (_set(["stepper", "a"], 1.5), "stepper a"),
    "NaN in y": (lambda d: d["stepper"]["y"].__setitem__(3, np.nan), "not finite"),
    "y of another length": (_set(["stepper", "y"], np.zeros(5)), "shape"),
    "unknown object": (_set(["stepper", "LU", "kind"], "os.system"), "unknown object"),
    "a field hiding a method": (_set(["stepper", "step"], 1.0), "is not a field"),
    "a field of another type": (_set(["stepper", "n"], np.zeros(2)), "stepper n"),
    "a missing field": (lambda d: d["stepper"].pop("f"), "missing"),
    "J of the other backend": (_set(["stepper", "backend_name"], "numpy"), "stepper J"),
    "object dtype": (_set(["stepper", "y"], np.array([None] * 16)), "dtype"),
    "another method": (_set(["method"], "radau9"), "method"),
    "another layout version": (_set(["version"], 1), "version"),
    "unknown status": (_set(["status"], "flying"), "status"),
    "t_step_end before its start": (_set(["t_step_end"], -1.0), "t_step_end"),
    "motion data for a constant speed": (_set(["motion"], {"breaks": [0.0]}), "motion"),
    "a penetration without t*": (_set(["penetration"], {"t_star": 1.0}), "penetration"),
    # found by a structure-aware fuzz of set_state_data (2026-12-22): accepted, then a
    # TypeError or the kernel's shape error at the next step
    "Z_prev of fewer stages": (lambda d: d["stepper"].__setitem__(
        "Z_prev", d["stepper"]["Z_prev"][:3].copy()), "Z_prev: shape"),
    "Z_prev without h_prev": (_set(["stepper", "h_prev"], None), "h_prev"),
    # (bench/fuzz_state_data.py, seed 4: an IndexError in the kernel's wrapper)
    "blocks of another system": (lambda d: (d["stepper"]["blocks"].pop(),
                                            d["stepper"].__setitem__(
                                                "atol_blocks", d["stepper"]["atol_blocks"][:1])),
                                 "blocks"),
    # (bench/fuzz_state_data.py --fmu, seed 4: an AttributeError at a rejected step)
    "J without jac_fresh": (lambda d: d["stepper"].pop("jac_fresh"), "jac_fresh"),
    # (bench/fuzz_state_data.py --fmu, seed 20261222: the run never ended)
    "step-control exponent of the other sign": (
        lambda d: d["stepper"].__setitem__("exponent", -d["stepper"]["exponent"]), "exponent"),
}


@pytest.mark.skipif(not kernel.available(), reason="no compiled kernel")
@pytest.mark.parametrize("name", list(BAD))
def test_state_data_that_could_hurt_is_refused_and_changes_nothing(name):
    edit, words = BAD[name]
    data = copy.deepcopy(_good())
    edit(data)
    b = _solver("radau13", "constant")
    b.advance_to(0.002)
    before = copy.deepcopy(b.get_state_data())
    with pytest.raises((ValueError, TypeError), match=words):
        b.set_state_data(data)
    after = b.get_state_data()
    assert after["stepper"].keys() == before["stepper"].keys()
    assert np.array_equal(after["stepper"]["y"], before["stepper"]["y"])
    assert after["t_step_end"] == before["t_step_end"]


BAD_INPUT = {
    "breaks not from 0": (_set(["motion", "breaks"], np.array([1.0, 2.0])), "breaks"),
    "breaks as a list (layout version 1)": (
        lambda d: d["motion"].__setitem__("breaks", d["motion"]["breaks"].tolist()), "breaks"),
    "breaks decreasing": (lambda d: d["motion"]["breaks"].__setitem__(2, 0.0), "increase"),
    "coef of another shape": (_set(["motion", "coef"], np.zeros((2, 4))), "shape"),
    "NaN speed": (lambda d: d["motion"]["coef"].__setitem__((1, 0), np.nan), "not finite"),
    "last input not a pair": (_set(["motion", "last_input"], (1.0,)), "last_input"),
    "contact speed without a time": (_set(["motion", "t_contact"], None), "contact"),
}


@pytest.mark.parametrize("name", list(BAD_INPUT))
def test_bad_input_speed_data_is_refused_and_changes_nothing(name):
    edit, words = BAD_INPUT[name]
    a = _solver("radau13", "input")
    for i in range(1, 6):
        _advance(a, "input", i)
    data = copy.deepcopy(a.get_state_data())
    edit(data)
    b = _solver("radau13", "input")
    for i in range(1, 3):
        _advance(b, "input", i)
    breaks = list(b.motion.pieces.breaks)
    with pytest.raises((ValueError, TypeError), match=words):
        b.set_state_data(data)
    assert b.motion.pieces.breaks == breaks
    _advance(b, "input", 3)                      # and it goes on
