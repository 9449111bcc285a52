"""Tests of the FMI plumbing (conefmu.fmi) on the toy oscillator FMU (tests/toy_slave.py).

Anything that makes the FMU return fmi2Fatal runs in a subprocess: after Fatal the FMI
standard forbids further calls, fmpy never frees the instance, and libcosim even
aborts the process.
"""

import json
import math
import shutil
import subprocess
import sys
import textwrap
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
for p in (str(REPO), str(TESTS)):  # plain `pytest` does not put the repo root on sys.path
    if p not in sys.path:
        sys.path.insert(0, p)

import fmpy  # noqa: E402
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.fmi2 import fmi2LastSuccessfulTime, fmi2Terminated  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

from conefmu import fmi  # noqa: E402
from support import hosts as fmi_testing  # noqa: E402

FATAL, DISCARD, ERROR, WARNING = 4, 2, 3, 1
X0, K, M = 0.01, 100.0, 1.0
OMEGA = math.sqrt(K / M)


@pytest.fixture(scope="session")
def toy_fmu(tmp_path_factory):
    """The toy FMU, shipping only conefmu/fmi/ (not the rest of the package)."""
    out = tmp_path_factory.mktemp("fmu")
    pkg = out / "stage" / "conefmu"
    pkg.mkdir(parents=True)
    shutil.copytree(REPO / "conefmu" / "fmi", pkg / "fmi",
                    ignore=shutil.ignore_patterns("__pycache__", "testing.py"))
    # a regular package, as the real build ships: an installed conefmu (a regular package)
    # would win over a namespace portion whatever the order of sys.path
    (pkg / "__init__.py").write_text('"""conefmu plumbing only (toy FMU)."""\n')
    return fmi.build_fmu(TESTS / "toy_slave.py", out, packages=[pkg])


@pytest.fixture(scope="session")
def toy_dir(toy_fmu, tmp_path_factory):
    return fmpy.extract(str(toy_fmu), unzipdir=str(tmp_path_factory.mktemp("unzipped")))


def run_child(code, *args, timeout=120, cwd=None, env=None):
    """Run python code in a fresh process; return (returncode, last JSON line, output)."""
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code), *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
        env=env,
    )
    out = None
    for line in proc.stdout.splitlines():
        if line.startswith("{"):
            out = json.loads(line)
    return proc.returncode, out, proc.stdout + proc.stderr


def initialized(toy_fmu, toy_dir, name="toy", **values):
    slave = fmi_testing.open_slave(toy_fmu, unzip_dir=toy_dir, instance_name=name)
    slave.fmu.setupExperiment(startTime=0.0)
    slave.fmu.enterInitializationMode()
    fmi_testing.set_values(slave, values)
    slave.fmu.exitInitializationMode()
    return slave


def outputs(slave):
    return tuple(slave.fmu.getReal([slave.vr[n] for n in ("x", "v", "dissipated")])) + tuple(
        slave.fmu.getInteger([slave.vr["steps"]])
    )


def run(slave, t0, t1, dt=0.01):
    n = round((t1 - t0) / dt)
    for i in range(n):
        slave.fmu.doStep(t0 + i * dt, dt)
    return t0 + n * dt


# ---- modelDescription.xml -------------------------------------------------------------


def test_validate_fmu_reports_no_problems(toy_fmu):
    assert validate_fmu(str(toy_fmu)) == []


def test_model_description_has_units_ranges_and_capabilities(toy_fmu):
    md = fmpy.read_model_description(str(toy_fmu))
    units = {u.name: u for u in md.unitDefinitions}
    n = units["N"].baseUnit
    assert (n.kg, n.m, n.s) == (1, 1, -2)
    rad = units["rad"]
    assert rad.baseUnit.rad == 1
    assert [(d.name, d.factor) for d in rad.displayUnits] == [("deg", 57.29577951308232)]

    var = {v.name: v for v in md.modelVariables}
    assert (var["mass"].unit, float(var["mass"].min), float(var["mass"].max)) == ("kg", 1e-6, 1e6)
    assert var["mass"].description == "oscillating mass"
    assert (var["phase"].unit, var["phase"].displayUnit) == ("rad", "deg")
    assert float(var["phase"].max) == math.pi
    assert (var["substeps"].type, int(var["substeps"].min), int(var["substeps"].max)) == (
        "Integer",
        1,
        1000,
    )
    assert var["x"].unit == "m" and var["v"].unit == "m/s" and var["omega"].unit == "rad/s"

    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    ex = md.defaultExperiment
    assert (float(ex.startTime), float(ex.stopTime), float(ex.stepSize)) == (0.0, 2.0, 0.01)
    assert sorted(u.variable.name for u in md.initialUnknowns) == sorted(
        ["omega", "x", "v", "dissipated", "steps"]
    )


