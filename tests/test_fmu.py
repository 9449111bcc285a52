"""Tests of the FMU (issue 4): ConeFMU built with conefmu.build, run in fmpy and libcosimpy.

Three layers, as in the Modelica Reference-FMUs / FMPy tests:

* validate: fmpy's validator and the modelDescription (units, ranges, descriptions,
  InitialUnknowns, DefaultExperiment, state capabilities);
* simulate: every output of the FMU equals a direct `model.simulate` sampled at the times the
  FMU actually reached (fmpy at three communication steps, libcosimpy at its nanosecond
  times), to 1e-9 of each signal's largest magnitude; N below N_max;
* state: reset and re-run, two instances in one process, get/set and (de)serialise the FMU
  state and continue; errors (bad parameters, a Wagner breakdown) in a child process that
  must free the failed instance, run a new one and exit cleanly (tests/fmu_child.py).

The FMUs (N_max = 20 and 8) are built once per session into a temporary folder.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy.validation import validate_fmu

import model
from conefmu.build import build
from support.hosts import open_slave, set_values

HERE = Path(__file__).resolve().parent
RTOL = 1e-9
N_MAX = 20
GAUGES = (0.25, 0.5, 0.75, 0.95)
STRAINS = ("xx_inner", "xx_outer", "tt_inner", "tt_outer")
CONE = model.Cone.case2(V=12.0)          # the FMU's defaults
T_SC = CONE.T_sc                         # R sin(beta) / V = 14.47 ms
PARAMETERS = ("h", "beta", "V", "N", "R", "E", "rho_s", "nu", "rho") + tuple(
    f"gauge{k}.x_rel" for k in range(1, 5))
OUTPUTS = ("a", "adot", "stage", "F", "w_max") + tuple(f"b[{n}]" for n in range(1, N_MAX + 1)) \
    + tuple(f"gauge{k}.{q}" for k in range(1, 5)
            for q in ("w",) + tuple(f"eps_{s}" for s in STRAINS))


# ------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="session")
def fmu20(tmp_path_factory):
    return build(tmp_path_factory.mktemp("fmu20"), n_max=20)


@pytest.fixture(scope="session")
def fmu8(tmp_path_factory):
    return build(tmp_path_factory.mktemp("fmu8"), n_max=8)


@pytest.fixture(scope="session")
def unzipped20(fmu20, tmp_path_factory):
    """The N_max = 20 FMU extracted once; shared by all in-process instances."""
    return fmpy.extract(str(fmu20), unzipdir=str(tmp_path_factory.mktemp("fmu20_x")))


# ------------------------------------------------------------------------------- helpers
def expected(cone, n_modes, t, n_max=N_MAX, **simulate_options):
    """What every output of the FMU must be at times t: a direct `model.simulate` run."""
    res = model.simulate(cone, n_modes, t_eval=np.asarray(t, dtype=float), **simulate_options)
    n_modes = res.n_modes
    want = {"a": res.a, "adot": res.adot, "stage": res.stage, "F": res.F,
            "w_max": res.w_max()}
    for n in range(n_max):
        want[f"b[{n + 1}]"] = res.b[:, n] if n < n_modes else np.zeros(len(res.t))
    x = np.array(GAUGES) * cone.R
    w, eps = res.w(x), res.strains(x)
    for k in range(len(GAUGES)):
        want[f"gauge{k + 1}.w"] = w[:, k]
        for s in STRAINS:
            want[f"gauge{k + 1}.eps_{s}"] = eps[s][:, k]
    return want


def mismatches(got, want, rtol=RTOL):
    """Signals whose max |got - want| exceeds rtol * max |want| (exactly 0 if want is 0)."""
    bad = []
    for name, ref in want.items():
        g, ref = np.asarray(got[name], dtype=float), np.asarray(ref, dtype=float)
        if g.shape != ref.shape:
            bad.append(f"{name}: shape {g.shape} != {ref.shape}")
            continue
        err, scale = np.max(np.abs(g - ref)), np.max(np.abs(ref))
        if not err <= rtol * scale:
            bad.append(f"{name}: max error {err:.3g} vs scale {scale:.3g}")
    return bad


def fmu_times(t):
    """The times the FMU reached when a master stepped from t[k-1] by t[k] - t[k-1]."""
    t = np.asarray(t, dtype=float)
    return np.concatenate([t[:1], t[:-1] + (t[1:] - t[:-1])])


class Run:
    """A low-level fmpy FMU2Slave run that reads every output after every step."""

    def __init__(self, unzip_dir, fmu_path, name="instance", params=None):
        self.slave = open_slave(fmu_path, unzip_dir=unzip_dir, instance_name=name)
        self.fmu = self.slave.fmu
        md = self.slave.model_description
        outs = [v for v in md.modelVariables if v.causality == "output"]
        self.real = [v.name for v in outs if v.type == "Real"]
        self.int = [v.name for v in outs if v.type == "Integer"]
        self._vr_real = [self.slave.vr[n] for n in self.real]
        self._vr_int = [self.slave.vr[n] for n in self.int]
        self.init(params)

    def init(self, params=None):
        self.fmu.setupExperiment(startTime=0.0)
        set_values(self.slave, params or {})
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        self.t = 0.0

    def read(self):
        return dict(zip(self.real, self.fmu.getReal(self._vr_real), strict=True),
                    **dict(zip(self.int, self.fmu.getInteger(self._vr_int), strict=True)))

    def advance(self, grid):
        """doStep along the communication points `grid` (grid[0] = now); returns the outputs
        after each step as {name: array} and the times the FMU reached."""
        assert grid[0] == self.t
        rows, times = [], []
        for t0, t1 in zip(grid[:-1], grid[1:], strict=True):
            self.fmu.doStep(currentCommunicationPoint=t0, communicationStepSize=t1 - t0)
            rows.append(self.read())
            times.append(t0 + (t1 - t0))
            self.t = t1
        return {k: np.array([r[k] for r in rows]) for k in rows[0]}, np.array(times)

    def free(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


def grid(t_end, dt):
    return np.arange(round(t_end / dt) + 1) * dt


def run_child(unzip_dir, cases, timeout=120):
    """Run tests/fmu_child.py on `cases`; returns (returncode, parsed lines, stderr)."""
    proc = subprocess.run([sys.executable, str(HERE / "fmu_child.py"), str(unzip_dir),
                           json.dumps(cases)], capture_output=True, text=True,
                          timeout=timeout, cwd=HERE)
    lines = [json.loads(s) for s in proc.stdout.splitlines() if s.startswith("{")]
    return proc.returncode, {c["name"]: c for c in lines}, proc.stderr


# ------------------------------------------------------------------------------ validate
def test_validate_fmu(fmu20, fmu8):
    assert validate_fmu(str(fmu20)) == []
    assert validate_fmu(str(fmu8)) == []


def test_fmu_ships_the_kernel_and_runs_it_without_a_compiler(fmu20, unzipped20, tmp_path):
    """The FMU's model/ carries radau_kernel.c, byte for byte the package's, and the library
    compiled from it for this platform (conefmu.build). An instance on a fresh table cache
    with no C compiler reachable runs that library: its log says `kernel: shipped`, and
    nothing is compiled into the cache. The CLI, the demo, the build script and the test
    helpers are not shipped."""
    from model.integrate import kernel
    resources = Path(unzipped20) / "resources"
    shipped = resources / "model" / "integrate" / "radau_kernel.c"
    assert shipped.read_bytes() == kernel.SOURCE.read_bytes()
    assert (shipped.parent / kernel.library_name()).exists()
    for left_out in ("conefmu/cli", "conefmu/build.py"):
        assert not (resources / left_out).exists(), left_out
    assert (resources / "conefmu" / "slaves" / "cone.py").exists()
    code = """
