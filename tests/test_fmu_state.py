"""A saved FMU state is data, never code (issue 16, Build 4): conefmu/fmi/state.py.

* A crafted state -- the magic of the old pickle format CONEFMU-STATE-1 followed by a
  pickle whose __reduce__ calls os.system('touch /tmp/PWNED_<random>') -- restored through
  fmpy's deSerializeFMUstate / setFMUstate does nothing (the file is not created): the FMU
  answers fmi2Fatal (pythonfmu's only failure status for a Python exception) with a message
  saying why, and the host goes on (a new instance runs). The same for the pickle behind
  the new magic and for a bare pickle; a control shows that the payload does run when it
  is unpickled.
* Random bytes, truncated states, a flipped bit, and well-formed states with bad contents
  (not finite, a field that would hide a method, another FMI phase or class, a state of
  the N_max = 8 build, an input speed's intervals out of order): each refused with its
  reason, host alive.
* A saved state restores bit for bit: run on from it in a new instance (not initialised,
  or initialised with other parameters) and in a new process, and compare every output
  after every step exactly with the uninterrupted run; in the impact stage and after t*,
  at constant speed, in a free drop and with the speed an input (motion = input: V_in set
  before every step).
"""

from __future__ import annotations

import json
import math
import os
import pickle
import secrets
import subprocess
import sys
from pathlib import Path

import fmpy
import numpy as np
import pytest

import model
from conefmu.build import build
from conefmu.fmi import state as fmi_state
from support.hosts import free_instance, open_slave, set_values

HERE = Path(__file__).resolve().parent
CHILD = HERE / "fmu_state_child.py"
T_SC = model.Cone().T_sc
DT = T_SC / 40
FATAL = 4
# the motions: FMU parameters, and the speed law [V0, c] of V_in = V0 (1 - c t) for "input"
MOTIONS = {"constant": ({}, None),
           "free_drop": ({"motion": "free_drop", "mass": 1500.0}, None),
           "input": ({"motion": "input", "V_in": 12.0}, [12.0, 5.0])}


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    out = {}
    for n_max in (20, 8):
        path = build(tmp_path_factory.mktemp(f"fmu{n_max}"), n_max=n_max)
        out[n_max] = (path, fmpy.extract(str(path), unzipdir=str(
            tmp_path_factory.mktemp(f"fmu{n_max}_x"))))
    return out


class Run:
    """fmpy FMU2Slave reading every output after every step (as tests/test_fmu.py)."""

    def __init__(self, fmus, n_max=20, name="run", init=True, params=None, law=None):
        path, unzip = fmus[n_max]
        self.slave = open_slave(path, unzip_dir=unzip, instance_name=name)
        self.fmu, self.law = self.slave.fmu, law
        md = self.slave.model_description
        outs = [v for v in md.modelVariables if v.causality == "output"]
        self.real = [v.valueReference for v in outs if v.type == "Real"]
        self.int = [v.valueReference for v in outs if v.type == "Integer"]
        if init:
            self.fmu.setupExperiment(startTime=0.0)
            set_values(self.slave, params or {})
            self.fmu.enterInitializationMode()
            self.fmu.exitInitializationMode()

    def outputs(self):
        return list(self.fmu.getReal(self.real)) + list(self.fmu.getInteger(self.int))

    def advance(self, grid, k0, k1):
        rows = []
        for t0, t1 in zip(grid[k0:k1], grid[k0 + 1:k1 + 1], strict=True):
            if self.law is not None:
                set_values(self.slave, {"V_in": self.law[0] * (1.0 - self.law[1] * t0)})
            self.fmu.doStep(currentCommunicationPoint=t0, communicationStepSize=t1 - t0)
            rows.append(self.outputs())
        return rows

    def save(self) -> bytes:
        state = self.fmu.getFMUstate()
        blob = self.fmu.serializeFMUstate(state)
        self.fmu.freeFMUstate(state)
        return bytes(blob)

    def restore(self, blob: bytes):
        state = self.fmu.deSerializeFMUstate(blob)
        self.fmu.setFMUstate(state)
        self.fmu.freeFMUstate(state)

    def free(self):
        free_instance(self.fmu)