def test_declare_rejects_undefined_units_and_overridden_entry_points():
    from toy_slave import ToyOscillator

    slave = ToyOscillator(instance_name="direct")
    slave.speed = 1.0
    with pytest.raises(ValueError, match="not defined"):
        slave.parameter("speed", unit="furlong/fortnight")
    with pytest.raises(ValueError, match="displayUnit"):
        slave.parameter("speed", unit="m/s", display_unit="deg")
    with pytest.raises(TypeError, match="entry point"):
        type("Bad", (fmi.FmiSlave,), {"do_step": lambda self, t, dt: True})


def test_real_start_values_round_trip():
    from toy_slave import ToyOscillator

    slave = ToyOscillator(instance_name="direct")
    slave.phase = math.radians(10)  # "%.16g" would write 0.1745329251994329
    slave.damping = 0.1 + 0.2
    starts = {sv.get("name"): sv[0].get("start") for sv in slave.to_xml().find("ModelVariables")}
    assert float(starts["phase"]) == math.radians(10)
    assert float(starts["damping"]) == 0.1 + 0.2
    assert starts["substeps"] == "10" and starts["defer_init_errors"] == "false"


def test_log_escapes_percent_signs():
    from toy_slave import ToyOscillator

    slave = ToyOscillator(instance_name="direct")
    slave.log("100% done")
    assert slave.log_queue[-1].msg == "100%% done"  # the wrapper uses it as a printf format


def test_warnings_during_an_fmi_call_go_to_that_instances_log():
    import threading
    import warnings

    from pythonfmu.enums import Fmi2Status
    from toy_slave import ToyOscillator

    slave = ToyOscillator(instance_name="direct")
    seen = []
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        warnings.showwarning = lambda message, *args, **kw: seen.append(str(message))
        fmi.route_warnings_to_fmi_logger()

        def call():  # an FMI call that warns, while another thread warns too
            warnings.warn("inside (100%)", RuntimeWarning, stacklevel=1)
            other = threading.Thread(target=warnings.warn, args=("other thread",))
            other.start()
            other.join()

        slave._guard("get_real", call)
        warnings.warn("outside", stacklevel=1)
    logged = [m for m in slave.log_queue if "inside" in m.msg]
    assert len(logged) == 1 and logged[0].status == Fmi2Status.warning
    assert logged[0].msg.startswith("RuntimeWarning: inside (100%%) [test_fmi_plumbing.py:")
    assert seen == ["other thread", "outside"]


# ---- simulation -----------------------------------------------------------------------


def test_simulate_fmu_matches_analytic_solution(toy_fmu):
    result = fmpy.simulate_fmu(
        str(toy_fmu),
        stop_time=1.0,
        output_interval=0.01,
        start_values={"damping": 0.0},
        output=["x", "v", "steps"],
    )
    t = result["time"]
    assert t[-1] == pytest.approx(1.0)
    err = max(abs(x - X0 * math.cos(OMEGA * ti)) for ti, x in zip(t, result["x"], strict=True))
    assert err < 1e-7
    assert result["steps"][-1] == 100


def test_displayed_phase_sets_initial_state(toy_fmu, toy_dir):
    slave = initialized(toy_fmu, toy_dir, phase=math.pi / 2)
    x, v, _, _ = outputs(slave)
    assert x == pytest.approx(0.0, abs=1e-15) and v == pytest.approx(-X0 * OMEGA)
    slave.fmu.terminate()
    slave.fmu.freeInstance()


# ---- FMU state ------------------------------------------------------------------------


def test_get_set_fmu_state_reproduces_the_run(toy_fmu, toy_dir):
    slave = initialized(toy_fmu, toy_dir, damping=0.7)
    t1 = run(slave, 0.0, 0.3)
    state = slave.fmu.getFMUstate()
    t2 = run(slave, t1, 0.8)
    first = outputs(slave)
    for _ in range(2):  # a state restores again: the toy changes its arrays in place
        slave.fmu.setFMUstate(state)
        assert outputs(slave)[3] == 30  # hidden step counter restored
        run(slave, t1, t2)
        assert outputs(slave) == first  # bit-identical, numpy state included
    slave.fmu.freeFMUstate(state)
    slave.fmu.terminate()
    slave.fmu.freeInstance()