import json, sys
sys.path.insert(0, sys.argv[3])
from support.hosts import open_slave
slave = open_slave(sys.argv[1], unzip_dir=sys.argv[2])
slave.fmu.setupExperiment(startTime=0.0)
slave.fmu.enterInitializationMode()
slave.fmu.exitInitializationMode()
slave.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-3)
print(json.dumps([r.message for r in slave.logs if r.message.startswith("kernel:")]))
"""
    bin_dir = tmp_path / "bin"                   # python, and no compiler, on PATH
    bin_dir.mkdir()
    (bin_dir / "python").symlink_to(sys.executable)
    env = {"PATH": str(bin_dir), "CC": "/bin/false", "HOME": str(tmp_path),
           "CONEFMU_CACHE_DIR": str(tmp_path / "cache"),
           "PYTHONPATH": str(HERE.parent)}
    proc = subprocess.run([sys.executable, "-c", code, str(fmu20),
                           str(unzipped20), str(HERE)], capture_output=True, text=True, env=env,
                          timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = json.loads(proc.stdout.strip().splitlines()[-1])
    assert len(lines) == 1 and lines[0].startswith("kernel: shipped ("), lines
    assert str(resources) in lines[0]
    assert not list((tmp_path / "cache").rglob("radau_kernel-*"))


def test_model_description(fmu20, fmu8):
    md = fmpy.read_model_description(str(fmu20))
    by_name = {v.name: v for v in md.modelVariables}
    assert set(PARAMETERS + OUTPUTS) <= set(by_name)
    for name in PARAMETERS:
        assert by_name[name].causality == "parameter", name
    for name in OUTPUTS:
        assert by_name[name].causality == "output", name
    assert by_name["N"].type == by_name["stage"].type == "Integer"

    units = {u.name: u for u in md.unitDefinitions}
    for v in md.modelVariables:
        assert v.description, f"{v.name} has no description"
        if v.type == "Real":
            assert v.unit in units, f"{v.name}: unit {v.unit!r} not in UnitDefinitions"
        if v.causality == "parameter" and v.type != "String":
            assert v.min is not None and v.max is not None, f"{v.name} lacks min/max"
            assert float(v.min) <= float(v.start) <= float(v.max), v.name
    expect_units = {"h": "m", "beta": "rad", "V": "m/s", "R": "m", "E": "Pa", "rho_s": "kg/m3",
                    "nu": "1", "rho": "kg/m3", "a": "m", "adot": "m/s", "F": "N", "w_max": "m",
                    "b[1]": "m", "gauge1.w": "m", "gauge1.x_rel": "1", "gauge4.eps_tt_outer": "1"}
    assert {k: by_name[k].unit for k in expect_units} == expect_units
    beta = by_name["beta"]
    assert beta.displayUnit == "deg"
    deg = {d.name: d for d in units["rad"].displayUnits}["deg"]
    assert deg.factor == pytest.approx(180 / math.pi, rel=1e-15) and deg.offset == 0
    assert float(beta.max) == pytest.approx(math.radians(30), rel=1e-15) and float(beta.min) > 0
    assert (by_name["N"].min, by_name["N"].max) == ("1", str(N_MAX))
    assert units["N"].baseUnit.kg == 1 and units["N"].baseUnit.m == 1 \
        and units["N"].baseUnit.s == -2

    outputs = [v for v in md.modelVariables if v.causality == "output"]
    assert [u.variable for u in md.initialUnknowns] == outputs
    assert [u.variable for u in md.outputs] == outputs
    de = md.defaultExperiment
    assert float(de.startTime) == 0.0 and float(de.stopTime) == 0.04
    assert float(de.stepSize) == 1e-4
    cs = md.coSimulation
    assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate
    assert cs.canHandleVariableCommunicationStepSize

    md8 = fmpy.read_model_description(str(fmu8))
    names8 = [v.name for v in md8.modelVariables]
    assert "b[8]" in names8 and "b[9]" not in names8
    n8 = {v.name: v for v in md8.modelVariables}["N"]
    assert (n8.start, n8.max) == ("8", "8")


def test_start_values_round_trip(fmu20):
    """A master that applies the XML start values must get exactly the FMU's defaults
    (pythonfmu writes '%.16g', which loses beta = radians(10); FmiSlave.to_xml writes repr())."""
    md = fmpy.read_model_description(str(fmu20))
    defaults = {"h": CONE.h, "beta": CONE.beta, "V": CONE.V, "R": CONE.R, "E": CONE.E,
                "rho_s": CONE.rho_s, "nu": CONE.nu, "rho": CONE.rho}
    defaults.update({f"gauge{k + 1}.x_rel": x for k, x in enumerate(GAUGES)})
    start = {v.name: float(v.start) for v in md.modelVariables if v.name in defaults}
    assert start == defaults


# ------------------------------------------------------------------------------ simulate
@pytest.mark.parametrize("divisions", [10, 100, 1000])
def test_simulate_fmu_equals_model(unzipped20, divisions):
    """fmpy.simulate_fmu at dt = T_sc/10, /100, /1000 over 3 T_sc (3000 steps for /1000)."""
    dt = T_SC / divisions
    r = fmpy.simulate_fmu(unzipped20, stop_time=3 * T_SC, output_interval=dt, step_size=dt)
    assert len(r) == 3 * divisions + 1
    got = {name: r[name] for name in OUTPUTS}
    want = expected(CONE, N_MAX, fmu_times(r["time"]))
    assert mismatches(got, want) == []
    assert set(np.unique(r["stage"])) == {1, 2}          # both stages are covered


@pytest.mark.parametrize("case", ["case1", "case2_V12", "aluminium_8deg"])
def test_fmu_reproduces_the_reference_csv(unzipped20, fmu20, case):
    """Every output of the FMU along the grid of a committed reference trajectory
    (tests/reference/, written at a validated commit) to 1e-7 of each signal's largest
    value (tests/test_reference.py says why): a change of the physics moves the library and
    the FMU together and passes test_simulate_fmu_equals_model, but fails here."""
    sys.path.insert(0, str(HERE / "reference"))
    import make_reference as ref
    cone, want = ref.cone_of(case), ref.load(case)
    params = {k: getattr(cone, k) for k in ("h", "beta", "V", "R", "E", "rho_s", "nu", "rho")}
    run = Run(unzipped20, fmu20, name=f"ref_{case}", params=params)
    try:
        got, times = run.advance(want["t"])
    finally:
        run.free()
    np.testing.assert_allclose(times, want["t"][1:], rtol=0, atol=1e-15)
    names = {"stage": "stage", "a": "a", "adot": "adot", "F": "F", "w_max": "w_max"}
    names.update({f"b[{n}]": f"b{n}" for n in range(1, 21)})
    names.update({f"gauge{k}.{q}": f"gauge{k}.{q}" for k in range(1, 5)
                  for q in ("w",) + tuple(f"eps_{s}" for s in STRAINS)})
    bad = []
    for out, col in names.items():
        ref_values = want[col][1:]
        err = np.abs(np.asarray(got[out], float) - ref_values).max()
        if not err <= 1e-7 * np.abs(ref_values).max():
            bad.append(f"{out}: {err:.3g} of {np.abs(ref_values).max():.3g}")
    assert bad == []


_LIBCOSIM_CHILD = r"""
import json, sys
from libcosimpy.CosimEnums import CosimVariableType
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimObserver import CosimObserver
from libcosimpy.CosimSlave import CosimLocalSlave

