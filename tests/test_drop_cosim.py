"""The coupled drop test (issue 17): DropBody against closed forms (both schemes, saved
states, bad parameters in fmpy and libcosim), ConeFMU's F_rest against the rigid cone's
Wagner force, the two masters (libcosim and FMPy's SSP loop) against each other and
repeated, the system files of examples/drop_test, the coupled drop against the monolithic
model.FreeDrop at mass ratio 100 (its error falls with the step), ECCO, `conefmu drop`.

libcosim runs in child processes (it ends its process when an FMU fails to initialise);
several runs share one child (cosim.run_libcosim_many) to keep the cost down."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy.validation import validate_fmu

import model
from conefmu import cosim
from conefmu.build import build, build_body
from conefmu.cosim import system
from conefmu.cosim.run import CoupledRun, free_drop_errors, run_ssp_file
from support.hosts import open_slave, set_values

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
CASE1 = model.Cone.case1()
M_A = 4.0 * CASE1.rho * CASE1.R**3 / 3.0          # m_a(R) = 2.796 kg, the cone's m_added


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    folder = tmp_path_factory.mktemp("drop_fmus")
    return build(folder, n_max=12), build_body(folder)


# ------------------------------------------------------------------- libcosim in a child
def api_job(fmus, cone, body, step, t_end, scheme="plain", algorithm="fixed", ecco=None):
    return {"cone_params": cone, "body_params": body, "step": step, "t_end": t_end,
            "scheme": scheme, "algorithm": algorithm, "fmus": fmus, "ecco": ecco}


def rel_diff(a: CoupledRun, b: CoupledRun) -> float:
    """Largest difference of two runs over every recorded signal, relative to its range."""
    da, db = a.to_arrays(), b.to_arrays()
    assert np.abs(da["t"] - db["t"]).max() < 1e-15
    return max(float(np.abs(da[k] - db[k]).max() / max(np.abs(db[k]).max(), 1e-300))
               for k in da if k != "t")


# ------------------------------------------------------------------------------ DropBody
def test_dropbody_validates_clean(fmus):
    assert validate_fmu(str(fmus[1])) == []
    md = fmpy.read_model_description(str(fmus[1]))
    units = {v.name: v.unit for v in md.modelVariables}
    assert units["V"] == "m/s" and units["F"] == "N" and units["mass"] == "kg"
    assert {v.name for v in md.modelVariables if v.causality == "input"} == \
        {"F", "m_added", "F_rest", "Pdot_e"}


def _body(fmus, params, name="body"):
    slave = open_slave(fmus[1], instance_name=name)
    slave.fmu.setupExperiment(startTime=0.0)
    set_values(slave, params)
    slave.fmu.enterInitializationMode()
    slave.fmu.exitInitializationMode()
    return slave


def _steps(slave, n, dt, inputs, k0=0):
    """n steps of dt; inputs(k) -> {input: value} set before step k; rows of (V, z, acc)."""
    vr = [slave.vr[n_] for n_ in ("V", "z", "acc")]
    rows = []
    for k in range(k0, k0 + n):
        set_values(slave, inputs(k))
        slave.fmu.doStep(currentCommunicationPoint=k * dt, communicationStepSize=dt)
        rows.append(slave.fmu.getReal(vr))
    return np.array(rows)


@pytest.mark.parametrize("corrected", [False, True], ids=["plain", "corrected"])
def test_dropbody_against_uniform_acceleration(fmus, corrected):
    """Constant inputs: uniform acceleration, plain M V' = M g - F - Pdot_e (m_added and
    F_rest not read) or corrected (M + m_added) V' = M g - F_rest - Pdot_e (F not read);
    V and z after 10 steps of 1 ms equal V0 + acc t and z0 + V0 t + acc t^2 / 2."""
    M, g, V0, z0, dt = 5.0, 9.81, 8.0, -0.01, 1e-3
    slave = _body(fmus, {"mass": M, "g": g, "V0": V0, "z0": z0, "corrected": corrected})
    inputs = {"F": 20.0, "m_added": 3.0, "F_rest": 40.0, "Pdot_e": 5.0}
    if corrected:
        inputs["F"] = 1e6                                  # must not be read
        acc = (M * g - 40.0 - 5.0) / (M + 3.0)
    else:
        inputs["F_rest"] = inputs["m_added"] = 1e6         # must not be read
        acc = g - (20.0 + 5.0) / M
    rows = _steps(slave, 10, dt, lambda k: inputs)
    t = dt * np.arange(1, 11)
    np.testing.assert_allclose(rows[:, 0], V0 + acc * t, rtol=1e-13)
    np.testing.assert_allclose(rows[:, 1], z0 + V0 * t + 0.5 * acc * t**2, rtol=1e-11)
    np.testing.assert_allclose(rows[:, 2], acc, rtol=1e-13)
    slave.fmu.terminate()
    slave.fmu.freeInstance()


def test_dropbody_unconnected_is_newton_in_free_fall(fmus):
    """Inputs left at their start values (0): free fall, V = V0 + g t, in both schemes."""
    for corrected in (False, True):
        slave = _body(fmus, {"mass": 2.0, "V0": 1.0, "corrected": corrected}, f"c{corrected}")
        rows = _steps(slave, 5, 1e-3, lambda k: {})
        np.testing.assert_allclose(rows[:, 0], 1.0 + 9.81e-3 * np.arange(1, 6), rtol=1e-14)
        slave.fmu.terminate()
        slave.fmu.freeInstance()


def test_dropbody_state_continues_bit_for_bit(fmus):
    """get/serialize the state after 15 steps of a corrected, extrapolating body with
    varying inputs, go on 15 steps, restore (in the same instance and in a fresh one), go
    on again: the same outputs bit for bit (the extrapolation's memory is in the state)."""
    dt = 1e-4

    def inputs(k):
        return {"F_rest": 300.0 * math.sin(0.3 * k), "m_added": 0.1 * k, "Pdot_e": 2.0 * k}

    params = {"mass": 3.0, "V0": 5.0, "z0": -1e-3, "corrected": True, "extrapolate": 1}
    slave = _body(fmus, params)
    _steps(slave, 15, dt, inputs)
    blob = slave.fmu.serializeFMUstate(slave.fmu.getFMUstate())
    first = _steps(slave, 15, dt, inputs, k0=15)
    slave.fmu.setFMUstate(slave.fmu.deSerializeFMUstate(blob))
    again = _steps(slave, 15, dt, inputs, k0=15)
    np.testing.assert_array_equal(first, again)
    fresh = _body(fmus, {}, "fresh")                      # default parameters
    fresh.fmu.setFMUstate(fresh.fmu.deSerializeFMUstate(blob))
    np.testing.assert_array_equal(first, _steps(fresh, 15, dt, inputs, k0=15))
    # the extrapolation matters here: held inputs give other numbers
    held = _body(fmus, dict(params, extrapolate=0), "held")
    assert not np.array_equal(first, _steps(held, 30, dt, inputs)[15:])
    for s in (slave, fresh, held):
        s.fmu.terminate()
        s.fmu.freeInstance()


BAD = [
    ("mass=0", {"mass": 0.0}, "'mass'"),
    ("mass=nan", {"mass": float("nan")}, "'mass'"),
    ("g<0", {"g": -9.81}, "'g'"),
    ("V0=inf", {"V0": float("inf")}, "'V0'"),
    ("extrapolate=2", {"extrapolate": 2}, "'extrapolate'"),
    ("m_added<-1e12", {"m_added": -1e13, "corrected": True}, "'m_added'"),
]


def test_dropbody_bad_parameters_are_named_and_fmpy_survives(fmus, tmp_path):
    """Each bad parameter: fmi2ExitInitializationMode fails naming it; the child host frees
    the instance, runs a good one and exits 0."""
    unzipped = fmpy.extract(str(fmus[1]), unzipdir=str(tmp_path / "x"))
    cases = [{"name": n, "params": p, "expect": "init", "dt": 1e-4, "steps": 3,
              "probe": "V"} for n, p, _ in BAD]
    proc = subprocess.run([sys.executable, str(HERE / "fmu_child.py"), unzipped,
                           json.dumps(cases)], capture_output=True, text=True, timeout=300,
                          cwd=HERE)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = {c["name"]: c for c in map(json.loads, filter(lambda s: s.startswith("{"),
                                                         proc.stdout.splitlines()))}
    for name, _params, text in BAD:
        case = out[name]
        assert case["failed"]["function"] == "fmi2ExitInitializationMode", name
        assert any(text in m for m in case["messages"]), (name, case["messages"])
        assert case["after"]["finite"] and case["after"]["F"] > 0, name   # V after 3 steps


_LIBCOSIM_BAD = r"""
import sys
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimSlave import CosimLocalSlave
log_output_level(CosimLogLevel.WARNING)
ex = CosimExecution.from_step_size(100_000)
i = ex.add_local_slave(CosimLocalSlave(fmu_path=sys.argv[1], instance_name="body"))
vr = {v.name.decode(): v.reference for v in ex.slave_variables(i)}
assert ex.real_initial_value(i, vr["mass"], -1.0)
print("STEP", ex.step(1), flush=True)
"""


def test_dropbody_bad_parameter_in_libcosim_discards_and_names_it(fmus):
    """libcosim would end the process on a failed initialisation: DropBody (policy auto)
    defers it, the first step fails (discard), the log names the parameter, exit 0."""
    proc = subprocess.run([sys.executable, "-c", _LIBCOSIM_BAD, str(fmus[1])],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "STEP False" in proc.stdout
    assert "'mass'" in proc.stdout + proc.stderr


# ------------------------------------------------------------------- ConeFMU's new outputs
def test_cone_F_rest_is_the_rigid_cone_force_less_added_mass(fmus):
    """F_rest = F - m_added acc against Wagner's rigid cone: for a rigid cone F = d/dt(m_a V)
    = m_a V' + 4 rho a^2 a' V, so F_rest = 4 rho a^2 a' V (from the FMU's own a, adot,
    V_body). A shell of E = 1e15 Pa is rigid to 4e-5 of F; it is driven (motion = input)
    at V = V0 (1 - 300 t/s), where the added-mass part m_added acc is half of F: F itself,
    or F - 1.05 m_added acc, misses by far more than the tolerance. The cone starts 2.5
    steps above the water: the input's continuation is the line from the second step on,
    and the speed's jump at the end of the first, held, step happens in the air (in the
    water it would ring the stiff shell)."""
    cone = model.Cone.case1(E=1e15)
    dt = cone.T_sc / 100
    t = dt * np.arange(126)
    V = cone.V * (1 - 300.0 * t)
    slave = open_slave(fmus[0], instance_name="rest")
    slave.fmu.setupExperiment(startTime=0.0)
    set_values(slave, {"N": 12, "motion": "input", "E": cone.E, "h": cone.h, "R": cone.R,
                       "beta": cone.beta, "V": cone.V, "rho_s": cone.rho_s, "V_in": V[0],
                       "z0": 2.5 * dt * cone.V})
    slave.fmu.enterInitializationMode()
    slave.fmu.exitInitializationMode()
    names = ("a", "adot", "V_body", "F", "m_added", "acc", "F_rest", "stage")
    vr = [slave.vr[n] for n in names[:-1]]
    rows, stage = [], []
    for k in range(125):
        set_values(slave, {"V_in": V[k]})
        slave.fmu.doStep(currentCommunicationPoint=t[k], communicationStepSize=dt)
        rows.append(slave.fmu.getReal(vr))
        stage.append(slave.fmu.getInteger([slave.vr["stage"]])[0])
    slave.fmu.terminate()
    slave.fmu.freeInstance()
    a, adot, Vb, F, m, acc, F_rest = np.array(rows).T
    wet = np.array(stage) == 1
    rigid = 4.0 * cone.rho * a**2 * adot * Vb
    scale = np.abs(F).max()
    assert np.abs(F_rest - rigid)[wet].max() < 2e-4 * scale
    assert np.abs(m * acc)[wet].max() > 0.3 * scale      # the added-mass part is large
    np.testing.assert_allclose(F_rest, F - m * acc, rtol=0, atol=1e-9 * scale)


# ------------------------------------------------------------------------- the masters
T_SHORT = 4e-4            # 40 steps of 1e-5 s: contact at 0.12 ms (from 1 mm), then impact


@pytest.mark.parametrize("scheme", ["plain", "corrected"])
def test_libcosim_and_fmpy_ssp_agree(fmus, tmp_path, scheme):
    """The same coupled drop (case 1, 5 kg) in libcosim and in FMPy's SSP loop: every
    recorded signal to 1e-10 of its range, once both start the same way (start_at_V: the
    cone's first step at its parameter V; libcosim would give it body.V0 through its
    initialisation, FMPy gives every input 0.0). Without start_at_V, FMPy's cone holds
    V_in = 0 over the first step and the runs part by far more.
    The masters' times differ in the last bit (k steps of 1e-5 summed in FMPy, k * 10^4 ns
    / 1e9 in libcosim), which moves the cone's adaptive Radau steps at the level of its
    tolerance: at the default rtol = 1e-9 the runs differ by 1.6e-10 (in Pdot_e, a second
    derivative of the modes; 3e-11 in the strains), at rtol = 1e-11 by 3e-11 (measured)."""
    cone, body = cosim.drop_parameters(mass=5.0, scheme=scheme)
    cone["rtol"] = 1e-11
    late = dict(cone, start_at_V=0)
    lib, lib_late = cosim.run_libcosim_many([api_job(fmus, cone, body, 1e-5, T_SHORT, scheme),
                                             api_job(fmus, late, body, 1e-5, T_SHORT, scheme)])
    ssp = cosim.run_fmpy_ssp(cone, body, 1e-5, T_SHORT, scheme=scheme, fmus=fmus)
    assert lib.ok and ssp.ok and len(lib.t) == len(ssp.t) == 40
    assert np.abs(lib.F).max() > 1e3                      # the cone is in the water
    assert rel_diff(ssp, lib) < 1e-10
    # libcosim starts the connection with body.V0 whatever start_at_V says ...
    assert rel_diff(lib_late, lib) < 1e-10
    # ... FMPy's loop with 0.0: the cone's depth lags by V0 dt
    ssp_late = cosim.run_fmpy_ssp(late, body, 1e-5, T_SHORT, scheme=scheme, fmus=fmus)
    assert rel_diff(ssp_late, lib) > 1e-3


def test_a_diverging_exchange_stops_the_run_and_the_hosts_survive(fmus):
    """A body of 10 g (mass ratio 0.004) under the plain exchange: the speed overshoots
    below 0 in the impact stage, the cone discards the step (its contact line would
    recede), libcosim's run stops there with a status saying so (the child exits 0) and
    FMPy's loop raises: a detection, not a crash."""
    cone, body = cosim.drop_parameters(mass=0.01)
    run = cosim.run_libcosim(cone, body, 1e-5, 1e-3, fmus=fmus, isolated=True)
    assert not run.ok and run.status.startswith("stopped at t = ")
    assert 10 < len(run.t) < 100 and np.all(np.isfinite(run.V))
    with pytest.raises(fmpy.fmi1.FMICallException, match="discard"):
        cosim.run_fmpy_ssp(cone, body, 1e-5, 1e-3, fmus=fmus)


_REPEAT = r"""
import json, sys
from conefmu import cosim
fmus, n = (sys.argv[1], sys.argv[2]), int(sys.argv[3])
cone, body = cosim.drop_parameters(mass=5.0, height=1e-4)
first = None
for k in range(n):
    for master in ("libcosim", "ssp"):
        r = (cosim.run_libcosim(cone, body, 1e-5, 1e-4, fmus=fmus) if master == "libcosim"
             else cosim.run_fmpy_ssp(cone, body, 1e-5, 1e-4, fmus=fmus))
        assert r.ok and len(r.t) == 10, (master, k, r.status)
        v = [float(x) for x in r.F] + [float(x) for x in r.V]
        first = first or v
        assert max(abs(a - b) for a, b in zip(v, first)) <= 1e-10 * max(map(abs, first))
print("DONE", n, flush=True)
"""


def test_two_fmus_in_one_execution_twenty_times(fmus):
    """ConeFMU and DropBody in one libcosim execution and in one FMPy SSP run, 10 steps each
    (into the water: from 0.1 mm), 20 repetitions of each in two host processes of 10: no
    crash, no hang, the same numbers each time, both hosts exit 0."""
    for _ in range(2):
        proc = subprocess.run([sys.executable, "-c", _REPEAT, str(fmus[0]), str(fmus[1]),
                               "10"], capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr[-3000:] + proc.stdout[-1000:]
        assert "DONE 10" in proc.stdout


# ----------------------------------------------------------------- against the monolith
def _errors(run: CoupledRun, M: float) -> dict:
    """Against model.FreeDrop of case 1 from 1 mm, F away from t* (free_drop_errors)."""
    return free_drop_errors(run, CASE1, M, z0=1e-3)


def test_coupled_drop_at_mass_ratio_100_converges_to_the_free_drop(fmus, tmp_path):
    """Mass ratio M / m_a(R) = 100 (280 kg), case 1 from 1 mm, 4 ms (impact and
    penetration), plain exchange in libcosim at steps 4e-5, 2e-5, 1e-5 s (T_sc / 40 ..
    T_sc / 160) against model.FreeDrop: the coupling error falls at first order (the body's
    held force lags one step). Measured: V 6.1e-4, 3.0e-4, 1.6e-4 (2.0x, 1.9x per halving),
    F 2.7e-3, 9.3e-4, 4.6e-4 (2.9x, 2.0x); the corrected exchange at 1e-5 s: V 1.6e-4, F
    4.7e-4. Without the shell's elastic momentum rate Pdot_e the error stops falling at
    4e-4 in V (1.2x per halving measured): the test catches its loss."""
    M = 100 * M_A
    cone, body = cosim.drop_parameters(mass=M)
    steps = (4e-5, 2e-5, 1e-5)
    jobs = [api_job(fmus, cone, body, dt, 4e-3) for dt in steps]
    jobs.append(api_job(fmus, cone, body, 1e-5, 4e-3, scheme="corrected"))
    runs = cosim.run_libcosim_many(jobs)
    assert all(r.ok for r in runs)
    errs = [_errors(r, M) for r in runs]
    for name in ("V", "F"):
        ratios = [errs[i][name] / errs[i + 1][name] for i in range(2)]
        assert min(ratios) > 1.7, (name, [e[name] for e in errs[:3]], ratios)
    for e in errs[2:]:                   # the finest step, plain and corrected: the goal
        assert e["V"] < 3e-4 and e["F"] < 1e-3 and e["z"] < 1e-4, e


def test_ecco_runs_the_power_bond(fmus, tmp_path):
    """libcosim's ECCO algorithm with the power bond cone.F/cone.V_in - body.V/body.F, at
    mass ratio 100, starting at 1e-5 s with tolerances 1 W / 1e-3: the step adapts (4.8e-6
    to 4.4e-5 s measured over 3 ms, 170 steps) and the run agrees with the free drop (V
    3.1e-4, F 9.0e-4 measured)."""
    M = 100 * M_A
    cone, body = cosim.drop_parameters(mass=M)
    run, = cosim.run_libcosim_many([api_job(fmus, cone, body, 1e-5, 3e-3, algorithm="ecco",
                                            ecco={"abs_tolerance": 1.0,
                                                  "rel_tolerance": 1e-3})])
    assert run.ok and run.t[-1] >= 3e-3 - 1e-12
    h = np.diff(np.r_[0.0, run.t])
    assert h.min() < 0.8e-5 and h.max() > 2e-5            # it did change the step
    e = _errors(run, M)
    assert e["V"] < 1e-3 and e["F"] < 3e-3, e


# --------------------------------------------------------------------- the system files
def test_example_files_are_those_conefmu_writes(tmp_path):
    """examples/drop_test holds exactly what conefmu.cosim.system writes (regenerate with
    conefmu.cosim.write_examples('examples/drop_test'))."""
    written = cosim.write_examples(tmp_path)
    assert sorted(p.name for p in written) == sorted(system.EXAMPLE_FILES)
    for p in written:
        assert (ROOT / "examples" / "drop_test" / p.name).read_text() == p.read_text(), p.name


def test_example_system_files_run_in_libcosim_and_fmpy(fmus, tmp_path):
    """The example OSP system structures loaded by from_osp_config_file (FMUs and OSP model
    descriptions beside them; the fixed-step files connect the two ports as a variable
    group) give the same runs as the API; the example .ssd packed into an .ssp and run by
    FMPy agrees with them to 1e-8 (the files keep the default rtol = 1e-9, where the
    masters' last-bit time differences give 5e-10 plain and 4.9e-9 corrected over these
    20 steps, measured; test_libcosim_and_fmpy_ssp_agree shows 1e-10 at rtol = 1e-11); the
    ECCO file runs."""
    folder = tmp_path / "drop_test"
    shutil.copytree(ROOT / "examples" / "drop_test", folder)
    system.fmus_into(folder, *fmus)
    t_end = 2e-4
    cone, body = cosim.drop_parameters(mass=5.0)
    jobs = [{"osp": folder / f, "t_end": t_end}
            for f in ("OspSystemStructure.xml", "OspSystemStructure_corrected.xml",
                      "OspSystemStructure_ecco.xml")]
    jobs += [api_job(fmus, cone, body, system.EXAMPLE_STEP, t_end, s)
             for s in ("plain", "corrected")]
    plain, corrected, ecco, api_plain, api_corrected = cosim.run_libcosim_many(jobs)
    assert all(r.ok for r in (plain, corrected, ecco))
    assert rel_diff(plain, api_plain) == 0.0 and rel_diff(corrected, api_corrected) == 0.0
    assert rel_diff(plain, corrected) > 1e-6              # the schemes do differ
    assert ecco.t[-1] >= t_end - 1e-12 and len(ecco.t) != len(plain.t)
    for name, ref in (("SystemStructure.ssd", plain),
                      ("SystemStructure_corrected.ssd", corrected)):
        ssp = system.write_ssp(tmp_path / f"{name}.ssp", (folder / name).read_text(), *fmus)
        assert rel_diff(run_ssp_file(ssp, system.EXAMPLE_STEP, t_end), ref) < 1e-8, name


def test_drop_command(fmus, tmp_path):
    """`conefmu drop` on a short run: drop.csv, the four plots, the difference printed."""
    dist = tmp_path / "dist"
    system.fmus_into(dist, *fmus)
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "conefmu.cli", "drop", "--no-build",
                           "--dist", str(dist), "--out", str(out), "--t-end", "3e-4",
                           "--step", "2e-5"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "largest co-simulation - monolithic difference" in proc.stdout
    assert (out / "drop.csv").read_text().count("\n") == 16
    assert sorted(p.name for p in out.glob("drop_*.png")) == [
        "drop_F.png", "drop_V.png", "drop_gauge_strains.png", "drop_z.png"]
    bad = subprocess.run([sys.executable, "-m", "conefmu.cli", "drop", "--no-build",
                          "--dist", str(dist), "--out", str(out), "--mass", "0.1"],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "--mass" in bad.stderr and "shell" in bad.stderr
    # the interface-mass exchange with the body's inputs extrapolated: ratio 100 meets 1e-3
    # (measured: V 3.4e-5, F 4.9e-5 over 2 ms at 10 us steps, N = 12)
    iface = subprocess.run([sys.executable, "-m", "conefmu.cli", "drop", "--no-build",
                            "--dist", str(dist), "--out", str(tmp_path / "iface"), "--mass",
                            "280", "--t-end", "1e-3", "--scheme", "corrected_interface",
                            "--extrapolate", "1"], capture_output=True, text=True, timeout=600)
    assert iface.returncode == 0, iface.stderr[-3000:]
    largest = float(iface.stdout.split("largest: ")[1].split()[0])
    assert "corrected_interface exchange" in iface.stdout and largest < 1e-3, iface.stdout
    # the iterated exchange (fmpy, saved states) for a body of a tenth of m_a(R), where
    # every explicit exchange fails (measured over 3 ms at T_sc/100: V 3.2e-4, F 1.4e-3)
    light = subprocess.run([sys.executable, "-m", "conefmu.cli", "drop", "--no-build",
                            "--dist", str(dist), "--out", str(tmp_path / "light"), "--mass",
                            "0.28", "--t-end", "2e-3", "--step", "1.6159e-5", "--scheme",
                            "iterated"], capture_output=True, text=True, timeout=600)
    assert light.returncode == 0, light.stderr[-3000:]
    largest = float(light.stdout.split("largest: ")[1].split()[0])
    assert "fmpy iterated" in light.stdout and largest < 1e-2, light.stdout
    refused = subprocess.run([sys.executable, "-m", "conefmu.cli", "drop", "--no-build",
                              "--dist", str(dist), "--scheme", "iterated", "--algorithm",
                              "ecco"], capture_output=True, text=True, timeout=300)
    assert refused.returncode == 2 and "--algorithm" in refused.stderr, refused.stderr


# ------------------------------------------------- the stability bench's libcosim cells
def _stability_bench():
    import importlib.util
    spec = importlib.util.spec_from_file_location(
        "coupling_stability", ROOT / "bench" / "coupling_stability.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    return bench


def test_ratio_100_at_T_sc_over_100_within_1e_3_with_the_force_extrapolated(fmus):
    """Issue 17's goal at M / m_a(R) = 100 and T_sc/100 (16 us) in libcosim: DropBody with
    extrapolate = 1 (F_rest, m_added and Pdot_e continued linearly over the step) agrees with
    model.FreeDrop within 1e-3 on V and F, plain and corrected with the interface mass
    (cone.m_interface -> body.m_added, cone.F_rest_interface -> body.F_rest, M41) alike; the
    held exchange's F error is larger (first order against second). Measured at N = 20:
    held F 8.4e-4, linear 5.1e-4 (both schemes), V 1.9e-4."""
    M = 100 * M_A
    step = round(CASE1.T_sc / 100 * 1e9) / 1e9
    jobs, names = [], []
    for scheme, ex in (("plain", 0), ("plain", 1), ("corrected_interface", 1)):
        cone, body = cosim.drop_parameters(mass=M, scheme=scheme, extrapolate=ex)
        jobs.append(api_job(fmus, cone, body, step, 2.5 * CASE1.T_sc, scheme))
        names.append((scheme, ex))
    runs = cosim.run_libcosim_many(jobs)
    assert all(r.ok for r in runs), [r.status for r in runs]
    errs = dict(zip(names, (_errors(r, M) for r in runs), strict=True))
    for key in (("plain", 1), ("corrected_interface", 1)):
        assert errs[key]["V"] < 1e-3 and errs[key]["F"] < 1e-3, (key, errs[key])
    assert errs["plain", 1]["F"] < 0.8 * errs["plain", 0]["F"], errs


def test_stability_bench_classifies_libcosim_cells_against_the_free_drop(fmus):
    """bench/coupling_stability.py's libcosim cells (ConeFMU + DropBody in libcosim, N = 12,
    against the monolithic FreeDrop of the same cone): at mass ratio 0.1 and T_sc/100 the
    plain exchange (F + Pdot_e) is not accurate (it stops: a step is discarded, the bench
    calls it diverged, as the python master's plain F_body), at ratio 100 it is within 1 %
    (measured 3.1e-4 on V, 1.1e-3 on F at N = 20); ECCO at ratio 100 adapts its step below
    T_sc/100 and is within its measured error (2.6e-5 on V, 9.4e-5 on F at N = 20)."""
    bench = _stability_bench()
    fixed = bench.libcosim_study(cosim, fmus, (0.1, 100.0), (100,), schemes=("plain",),
                                 n_modes=12)
    light, heavy = fixed[("plain", 0.1, 100)], fixed[("plain", 100.0, 100)]
    assert light["class"] != "accurate", light
    assert heavy["class"] == "accurate" and heavy["e_V"] < 1e-3 and heavy["e_F"] < 3e-3, heavy
    ecco = bench.libcosim_study(cosim, fmus, (100.0,), (100,), schemes=("ecco",),
                                n_modes=12)[("ecco", 100.0, 100)]
    assert ecco["class"] == "accurate", ecco
    assert ecco["e_V"] < 1e-4 and ecco["e_F"] < 3e-4, ecco
    assert ecco["steps"] > 300 and ecco["h_min_T_sc"] < 0.01 - 1e-9, ecco


def test_stability_bench_refuses_a_libcosim_set_up_error_instead_of_a_cell(fmus):
    """A cone refused at its first step (N = 20 in an FMU built with N_max = 12) is a set-up
    error, not a diverged cell: the cone starts above the water, no exchange diverges in
    its first step. The bench stops with a message naming the cell and N."""
    bench = _stability_bench()
    with pytest.raises(RuntimeError, match=r"no step made .*N = 20"):
        bench.libcosim_study(cosim, fmus, (100.0,), (10,), schemes=("plain",), n_modes=20)


def test_iterated_fmpy_master_meets_the_ratio_0_1_goal_and_equals_the_library(fmus):
    """The iterated exchange (docs/coupling.md §5, (M42)) over the two FMUs in fmpy:
    ConeFMU with input_end = 1 (V linear to V_in_end over each step) and DropBody with the
    step's mean force, each step repeated from fmi2GetFMUstate until they agree on V. At
    M / m_a(R) = 0.1 and h = T_sc/100, where every explicit exchange fails (docs/coupling.md
    §4), within 1 % of model.FreeDrop (measured, N = 12: V 3.2e-4, F 2.1e-3), and equal to
    the library's master (model.analysis.coupling, the same iterated_step on the Solver and
    RigidBody) to the last bit."""
    from model.analysis import coupling as cp
    mass, h = 0.1 * M_A, CASE1.T_sc / 100
    cone, body = cosim.drop_parameters(CASE1, mass=mass, height=2e-3, n_modes=12)
    run, iterations = cosim.run_fmpy_iterated(cone, body, h, 3 * CASE1.T_sc, fmus=fmus)
    assert run.ok, run.status
    err = free_drop_errors(run, CASE1, mass, 2e-3, n_modes=12)
    assert err["V"] < 1e-3 and err["F"] < 1e-2, err
    lib = cp.coupled_drop(CASE1, mass, h, 3 * CASE1.T_sc, "iterated", z0=2e-3, n_modes=12)
    np.testing.assert_array_equal(run.V, lib.V[1:])
    np.testing.assert_array_equal(run.F, lib.F[1:])
    np.testing.assert_array_equal(iterations, lib.iterations)


def test_iterated_fmpy_master_retries_a_discarded_trial_like_the_library(fmus):
    """At h = T_sc/10 (ratio 0.1) one trial speed makes the Wagner condition break in the
    cone (measured: one trial in 30 steps, N = 12 and 20): ConeFMU discards that doStep,
    the master restores the saved state and tries halfway back (iterated_step), as the
    library does with the WagnerBreakdown: the same run to the last bit, no crash."""
    from model.analysis import coupling as cp
    mass, h = 0.1 * M_A, CASE1.T_sc / 10
    cone, body = cosim.drop_parameters(CASE1, mass=mass, height=2e-3, n_modes=12)
    run, iterations = cosim.run_fmpy_iterated(cone, body, h, 3 * CASE1.T_sc, fmus=fmus)
    assert run.ok, run.status
    lib = cp.coupled_drop(CASE1, mass, h, 3 * CASE1.T_sc, "iterated", z0=2e-3, n_modes=12)
    np.testing.assert_array_equal(run.V, lib.V[1:])
    np.testing.assert_array_equal(iterations, lib.iterations)