def test_serialized_state_resumes_in_another_instance(toy_fmu, toy_dir):
    a = initialized(toy_fmu, toy_dir, "a", damping=0.7, force=0.2)
    t1 = run(a, 0.0, 0.3)
    state = a.fmu.getFMUstate()
    blob = a.fmu.serializeFMUstate(state)
    a.fmu.freeFMUstate(state)
    t2 = run(a, t1, 0.8)
    expected = outputs(a)

    # Same instance, state rebuilt from bytes.
    restored = a.fmu.deSerializeFMUstate(blob)
    a.fmu.setFMUstate(restored)
    a.fmu.freeFMUstate(restored)
    run(a, t1, t2)
    assert outputs(a) == expected

    # A fresh instance with other parameters takes over parameters and hidden state.
    b = initialized(toy_fmu, toy_dir, "b", damping=5.0)
    restored = b.fmu.deSerializeFMUstate(blob)
    b.fmu.setFMUstate(restored)
    b.fmu.freeFMUstate(restored)
    fmi_testing.set_values(b, {"force": 0.2})  # inputs are the master's business
    run(b, t1, t2)
    assert outputs(b) == expected
    for s in (a, b):
        s.fmu.terminate()
        s.fmu.freeInstance()


# ---- status mapping -------------------------------------------------------------------


def test_discarded_step_keeps_state_and_host_continues(toy_fmu, toy_dir):
    slave = initialized(toy_fmu, toy_dir)
    t = run(slave, 0.0, 0.1)
    before = outputs(slave)
    fmi_testing.set_values(slave, {"request_discard": True})
    with pytest.raises(FMICallException) as info:
        slave.fmu.doStep(t, 0.01)
    assert info.value.status == DISCARD
    assert slave.fmu.getBooleanStatus(fmi2Terminated) is True
    assert slave.fmu.getRealStatus(fmi2LastSuccessfulTime) == pytest.approx(t)
    discards = [r for r in slave.logs if r.category == "logStatusDiscard"]
    assert discards and "request_discard" in discards[-1].message
    assert "(100% deliberate)" in discards[-1].message  # '%' survived the printf proxy
    # Status warning, not discard: libcosim prints discard-status messages at debug only.
    assert discards[-1].status == WARNING
    assert outputs(slave) == before

    fmi_testing.set_values(slave, {"request_discard": False})
    run(slave, t, t + 0.05)
    assert outputs(slave)[3] == before[3] + 5
    slave.fmu.terminate()
    slave.fmu.freeInstance()


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
def test_too_large_step_and_non_finite_outputs_discard(toy_fmu, toy_dir):
    slave = initialized(toy_fmu, toy_dir, substeps=1)
    with pytest.raises(FMICallException) as info:
        slave.fmu.doStep(0.0, 0.5)  # omega*h = 5
    assert info.value.status == DISCARD
    assert "smaller step" in slave.messages(WARNING)[-1]
    slave.fmu.doStep(0.0, 0.01)  # the master retries with a smaller step
    fmi_testing.set_values(slave, {"force": math.inf})
    with pytest.raises(FMICallException) as info:
        slave.fmu.doStep(0.01, 0.01)
    assert info.value.status == DISCARD
    assert "output 'x' is nan" in slave.messages(WARNING)[-1]
    slave.fmu.terminate()
    slave.fmu.freeInstance()


BAD_PARAMETER_CHILD = """
    import gc, json, sys
    sys.path[:0] = [sys.argv[3], sys.argv[4]]
    import fmpy
    from support.hosts import open_slave, set_values

    fmu_path, unzip_dir, values = sys.argv[1], sys.argv[2], json.loads(sys.argv[5])
    report = {}

    def attempt(name, values):
        slave = open_slave(fmu_path, unzip_dir=unzip_dir, instance_name=name)
        slave.fmu.setupExperiment(startTime=0.0)
        slave.fmu.enterInitializationMode()
        set_values(slave, values)
        try:
            slave.fmu.exitInitializationMode()
            status = 0
        except fmpy.fmi1.FMICallException as exc:
            status = exc.status
        return slave, status

    def class_refs():
        # The slave module lives in this interpreter.  pythonfmu DECREFs the class (and
        # instance) once more on the failure path; FmiSlave._fail pre-pays that.
        gc.collect()
        return sys.getrefcount(sys.modules["toy_slave"].ToyOscillator)

    warm, _ = attempt("warm", {})
    warm.fmu.freeInstance()
    baseline = class_refs()
    bad, report["status"] = attempt("bad", values)
    report["logs"] = [[r.status, r.category, r.message] for r in bad.logs]
    bad.fmu.freeInstance()  # not allowed after Fatal by the standard, but must be safe
    report["refs_after_bad"] = class_refs() - baseline
    good, report["second_status"] = attempt("good", {})
    good.fmu.doStep(0.0, 0.01)
    report["x_after_step"] = good.fmu.getReal([good.vr["x"]])[0]
    good.fmu.terminate()
    good.fmu.freeInstance()
    report["refs_after_good"] = class_refs() - baseline
    print(json.dumps(report))
"""