fmu, step_ns, n_steps = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
names = sys.argv[4:]
log_output_level(CosimLogLevel.WARNING)
execution = CosimExecution.from_step_size(step_ns)
index = execution.add_local_slave(CosimLocalSlave(fmu_path=fmu, instance_name="cone"))
vr = {v.name.decode(): v.reference for v in execution.slave_variables(index)}
observer = CosimObserver.create_time_series(buffer_size=n_steps + 10)
execution.add_observer(observer)
for name in names:
    assert observer.start_time_series(index, vr[name], CosimVariableType.REAL)
assert execution.step(n_steps)
out = {}
for name in names:
    # from_step=1: libcosimpy trims as many samples as there are step numbers equal to 0,
    # which drops the last sample when step 0 is included
    t_ns, steps, values = observer.time_series_real_samples(index, vr[name], from_step=1,
                                                            sample_count=n_steps)
    out[name] = {"t_ns": list(t_ns), "steps": list(steps), "values": list(values)}
print("RESULT " + json.dumps(out))
"""


def test_libcosimpy_equals_model(fmu20):
    """The same run in libcosim (OSP's master): 300 steps of T_sc/100 rounded to ns. In a
    child process: libcosim calls std::terminate when an FMU fails to initialise, which
    would take the whole test session down with it."""
    step_ns, n_steps = round(T_SC / 100 * 1e9), 300
    names = ("a", "F", "b[1]", "gauge2.eps_xx_inner", "gauge4.eps_tt_outer")
    proc = subprocess.run([sys.executable, "-c", _LIBCOSIM_CHILD, str(fmu20), str(step_ns),
                           str(n_steps), *names], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:] + proc.stdout[-2000:]
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    result = json.loads(line[len("RESULT "):])
    times = result[names[0]]["t_ns"]
    got = {}
    for name in names:
        assert result[name]["steps"] == list(range(1, n_steps + 1))
        assert result[name]["t_ns"] == times
        got[name] = np.array(result[name]["values"])
    assert times[-1] == n_steps * step_ns
    t = np.array(times, dtype=np.int64) / 1e9           # the FMU's doubles: ns / 1e9
    want = expected(CONE, N_MAX, t)
    assert mismatches(got, {k: want[k] for k in names}) == []


@pytest.mark.parametrize("fidelity", ["auto", "rigid", "quasistatic", "plate"])
def test_fidelity_parameter(unzipped20, fidelity):
    """The FMU's fidelity and tolerance parameters make the same choice as
    simulate(fidelity=..., tolerance=...), and give its numbers."""
    dt = T_SC / 100
    r = fmpy.simulate_fmu(unzipped20, stop_time=3 * T_SC, output_interval=dt,
                          start_values={"fidelity": fidelity, "tolerance": 0.05})
    t = fmu_times(r["time"])
    want = expected(CONE, N_MAX, t, fidelity=fidelity, tolerance=0.05)
    assert mismatches({k: r[k] for k in OUTPUTS}, want) == []


def test_bad_fidelity_fails_initialisation(unzipped20):
    """A fidelity that is not one of the five names: initialisation fails, naming it."""
    messages = []

    def log(*args):
        messages.append(args[-1].decode() if isinstance(args[-1], bytes) else str(args[-1]))
    with pytest.raises(fmpy.fmi1.FMICallException):
        fmpy.simulate_fmu(unzipped20, stop_time=T_SC, start_values={"fidelity": "best"},
                          debug_logging=True, logger=log)
    assert any("fidelity" in m and "auto" in m for m in messages), messages


def test_n_below_n_max(unzipped20, fmu20, fmu8):
    """N = 8 on the N_max = 20 FMU: b[9..20] stay exactly 0, the rest equals the library at
    N = 8; the N_max = 8 build with its default N, loaded in the same process after the
    N_max = 20 one, gives the same numbers (each build has its own slave module name)."""
    dt = T_SC / 100
    r = fmpy.simulate_fmu(unzipped20, stop_time=3 * T_SC, output_interval=dt,
                          start_values={"N": 8})
    t = fmu_times(r["time"])
    for n in range(9, N_MAX + 1):
        assert np.all(r[f"b[{n}]"] == 0.0), n
    assert np.any(r["b[8]"] != 0.0)
    assert mismatches({k: r[k] for k in OUTPUTS}, expected(CONE, 8, t)) == []
    r8 = fmpy.simulate_fmu(str(fmu8), stop_time=3 * T_SC, output_interval=dt)
    assert mismatches({k: r8[k] for k in r8.dtype.names[1:]}, expected(CONE, 8, t, n_max=8)) == []


# --------------------------------------------------------------------------------- state
def test_reset_and_rerun(unzipped20, fmu20):
    """fmi2Reset restores the instance as instantiated, default parameters included: after a
    run with V = 12, a reset and a part run with V = 8, a reset and a run with the defaults
    repeat the first run exactly."""
    g = grid(1.5 * T_SC, T_SC / 50)
    run = Run(unzipped20, fmu20)
    first, t = run.advance(g)
    assert mismatches(first, expected(CONE, N_MAX, t)) == []
    run.fmu.reset()
    run.init({"V": 8.0})
    other, _ = run.advance(g[:16])
    assert not np.array_equal(other["F"], first["F"][:15])
    run.fmu.reset()
    run.init()
    again, _ = run.advance(g)
    for name in first:
        np.testing.assert_array_equal(again[name], first[name], err_msg=name)
    run.free()


def test_two_instances_independent(unzipped20, fmu20):
    """Two instances (V = 12 and 8) stepped alternately in one process."""
    g = grid(2 * T_SC, T_SC / 50)
    one = Run(unzipped20, fmu20, name="one")
    two = Run(unzipped20, fmu20, name="two", params={"V": 8.0})
    rows = {1: [], 2: []}
    for t0, t1 in zip(g[:-1], g[1:], strict=True):
        for key, run in ((1, one), (2, two)):
            out, _ = run.advance(np.array([t0, t1]))
            rows[key].append(out)
    t = fmu_times(g)[1:]
    for key, cone, run in ((1, CONE, one), (2, CONE.replace(V=8.0), two)):
        got = {k: np.concatenate([r[k] for r in rows[key]]) for k in rows[key][0]}
        assert mismatches(got, expected(cone, N_MAX, t)) == [], f"instance {key}"
        run.free()


def test_many_instantiations_in_one_process(unzipped20, fmu20):
    """pythonfmu 0.7.0 drops a reference to the slave module's namespace on every
    fmi2Instantiate (NTNU-IHB/PythonFMU#228): without the compensation in the generated
    script the second instance fails, hangs or crashes. 30 instantiate/free cycles leave the
    namespace's reference count unchanged and a last instance still runs correctly."""
    Run(unzipped20, fmu20, name="warm").free()
    namespace = sys.modules["ConeFMU_n20"].__dict__
    before = sys.getrefcount(namespace)
    for i in range(30):
        open_slave(fmu20, unzip_dir=unzipped20, instance_name=f"cycle{i}").fmu.freeInstance()
    assert sys.getrefcount(namespace) == before
    run = Run(unzipped20, fmu20, name="last")
    out, t = run.advance(grid(0.2 * T_SC, T_SC / 50))
    assert mismatches(out, expected(CONE, N_MAX, t)) == []
    run.free()


@pytest.mark.parametrize("t1, t2", [(0.5, 1.5), (1.0, 2.0)], ids=["impact", "penetration"])
def test_get_set_serialize_state(unzipped20, fmu20, t1, t2):
    """State saved at t1 (impact stage: t* = 0.81 T_sc; or penetration), run to t2, restore,
    run to t2 again: identical. The same after serialize / free / deserialize, and with the
    deserialized state in a second, fresh instance."""
    dt = T_SC / 40
    g = grid(t2 * T_SC, dt)
    k1 = round(t1 * T_SC / dt)
    run = Run(unzipped20, fmu20)
    run.advance(g[:k1 + 1])
    state = run.fmu.getFMUstate()
    at_t1 = run.read()
    first, t = run.advance(g[k1:])
    assert mismatches(first, expected(CONE, N_MAX, t)) == []

    def same(out):
        for name in first:
            np.testing.assert_array_equal(out[name], first[name], err_msg=name)

    run.fmu.setFMUstate(state)
    run.t = g[k1]
    assert run.read() == at_t1                          # outputs restored too
    again, _ = run.advance(g[k1:])
    same(again)

    blob = run.fmu.serializeFMUstate(state)
    run.fmu.freeFMUstate(state)
    assert isinstance(blob, bytes) and len(blob) > 0
    restored = run.fmu.deSerializeFMUstate(blob)
    run.fmu.setFMUstate(restored)
    run.t = g[k1]
    again, _ = run.advance(g[k1:])
    same(again)
    run.fmu.freeFMUstate(restored)

    other = Run(unzipped20, fmu20, name="other")
    other_state = other.fmu.deSerializeFMUstate(blob)
    other.fmu.setFMUstate(other_state)
    other.t = g[k1]
    assert other.read() == at_t1
    again, _ = other.advance(g[k1:])
    same(again)
    other.fmu.freeFMUstate(other_state)
    other.free()
    run.free()


# -------------------------------------------------------------------------------- errors
BAD_PARAMETERS = [
    ("beta=0", {"beta": 0.0}, "beta"),
    ("beta=1rad", {"beta": 1.0}, "beta"),
    ("h<0", {"h": -0.01}, "h"),
    ("h=nan", {"h": float("nan")}, "h"),
    ("N=0", {"N": 0}, "N"),
    ("N>N_max", {"N": N_MAX + 1}, "N"),
    ("gauge1.x_rel=0", {"gauge1.x_rel": 0.0}, "gauge1.x_rel"),
    ("gauge1.x_rel=1.5", {"gauge1.x_rel": 1.5}, "gauge1.x_rel"),
]


def test_bad_parameters_fail_initialisation(unzipped20):
    """Each bad parameter: exitInitializationMode returns a non-OK status, the log names the
    parameter (and its range when out of range); the child host frees the instance, runs a
    new one with good parameters and exits 0."""
    cases = [{"name": name, "params": params, "expect": "init", "dt": T_SC / 100, "steps": 5}
             for name, params, _ in BAD_PARAMETERS]
    code, out, stderr = run_child(unzipped20, cases)
    assert code == 0, f"child host died with {code}:\n{stderr[-3000:]}"
    for name, params, var in BAD_PARAMETERS:
        case = out[name]
        assert case["failed"] is not None, f"{name}: initialisation did not fail"
        assert case["failed"]["function"] == "fmi2ExitInitializationMode"
        assert case["failed"]["status"] >= 3, name             # fmi2Error or fmi2Fatal
        text = "\n".join(case["messages"])
        assert f"'{var}'" in text, f"{name}: message does not name {var}: {text!r}"
        value = params[var]
        if math.isfinite(value):                                 # out of range: range given
            assert "outside its range" in text, f"{name}: {text!r}"
        assert case["after"]["finite"] and case["after"]["steps"] == 5, name


THIN = dict(h=0.5e-3, R=0.128, beta=math.radians(6.0), V=15.0, E=1.2e11, rho_s=2700.0)


def test_wagner_breakdown_discards(unzipped20):
    """A shell too flexible for its entry speed (the thin aluminium case 1 cone at V = 15 m/s,
    h = 0.5 mm): the Wagner condition breaks down (library: WagnerBreakdown); the FMU's doStep
    returns fmi2Discard with the cause logged; the host carries on and exits 0."""
    cone = model.Cone(**THIN)
    dt = cone.T_sc / 100
    solver, g = model.Solver(cone, n_modes=N_MAX), grid(3 * cone.T_sc, dt)
    k_fail = None
    for k, t in enumerate(g):
        try:
            solver.advance_to(float(t))
        except model.WagnerBreakdown:
            k_fail = k
            break
    # a skip here would hide the discard path for good: if the library stops breaking down on
    # this shell, the test must be given a thinner one, so it fails
    assert k_fail is not None, ("this thin shell no longer breaks down in the library: "
                                "choose a cone that does (thinner, faster), or the FMU's "
                                "discard path goes untested")
    cases = [{"name": "thin", "params": THIN, "expect": "discard", "dt": dt, "steps": 300}]
    code, out, stderr = run_child(unzipped20, cases)
    assert code == 0, f"child host died with {code}:\n{stderr[-3000:]}"
    case = out["thin"]
    assert case["initialised"]
    assert case["failed"] == {"function": "fmi2DoStep", "status": 2,
                              "text": "fmi2DoStep failed with status 2 (discard)."}
    assert case["t_fail"] == pytest.approx(g[k_fail - 1], rel=1e-12)   # the same step fails
    text = "\n".join(case["messages"])
    assert "discarded" in text and "WagnerBreakdown" in text and "Wagner condition" in text
    assert case["after"]["finite"]