def child(*args, timeout=300):
    proc = subprocess.run([sys.executable, str(CHILD), *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, cwd=HERE)
    lines = [json.loads(s) for s in proc.stdout.splitlines() if s.startswith("{")]
    return proc.returncode, lines, proc.stderr


def grid(k_end):
    return np.arange(k_end + 1) * DT


# ------------------------------------------------------------------------- bit for bit
@pytest.mark.parametrize("motion", list(MOTIONS))
@pytest.mark.parametrize("k1, k2", [(20, 60), (48, 80)], ids=["impact", "penetration"])
def test_saved_state_restores_bit_for_bit(fmus, tmp_path, k1, k2, motion):
    """t* = 0.81 T_sc = step 32.5 of T_sc / 40 at constant speed (about the same in the free
    drop and with the decelerating input): k1 = 20 saves in the impact stage (with the
    stepper's state, the input's intervals), 48 in the penetration stage."""
    params, law = MOTIONS[motion]
    g = grid(k2)
    run = Run(fmus, name="uninterrupted", params=params, law=law)
    run.advance(g, 0, k1)
    blob = run.save()
    assert blob.startswith(fmi_state.MAGIC)
    ref = run.advance(g, k1, k2)
    stages = [row[-1] for row in ref]
    assert (stages[0], stages[-1]) == ((1, 2) if k1 == 20 else (2, 2)), stages
    run.free()

    # a new instance, instantiated only: the state brings parameters, solver and phase
    fresh = Run(fmus, name="fresh", init=False, law=law)
    fresh.restore(blob)
    assert fresh.advance(g, k1, k2) == ref
    fresh.free()

    # a new instance initialised with other parameters takes the state's over
    other = Run(fmus, name="other", params={"V": 8.0, "N": 6}, law=law)
    other.restore(blob)
    assert other.advance(g, k1, k2) == ref
    other.free()

    # a new process
    path = tmp_path / "state.bin"
    path.write_bytes(blob)
    code, lines, stderr = child("resume", fmus[20][1], path, DT, k1, k2, json.dumps(law))
    assert code == 0, stderr[-3000:]
    assert lines[-1]["rows"] == ref


@pytest.mark.parametrize("motion", list(MOTIONS))
@pytest.mark.parametrize("k1, k2", [(20, 60), (48, 80)], ids=["impact", "penetration"])
def test_state_held_in_memory_restores_again_and_again(fmus, k1, k2, motion):
    """What an iterating master does: fmi2GetFMUstate, steps, fmi2SetFMUstate, with no bytes
    (the host holds a pointer to the FMU's copy of the state in memory, restored without
    encoding it). Restored twice in the instance that saved it, the run goes on as the
    uninterrupted one each time (a restore does not use the state up or share memory with
    it); serialised after those runs, it is the state as it was saved; another instance
    takes it over, held or as bytes."""
    params, law = MOTIONS[motion]
    g = grid(k2)
    run = Run(fmus, name="held", params=params, law=law)
    run.advance(g, 0, k1)
    state = run.fmu.getFMUstate()
    ref = run.advance(g, k1, k2)
    for _ in range(2):
        run.fmu.setFMUstate(state)
        assert run.advance(g, k1, k2) == ref
    blob = bytes(run.fmu.serializeFMUstate(state))
    other = Run(fmus, name="other", params={"V": 8.0, "N": 6}, law=law)
    other.fmu.setFMUstate(state)
    assert other.advance(g, k1, k2) == ref
    other.restore(blob)
    assert other.advance(g, k1, k2) == ref
    run.fmu.freeFMUstate(state)
    run.free()
    other.free()


def test_state_of_a_fresh_and_of_a_terminated_instance(fmus):
    """A state saved before initialisation restores as one (no solver); a state saved after
    fmi2Terminate restores the phase too."""
    g = grid(10)
    run = Run(fmus, name="a")
    run.advance(g, 0, 5)
    blob5 = run.save()
    ref = run.advance(g, 5, 10)
    run.fmu.terminate()
    after = run.save()
    run.free()
    early = Run(fmus, name="early", init=False)
    blank = early.save()
    early.free()
    _, tree = fmi_state.loads(blank)
    assert tree["solver"] is None
    again = Run(fmus, name="b")
    again.restore(blob5)
    assert again.advance(g, 5, 10) == ref
    again.restore(after)                      # terminated: doStep is refused again
    with pytest.raises(fmpy.fmi1.FMICallException):
        again.fmu.doStep(currentCommunicationPoint=g[10], communicationStepSize=DT)
    again.free()


# ----------------------------------------------------------------------------- refusal
class Evil:
    """Unpickling this runs a shell command."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def _a_state(fmus, n_max=20, k=20, motion="constant"):
    params, law = MOTIONS[motion]
    run = Run(fmus, n_max=n_max, name=f"source{n_max}", params=params, law=law)
    run.advance(grid(k), 0, k)
    blob = run.save()
    run.free()
    return blob


def _edited(blob, edit, meta_edit=None):
    """A well-formed state (new checksum) with its contents changed by edit(tree)."""
    meta, tree = fmi_state.loads(blob)
    edit(tree)
    if meta_edit:
        meta_edit(meta)
    return fmi_state.dumps(meta, tree)


def _set(tree, path, value):
    node = tree
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value


def test_crafted_and_foreign_states_are_refused_and_run_nothing(fmus, tmp_path):
    marker = Path(f"/tmp/PWNED_{secrets.token_hex(8)}")
    assert not marker.exists()
    evil = pickle.dumps(Evil(marker), protocol=pickle.HIGHEST_PROTOCOL)

    # control: the payload is live -- unpickled in a throwaway process it creates its file
    control = tmp_path / "control_marker"
    live = pickle.dumps(Evil(control))
    subprocess.run([sys.executable, "-c", "import pickle, sys; "
                    "pickle.loads(sys.stdin.buffer.read())"], input=live, check=True)
    assert control.exists()

    good = _a_state(fmus)
    state8 = _a_state(fmus, n_max=8)
    inputs = _a_state(fmus, motion="input")
    header_end = 64 + int.from_bytes(good[16:24], "little")
    flipped_header, flipped_payload = bytearray(good), bytearray(good)
    flipped_header[100] ^= 0x01
    flipped_payload[header_end + 50] ^= 0x01
    rng = np.random.default_rng(16)
    cases = {
        # name: (bytes, words the FMU's message must contain)
        "pickle behind the old magic": (fmi_state.OLD_MAGIC + evil, "old format CONEFMU-STATE-1"),
        "pickle behind the new magic": (fmi_state.MAGIC + evil, "not an FMU state"),
        "bare pickle": (evil, "not an FMU state"),
        "random 1 byte": (rng.bytes(1), "not an FMU state"),
        "random 64 bytes": (rng.bytes(64), "not an FMU state"),
        "random 100000 bytes": (rng.bytes(100_000), "not an FMU state"),
        "magic then random": (fmi_state.MAGIC + rng.bytes(500), "not an FMU state"),
        "truncated to the magic": (good[:16], "truncated"),
        "truncated in the header": (good[:header_end - 7], "truncated"),
        "truncated in the payload": (good[:len(good) - 1], "truncated"),
        "one more byte": (good + b"\0", "does not match"),
        "bit flipped in the header": (bytes(flipped_header), "checksum"),
        "bit flipped in the payload": (bytes(flipped_payload), "checksum"),
        "NaN in the stepper": (_edited(good, lambda t: t["solver"]["stepper"]["y"].__setitem__(
            3, np.nan)), "not finite"),
        "a field hiding a method": (_edited(good, lambda t: _set(
            t, ["solver", "stepper", "step"], 1.0)), "is not a field"),
        "a parameter NaN": (_edited(good, lambda t: _set(t, ["variables", "V"], math.nan)),
                            "cannot be nan"),
        "a parameter of another type": (_edited(good, lambda t: _set(
            t, ["variables", "N"], 2.5)), "cannot be 2.5"),
        "output vector of another length": (_edited(good, lambda t: _set(
            t, ["values"], np.zeros(3))), "shape"),
        "unknown FMI phase": (_edited(good, lambda t: None,
                                      lambda m: m.__setitem__("phase", "flying")),
                              "unknown FMI state"),
        "another class": (_edited(good, lambda t: None,
                                  lambda m: m.__setitem__("class", "Os")), "belongs to 'Os'"),
        "the N_max = 8 build's state": (state8, "another build"),
        "a parameter out of range": (_edited(good, lambda t: _set(
            t, ["variables", "beta"], 1.0)), "beta"),
        "an unknown motion": (_edited(good, lambda t: _set(
            t, ["variables", "motion"], "teleport")), "motion"),
        "input intervals out of order": (_edited(inputs, lambda t: _set(
            t, ["solver", "motion", "breaks"], t["solver"]["motion"]["breaks"][::-1].copy())),
            "breaks"),
        "an input speed that is not finite": (_edited(inputs, lambda t: t["solver"]["motion"][
            "coef"].__setitem__((2, 0), np.inf)), "not finite"),
    }
    files = []
    for i, (blob, _) in enumerate(cases.values()):
        path = tmp_path / f"case{i}.bin"
        path.write_bytes(blob)
        files.append(path)
    code, lines, stderr = child("refuse", fmus[20][1], *files)
    assert code == 0, f"host died ({code}):\n{stderr[-3000:]}"
    assert not marker.exists(), "the crafted state ran its command"
    assert lines[-1] == {"alive": True, "finite": True}
    for (name, (_, words)), line in zip(cases.items(), lines[:-1], strict=True):
        assert line["failed"] == {"function": "fmi2SetFMUstate", "status": FATAL}, name
        text = "\n".join(line["messages"])
        assert "set_fmu_state failed" in text and words in text, f"{name}: {text!r}"


def test_reader_builds_plain_data_only():
    """A well-formed header with a tree that is not this encoding is refused: no object is
    ever looked up by name, no array reference may dangle, no number may overflow."""
    import hashlib
    import struct

    def state_with(tree_json):
        header = json.dumps({"format": 2, "meta": {}, "tree": tree_json, "arrays": []}).encode()
        return struct.pack("<16sQQ32s", fmi_state.MAGIC, len(header), 0,
                           hashlib.sha256(header).digest()) + header

    assert fmi_state.loads(state_with({"$d": {"x": 1.5, "y": {"$t": [1, None]}}}))[1] == \
        {"x": 1.5, "y": (1, None)}
    for bad in ({"$object": "os.system"}, {"$a": 0}, {"__reduce__": 1}, {"$f": "1e309"},
                {"$d": {"x": 1e400}}):
        with pytest.raises(fmi_state.StateError):
            fmi_state.loads(state_with(bad))
    with pytest.raises(TypeError):
        fmi_state.dumps({}, {"f": Evil("/nonexistent")})        # objects are not saved


def test_array_tables_numpy_cannot_make_are_refused():
    """Found probing loads by hand (2026-12-22): an empty array whose other sizes
    are too large for numpy ((0, 2**62): "array is too big") escaped as numpy's ValueError
    rather than StateError; every shape must fit the payload's limit, a zero counted as one.
    The limit itself is still accepted."""
    import hashlib
    import struct

    def state_with(arrays, payload=b""):
        header = json.dumps({"format": 2, "meta": {}, "tree": {"$a": 0},
                             "arrays": arrays}).encode()
        return struct.pack("<16sQQ32s", fmi_state.MAGIC, len(header), len(payload),
                           hashlib.sha256(header + payload).digest()) + header + payload

    limit = fmi_state.MAX_PAYLOAD // 8
    for shape in ([0, 2**62], [0, 2**30, 2**30], [0] + [2**30] * 7, [0, limit + 1]):
        with pytest.raises(fmi_state.StateError, match="beyond the format's limit"):
            fmi_state.loads(state_with([["<f8", shape, "C"]]))
    assert fmi_state.loads(state_with([["<f8", [0, limit], "F"]]))[1].shape == (0, limit)
    assert fmi_state.loads(state_with([["|u1", [3, 0, 5], "C"]]))[1].shape == (3, 0, 5)


def _typed(x):
    """x with the type of every node, arrays with dtype, shape, layout and bytes: equal
    only for data equal to the last bit, of the same types, NaN included."""
    if isinstance(x, np.ndarray):
        return ("array", x.dtype.str, x.shape, x.flags.c_contiguous, x.flags.f_contiguous,
                x.tobytes())
    if isinstance(x, dict):
        return (dict, tuple((k, type(k), _typed(v)) for k, v in x.items()))
    if isinstance(x, (list, tuple)):
        return (type(x), tuple(_typed(v) for v in x))
    if isinstance(x, (float, complex, np.generic)):
        return (type(x), repr(x))
    return (type(x), x)


def test_a_state_in_memory_is_the_state_from_bytes_without_the_bytes():
    """copy_tree(x) (what a restore of a state held in memory restores) equals
    loads(dumps(x)) (what a restore of its bytes does) in every type and bit, and refuses
    what dumps refuses; a SavedState copies the data when it is made."""
    import collections
    import enum

    class Count(enum.IntEnum):
        THREE = 3

    class Name(str):
        pass

    pair = collections.namedtuple("pair", "a b")
    tree = {"x": 1.5, "nan": float("nan"), "inf": -float("inf"), "i": 7, "big": 2**70,
            "flags": [True, False, None], "s": "text", Name("key"): Name("value"),
            "enum": Count.THREE, "c": complex(1.0, float("inf")), "nt": pair(1, (2.0,)),
            "scalars": (np.float64(0.1), np.int64(-4), np.int32(5), np.bool_(True),
                        np.complex128(1j), np.uint8(7)),
            "c_order": np.arange(6.0).reshape(2, 3),
            "f_order": np.asfortranarray(np.arange(6.0).reshape(2, 3)),
            "strided": np.arange(12.0)[::3], "big_endian": np.arange(3, dtype=">f8"),
            "empty": np.zeros((0, 4)), "zero_d": np.array(2.5),
            "ints": np.arange(4, dtype=np.int32), "bools": np.array([True, False]),
            "bytes": np.arange(5, dtype=np.uint8), "complex": np.full((2, 2), 1 - 2j),
            "nested": [[[{"deep": (1, [np.ones(2)])}]]]}
    assert _typed(fmi_state.copy_tree(tree)) == _typed(fmi_state.loads(
        fmi_state.dumps({}, tree))[1])
    deep = []
    for _ in range(fmi_state.MAX_DEPTH + 2):
        deep = [deep]
    for bad in (Evil("/nonexistent"), np.zeros(2, np.float32), np.array([None]), {1: 2.0},
                deep, b"bytes", {1.5}, np.zeros(2, [("a", "<f8")])):
        with pytest.raises(TypeError):
            fmi_state.dumps({}, {"x": bad})
        with pytest.raises(TypeError):
            fmi_state.copy_tree({"x": bad})
    y = np.arange(3.0)
    held = fmi_state.SavedState({"who": "test"}, {"y": y})
    y[0] = 99.0                                   # the saver goes on, changing its arrays
    meta, data = fmi_state.loads(held.to_bytes())
    assert meta == {"who": "test"} and data["y"].tolist() == [0.0, 1.0, 2.0]
    assert held.to_bytes() is held.to_bytes()     # written once for size and bytes


# ------------------------------------------------------------ the model's data in bytes
@pytest.mark.parametrize("method, motion, numpy_kernel", [
    ("radau13", None, False), ("radau13", None, True), ("radau", None, False),
    ("paper-rk4", None, False), ("radau13", "free_drop", False)])
def test_solver_state_data_through_the_byte_format(method, motion, numpy_kernel, monkeypatch):
    """Solver.get_state_data through the bytes and set_state_data in a new solver: the run
    goes on bit for bit, with the compiled kernel's iteration matrices kept (forced: radau13
    usually refreshes them after each step; Fortran-ordered LAPACK factors keep their
    order), numpy's LU factors of the fallback (CONEFMU_KERNEL=numpy) and of radau, and
    RK4's state. (tests/test_solver_state_data.py checks the model's side without bytes.)"""
    if numpy_kernel:
        monkeypatch.setenv("CONEFMU_KERNEL", "numpy")
    cone = model.Cone()
    options = {"da": 2e-3} if method == "paper-rk4" else {}

    def solver():
        m = model.FreeDrop(1500.0) if motion == "free_drop" else None
        return model.Solver(cone, n_modes=8, method=method, motion=m, **options)

    a = solver()
    a.advance_to(0.004)
    if getattr(a.stepper, "J", None) is not None:
        a.stepper._factor(a.stepper.h)        # a stepper that keeps its factorisation
    blob = fmi_state.dumps({}, a.get_state_data())
    times = np.linspace(0.004, 0.016, 13)
    ref = [a.advance_to(t) for t in times]
    b = solver()
    b.set_state_data(fmi_state.loads(blob)[1])
    for x, y in zip(ref, (b.advance_to(t) for t in times), strict=True):
        assert x.F == y.F and x.a == y.a and x.V == y.V and np.array_equal(x.b, y.b)
    assert b.nsteps == a.nsteps and b.nfev == a.nfev