@pytest.mark.parametrize(
    "values, names",
    [
        ({"mass": -1.0}, ["'mass'", "oscillating mass", "-1.0 kg", "[1e-06, 1000000.0] kg"]),
        ({"substeps": 0}, ["'substeps'", "= 0", "[1, 1000]"]),
        ({"x0": math.nan}, ["'x0'", "nan", "not finite"]),
        ({"damping": 1e5}, ["'damping'", "damping ratio"]),  # the slave's own cross-check
    ],
)
def test_bad_parameter_fails_initialization_and_host_survives(toy_fmu, toy_dir, values, names):
    rc, out, text = run_child(
        BAD_PARAMETER_CHILD, toy_fmu, toy_dir, REPO, TESTS, json.dumps(values)
    )
    assert rc == 0, text
    assert out["status"] == FATAL  # pythonfmu 0.7.0 cannot return fmi2Error
    errors = [m for s, c, m in out["logs"] if s == ERROR and c == "logStatusError"]
    assert errors, out["logs"]
    assert errors[0].startswith("exit_initialization_mode failed: ")
    for name in names:
        assert name in errors[0]
    assert any("unknown error" in m for s, c, m in out["logs"] if s == FATAL)  # pythonfmu's own
    # Balanced; without the INCREF in FmiSlave._fail it would drop by one per failure.
    assert out["refs_after_bad"] == 0 and out["refs_after_good"] == 0
    assert out["second_status"] == 0
    assert out["x_after_step"] == pytest.approx(X0 * math.cos(OMEGA * 0.01), rel=1e-3)


def test_corrupt_serialized_state_is_rejected_with_a_message(toy_fmu, toy_dir):
    code = """
        import json, sys
        sys.path[:0] = [sys.argv[3], sys.argv[4]]
        import fmpy
        from support.hosts import open_slave
        slave = open_slave(sys.argv[1], unzip_dir=sys.argv[2])
        slave.fmu.setupExperiment(startTime=0.0)
        slave.fmu.enterInitializationMode()
        slave.fmu.exitInitializationMode()
        state = slave.fmu.deSerializeFMUstate(b"garbage")  # cannot fail: no instance to report
        try:
            slave.fmu.setFMUstate(state)
            status = 0
        except fmpy.fmi1.FMICallException as exc:
            status = exc.status
        print(json.dumps({"status": status, "errors": slave.messages(3)}))
    """
    rc, out, text = run_child(code, toy_fmu, toy_dir, REPO, TESTS)
    assert rc == 0, text
    assert out["status"] == FATAL
    assert "set_fmu_state failed: not an FMU state of this FMU" in out["errors"][0]


def test_fmu_is_self_contained(toy_fmu, tmp_path):
    """A host without the repo on sys.path runs the FMU from its own resources/."""
    code = """
        import json, sys, fmpy
        r = fmpy.simulate_fmu(sys.argv[1], stop_time=0.1)
        print(json.dumps({"x": float(r["x"][-1]), "fmi": sys.modules["conefmu.fmi"].__file__}))
    """
    env = {k: v for k, v in __import__("os").environ.items() if k != "PYTHONPATH"}
    rc, out, text = run_child(code, toy_fmu, cwd=tmp_path, env=env)
    assert rc == 0, text
    assert out["fmi"].endswith("/resources/conefmu/fmi/__init__.py")
    assert not out["fmi"].startswith(str(REPO))


# ---- exit-time abort workaround -------------------------------------------------------


def test_exit_hook_finds_the_loaded_pythonfmu_library(toy_fmu, toy_dir):
    slave = initialized(toy_fmu, toy_dir)
    libs = fmi.loaded_pythonfmu_libraries()
    assert str(Path(toy_dir, "binaries", "linux64", "ToyOscillator.so")) in libs
    assert fmi.exit_hook._exit_hook_installed
    slave.fmu.terminate()
    slave.fmu.freeInstance()


