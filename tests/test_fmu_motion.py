"""The FMU's motion (issue 13): motion = free_drop against the library, motion = input driven
with the speed of a library free drop (the error falls with the communication step at the
order the input treatment promises), the input treatment itself, a saved state with an input
speed, and bad inputs (in a child host that must survive them)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import fmpy
import numpy as np
import pytest

import model
from conefmu.build import build
from support.hosts import open_slave, set_values

HERE = Path(__file__).resolve().parent
CASE2 = model.Cone.case2(12.0)
MASS = 1500.0                     # kg: the body of case 2 (its shell weighs 247 kg)


@pytest.fixture(scope="module")
def fmu(tmp_path_factory):
    path = build(tmp_path_factory.mktemp("fmu_motion"), n_max=12)
    return path, fmpy.extract(str(path), unzipdir=str(tmp_path_factory.mktemp("x")))


class Host:
    """One fmpy instance stepped along a grid, reading the body and load outputs."""

    NAMES = ("a", "F", "V_body", "z", "acc", "m_added", "w_max") + \
        tuple(f"b[{n}]" for n in range(1, 13))

    def __init__(self, fmu, params):
        path, unzipped = fmu
        self.slave = open_slave(path, unzip_dir=unzipped, instance_name="motion")
        self.slave.fmu.setupExperiment(startTime=0.0)
        set_values(self.slave, params)
        self.slave.fmu.enterInitializationMode()
        self.slave.fmu.exitInitializationMode()
        self.vr = [self.slave.vr[n] for n in self.NAMES]

    def run(self, t, V_in=None):
        rows = []
        for k in range(len(t) - 1):
            if V_in is not None:
                set_values(self.slave, {"V_in": V_in[k]})
            self.slave.fmu.doStep(currentCommunicationPoint=t[k],
                                  communicationStepSize=t[k + 1] - t[k])
            rows.append(self.slave.fmu.getReal(self.vr))
        rows = np.array(rows)
        return {n: rows[:, i] for i, n in enumerate(self.NAMES)}

    def free(self):
        self.slave.fmu.terminate()
        self.slave.fmu.freeInstance()


def _library(t, motion, N=12, z0=0.0):
    return model.simulate(CASE2, N, t_eval=t, motion=motion, z0=z0)


def test_free_drop_equals_the_library(fmu):
    """Every body and load output to 1e-8 of its largest value (measured: to rounding)."""
    dt = 1e-4
    t = np.arange(301) * dt
    host = Host(fmu, {"N": 12, "motion": "free_drop", "mass": MASS, "g": 9.81})
    got = host.run(t)
    host.free()
    ref = _library(t, model.FreeDrop(MASS, g=9.81))
    want = {"a": ref.a, "F": ref.F, "V_body": ref.V, "z": ref.z, "acc": ref.acc,
            "m_added": ref.m_added, "w_max": ref.w_max()}
    want.update({f"b[{n}]": ref.b[:, n - 1] for n in range(1, 13)})
    for name, w in want.items():
        w = w[1:]
        assert np.abs(got[name] - w).max() <= 1e-8 * np.abs(w).max(), name
    assert ref.V[-1] < 0.9 * CASE2.V                      # the water does decelerate it


def test_input_speed_is_continued_linearly_over_each_step(fmu):
    """The input treatment: V_in is read at each step's start and continued over the step
    with the slope of the last two values read (held over the first step). Fed samples of a
    line V = V0 (1 - 8 t/s), the body's speed at each step's end is then the line's value
    there exactly, and its acceleration the line's slope, from the second step on; over the
    first step the speed is held."""
    dt = 1e-4
    t = np.arange(201) * dt
    V = CASE2.V * (1 - 8.0 * t)
    host = Host(fmu, {"N": 12, "motion": "input", "V_in": V[0]})
    got = host.run(t, V_in=V)
    host.free()
    assert got["V_body"][0] == V[0] and got["acc"][0] == 0.0             # held, first step
    np.testing.assert_allclose(got["V_body"][1:], V[2:], rtol=1e-13)
    np.testing.assert_allclose(got["acc"][1:], -8.0 * CASE2.V, rtol=1e-9)
    # the depth: the integral of that speed, as the Wagner condition (M8) gives it back from
    # the wetted radius and the modes (to the integration's accuracy: 2.6e-10 measured)
    depth = V[0] * dt + np.array([np.trapezoid(V[1:k + 1], t[1:k + 1]) for k in range(1, 201)])
    np.testing.assert_allclose(got["z"], depth, rtol=1e-8)


def _input_error(fmu, dt, T=0.02, z0=2e-3):
    """Largest errors of the input-driven FMU against the free drop that drove it, relative
    to each signal's largest value: over the run, and away from t* (|t - t*| > 0.5 ms).
    Both start z0 above the water: the FMU then sees the body's acceleration before contact
    (the shell is in equilibrium with it then, as in the free drop: model BoundMotion.gs);
    from z0 = 0 the first step's input is held and the shell would start unloaded under a
    frame taken at rest, 3e-3 of b1 from the drop whatever the step."""
    t = np.arange(int(round(T / dt)) + 1) * dt
    ref = _library(t, model.FreeDrop(MASS, g=9.81), z0=z0)
    host = Host(fmu, {"N": 12, "motion": "input", "V_in": ref.V[0], "z0": z0})
    got = host.run(t, V_in=ref.V)
    host.free()
    far = np.abs(t[1:] - ref.t_star) > 5e-4
    err = {}
    for name, w in (("z", ref.z), ("b[1]", ref.b[:, 0]), ("V_body", ref.V), ("F", ref.F),
                    ("acc", ref.acc)):
        e = np.abs(got[name] - w[1:]) / np.abs(w).max()
        err[name], err[name + " far"] = float(e.max()), float(e[far].max())
    return err


def test_input_driven_by_a_free_drop_converges_with_the_step(fmu):
    """The FMU with motion = input, fed V_in = the library's free-drop speed at each step's
    start, against that free drop at dt = 1e-4, 5e-5, 2.5e-5 s (case 2, 1500 kg, from 2 mm
    above the water, 20 ms: both stages). The linear continuation of V_in is second order in
    the speed; the body's acceleration (and through the added mass the force) is the
    continuation's slope, first order; at t* the force drops, the speed's slope jumps and the
    continuation sees it one step late. Measured (largest errors, relative): z 1.7e-5,
    4.4e-6, 1.1e-6 (4.0x per halving); b1 1.6e-3, 3.9e-4, 9.8e-5 (4.1x, 4.0x); V 2.0e-3,
    7.2e-4, 3.5e-4 (2.8x, 2.1x: first order at t*; 3.6x, 3.9x away from it); away from t*,
    F 5.0e-3, 1.4e-3, 4.4e-4 (3.5x, 3.2x) and acc 0.105, 0.062, 0.034 (1.7x, 1.8x); at t*
    acc is off by the jump for one step, whatever the step. Asserted below those, with a
    margin."""
    errs = [_input_error(fmu, dt) for dt in (1e-4, 5e-5, 2.5e-5)]
    for name, low in (("z", 3.5), ("b[1]", 3.5), ("V_body", 1.7), ("V_body far", 3.0),
                      ("F far", 2.5), ("acc far", 1.6)):
        ratios = [errs[i][name] / errs[i + 1][name] for i in range(2)]
        assert min(ratios) >= low, (name, [e[name] for e in errs], ratios)
    assert errs[-1]["z"] < 2e-6 and errs[-1]["F far"] < 1e-3


def test_interface_outputs_equal_the_library_stepped_alike(fmu):
    """m_interface and F_rest_interface (M41) of the FMU with motion = input against the
    library's Solver with an InputSpeed driven with the same V_in (model.analysis.coupling
    ElasticCone, the do_step of ConeFMU): to 1e-10 of their largest values, through the
    impact stage and after t*; m_interface is negative here (case 2: the wet modes carry more
    than the water's 4 rho a^3 / 3 and the shell's own modal mass), far from m_added."""
    from model.analysis.coupling import ElasticCone
    dt, z0 = 1e-4, 2e-3
    t = np.arange(141) * dt
    V = CASE2.V * (1 - 3.0 * t)
    host = Host(fmu, {"N": 12, "motion": "input", "V_in": V[0], "z0": z0})
    names = ("m_interface", "F_rest_interface", "Pdot_e")
    vr = [host.slave.vr[n] for n in names]
    got = []
    for k in range(len(t) - 1):
        set_values(host.slave, {"V_in": V[k]})
        host.slave.fmu.doStep(currentCommunicationPoint=t[k], communicationStepSize=dt)
        got.append(host.slave.fmu.getReal(vr))
    host.free()
    got = np.array(got)
    lib = ElasticCone(CASE2, 12, z0)
    want = []
    for k in range(len(t) - 1):
        o = lib.step(t[k], t[k + 1], V[k])
        want.append((o["m_interface"], o["F"] - o["m_interface"] * o["acc"],
                     o["F_body"] - o["F"]))
    want = np.array(want)
    for j, name in enumerate(names):
        scale = np.abs(want[:, j]).max()
        assert scale > 0 and np.abs(got[:, j] - want[:, j]).max() <= 1e-10 * scale, name
    m_int = got[:, 0]                # case 2: -231 kg at contact, -226 kg once wetted
    assert m_int.max() <= 0 and m_int.min() < -0.5 * CASE2.rho_s * CASE2.h * math.pi
    assert lib.solver.t_star is not None                   # both stages were stepped


def test_a_saved_state_carries_the_input_speed(fmu):
    """get/serialize the FMU state mid-run with motion = input, go on, restore, go on again:
    the same outputs bit for bit (the input's intervals are part of the state)."""
    dt = 1e-4
    t = np.arange(121) * dt
    V = CASE2.V * (1 - 5.0 * t)
    host = Host(fmu, {"N": 12, "motion": "input", "V_in": V[0]})
    host.run(t[:61], V_in=V[:61])
    state = host.slave.fmu.getFMUstate()
    blob = host.slave.fmu.serializeFMUstate(state)
    first = host.run(t[60:], V_in=V[60:])
    restored = host.slave.fmu.deSerializeFMUstate(blob)
    host.slave.fmu.setFMUstate(restored)
    again = host.run(t[60:], V_in=V[60:])
    host.free()
    for name in Host.NAMES:
        np.testing.assert_array_equal(first[name], again[name], err_msg=name)


BAD = [
    ("mass=0", {"motion": "free_drop", "mass": 0.0}, "init", "'mass'"),
    ("mass=nan", {"motion": "free_drop", "mass": float("nan")}, "init", "'mass'"),
    ("mass<shell", {"motion": "free_drop", "mass": 100.0}, "init", "shell's own mass"),
    ("motion=fly", {"motion": "fly"}, "init", "parameter motion = 'fly' must be one of"),
    ("input+rigid", {"motion": "input", "fidelity": "rigid"}, "init", "motion = input"),
    ("V_in<0", {"motion": "input", "V_in": -1.0}, "discard", "the contact line would recede"),
]


def test_bad_motion_inputs_are_named_and_the_host_survives(fmu):
    """Each bad input: initialisation fails naming the parameter, or (V_in <= 0 during the
    impact stage: the contact line would recede) a doStep returns fmi2Discard with the time
    and the cause logged; the child host frees the instance, runs a good one and exits 0."""
    cases = [{"name": name, "params": params, "expect": expect, "dt": 1e-4, "steps": 5}
             for name, params, expect, _ in BAD]
    proc = subprocess.run([sys.executable, str(HERE / "fmu_child.py"), str(fmu[1]),
                           json.dumps(cases)], capture_output=True, text=True, timeout=300,
                          cwd=HERE)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = {c["name"]: c for c in map(json.loads, filter(lambda s: s.startswith("{"),
                                                         proc.stdout.splitlines()))}
    for name, _params, expect, text in BAD:
        case = out[name]
        assert case["failed"] is not None, name
        if expect == "init":
            assert case["failed"]["function"] == "fmi2ExitInitializationMode", name
        else:
            assert case["failed"] == {"function": "fmi2DoStep", "status": 2,
                                      "text": "fmi2DoStep failed with status 2 (discard)."}
            assert any("t = " in m for m in case["messages"]), case["messages"]
        assert any(text in m for m in case["messages"]), (name, case["messages"])
        assert case["after"]["finite"], name
    assert math.isfinite(out["V_in<0"]["after"]["F"])