def test_no_abort_at_exit_after_error_40_runs(toy_fmu):
    """40 hosts hit fmi2Fatal and exit without freeing; bench/ runs 200 (+200 without)."""
    codes, results = fmi_testing.exit_stress(toy_fmu, {"mass": -1.0}, runs=40, jobs=3)
    assert codes == {0: 40}, [r for r in results if r["rc"] != 0][:3]
    for r in results:
        assert r["out"]["error"] == "fmi2ExitInitializationMode failed with status 4 (fatal)."
        assert "'mass'" in r["out"]["messages"][0]


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind not installed")
def test_valgrind_sees_the_exit_bug_only_without_workaround(toy_fmu, request):
    """Deterministic version of the abort test (~30-60 s): run with ``pytest -m slow``."""
    markexpr = request.config.getoption("markexpr") or ""
    if "slow" not in markexpr or "not slow" in markexpr:
        pytest.skip("slow: select with -m slow")
    with ThreadPoolExecutor(2) as pool:
        without, with_ = pool.map(
            lambda w: fmi_testing.valgrind_exit_errors(toy_fmu, {"mass": -1.0}, workaround=w),
            [False, True],
        )
    assert any("finalizePythonInterpreter" in b and "_dl_fini" in b for b in without[0]), without[
        1
    ][-3000:]
    assert with_[0] == [], with_[0]


# ---- libcosim -------------------------------------------------------------------------

COSIM_CHILD = """
    import json, sys
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)  # libcosim logs FMI debug output to stdout
    execution = CosimExecution.from_step_size(step_size=10_000_000)  # ns: 0.01 s
    index = execution.add_local_slave(CosimLocalSlave(fmu_path=sys.argv[1], instance_name="toy"))
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    vr = {v.name.decode(): v.reference for v in execution.slave_variables(index)}
    assert execution.real_initial_value(index, vr["damping"], 0.0)
    if sys.argv[2] in ("defer", "auto"):
        assert execution.real_initial_value(index, vr["mass"], -1.0)
    if sys.argv[2] == "defer":
        assert execution.boolean_initial_value(index, vr["defer_init_errors"], True)
    ok = execution.step(100)
    report = {"ok": ok, "time_ns": execution.status().current_time}
    if ok:
        report["x"], report["v"] = observer.last_real_values(index, [vr["x"], vr["v"]])
        report["steps"] = observer.last_integer_values(index, [vr["steps"]])[0]
    print(json.dumps(report), flush=True)
"""


def test_libcosim_steps_the_fmu_and_reads_outputs(toy_fmu):
    rc, out, text = run_child(COSIM_CHILD, toy_fmu, "plain")
    assert rc == 0, text
    assert out["ok"] and out["time_ns"] == 1_000_000_000 and out["steps"] == 100
    assert out["x"] == pytest.approx(X0 * math.cos(OMEGA), abs=1e-8)
    assert out["v"] == pytest.approx(-X0 * OMEGA * math.sin(OMEGA), abs=1e-7)


@pytest.mark.parametrize("policy", ["defer", "auto"])
def test_libcosim_survives_a_bad_parameter_with_deferred_init_errors(toy_fmu, policy):
    # With the "fatal" policy libcosim calls std::terminate (SIGABRT); "auto" (the toy's
    # default) defers because libcosim is in the process.
    rc, out, text = run_child(COSIM_CHILD, toy_fmu, policy)
    assert rc == 0, text
    assert out["ok"] is False and out["time_ns"] == 0
    assert "parameter 'mass'" in text and "deferred" in text
    # the doStep that fails says why, with a status libcosim prints at its default levels
    assert "[FMI status=error, category=logStatusError] do_step(t=0.0" in text
    assert "discarded: initialization failed: parameter 'mass'" in text


def test_host_detection_defers_only_in_libcosim(monkeypatch):
    from conefmu.fmi import hosts

    monkeypatch.setattr(hosts, "_HOST_ENDS_ON_INIT_ERROR", None)
    monkeypatch.delenv("CONEFMU_INIT_ERRORS", raising=False)
    code = """
        import json, sys
        from conefmu.fmi import hosts
        before = hosts.host_ends_process_on_init_error()
        hosts._HOST_ENDS_ON_INIT_ERROR = None
        from libcosimpy._internal import libcosimc
        libcosimc()                                      # loads libcosimc.so
        print(json.dumps({"detected": [before, hosts.host_ends_process_on_init_error()]}))
    """
    env = dict(__import__("os").environ, PYTHONPATH=str(REPO))
    env.pop("CONEFMU_INIT_ERRORS", None)
    rc, out, text = run_child(code, env=env)
    assert rc == 0, text
    assert out["detected"] == [False, True]
    for forced, expect in (("defer", True), ("fatal", False)):
        monkeypatch.setenv("CONEFMU_INIT_ERRORS", forced)
        assert hosts.host_ends_process_on_init_error() is expect
