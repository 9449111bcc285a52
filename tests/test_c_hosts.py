"""ConeFMU in hosts without Python (issue 16): a minimal C FMI host and a libcosimc program.

Both hosts (tests/support/csrc/*.c) are compiled here with the machine's C compiler and run
as subprocesses with the environment of `conefmu host-env` (libpython preloaded, this
environment's site-packages on PYTHONPATH).  Exit crash (pythonfmu finalises Python after
the C++ static destructors of numpy/scipy ran, see conefmu/fmi/exit_hook.py): RUNS runs of
the minimal host with a cold table cache, RUNS with a warm one and RUNS runs of four
instances in one libcosim execution must all exit 0, with the numbers of a direct model
run. RUNS is 6 by default, to keep the suite's time in check (the whole module then costs
about a minute of wall time on a 2-core machine); the issue's count is 20:
CONEFMU_C_HOST_RUNS=20 (bench/c_host_exit.py counts more, with and without the fix).

Where the time goes (one warm run is ~0.5 s of CPU): starting Python in the host and
importing numpy, scipy.special and the FMU's packages is ~80 % of it, the 20 steps almost
nothing; a cold run adds the table build with its scipy.optimize/integrate imports and the
compilation of the Radau kernel (~1 s).  So the cold runs here start from a cache that holds
only the compiled kernel (the tables are cold: their imports are what the crash needs), and
two runs are cold without it; all runs go two at a time.  The FMU ships its compiled kernel
(main's build), so the hosts load it from resources/; one test runs an FMU built without it,
which compiles the kernel inside the C host (a subprocess started from an FMI call).
"""

from __future__ import annotations

import math
import os
import zipfile
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import model
from conefmu.cli import host_env
from support import c_hosts as harness

STOP, STEP = 0.002, 1e-4           # 20 steps: the crash is at exit, not in the steps
RUNS = int(os.environ.get("CONEFMU_C_HOST_RUNS", "6"))
JOBS = 2


@pytest.fixture(scope="module")
def hosts(tmp_path_factory):
    if harness.compiler() is None:
        pytest.skip("no C compiler ($CC, cc, gcc or clang) to build the C hosts")
    try:
        env = host_env.apply()
    except host_env.HostEnvError as exc:
        pytest.skip(f"this Python cannot be embedded by a C host: {exc}")
    out = tmp_path_factory.mktemp("c_hosts")
    exe = {"fmi_host": harness.build("fmi_host", out)}
    try:
        exe["cosim_host"] = harness.build("cosim_host", out)
    except harness.BuildError as exc:
        exe["cosim_host"] = exc
    return exe, env


@pytest.fixture(scope="module")
def fmu(tmp_path_factory):
    from conefmu.build import build
    path = build(tmp_path_factory.mktemp("c_hosts_fmu"), n_max=20)
    unzipped = tmp_path_factory.mktemp("c_hosts_fmu_x")
    with zipfile.ZipFile(path) as z:
        z.extractall(unzipped)
    return path, unzipped


@pytest.fixture(scope="module")
def warm_cache(hosts, fmu, tmp_path_factory):
    """A table cache filled (the tables) by one run of the minimal host."""
    cache = tmp_path_factory.mktemp("c_hosts_warm_cache")
    r = harness.run_host(hosts[0]["fmi_host"], [fmu[1], STOP, STEP, "--quiet"], cache,
                         hosts[1])
    assert r.returncode == 0, r.describe()
    return cache


def cosim_exe(hosts):
    exe = hosts[0]["cosim_host"]
    if isinstance(exe, Exception):
        pytest.skip(f"cannot build the libcosimc host: {exe}")
    return exe


@pytest.fixture(scope="module")
def reference():
    """Every Real and Integer output of a direct model run at the hosts' stop time."""
    cone, t = model.Cone(), (round(STOP / STEP) - 1) * STEP + STEP
    res = model.simulate(cone, 20, t_eval=np.array([t]))
    out = {"a": res.a[-1], "adot": res.adot[-1], "F": res.F[-1], "stage": int(res.stage[-1]),
           "w_max": res.w_max()[-1]}
    out.update({f"b[{n + 1}]": res.b[-1, n] for n in range(20)})
    return out


def check_runs(runs, reference, instances=1):
    bad = [r.describe() for r in runs if r.returncode != 0]
    assert not bad, f"{len(bad)} of {len(runs)} runs failed or crashed; first: {bad[0]}"
    for r in runs:
        assert len(r.outputs) == instances, r.stdout[-2000:]
        for name, got in r.outputs.items():
            for key, want in reference.items():
                assert math.isclose(got[key], want, rel_tol=1e-9, abs_tol=1e-300), \
                    f"{name}.{key}: {got[key]} != {want}"


def test_host_env_check_passes():
    assert any("numpy" in line for line in host_env.check())


def test_minimal_host_cold_cache_exits_cleanly(hosts, fmu, reference, warm_cache, tmp_path):
    exe, env = hosts[0]["fmi_host"], hosts[1]
    runs = harness.run_many(exe, [fmu[1], STOP, STEP, "--quiet"], RUNS, True, tmp_path, env,
                            jobs=JOBS, kernel_from=warm_cache)
    check_runs(runs, reference)


def test_minimal_host_cold_cache_and_kernel_build_exits_cleanly(hosts, reference, tmp_path):
    """Nothing cached and an FMU without the shipped kernel: the host also compiles the
    kernel (a subprocess started from inside fmi2ExitInitializationMode)."""
    from conefmu.build import build
    path = build(tmp_path / "dist", n_max=20, ship_kernel=False)
    unzipped = tmp_path / "fmu"
    with zipfile.ZipFile(path) as z:
        z.extractall(unzipped)
    exe, env = hosts[0]["fmi_host"], hosts[1]
    runs = harness.run_many(exe, [unzipped, STOP, STEP, "--quiet"], 2, True, tmp_path, env,
                            jobs=JOBS)
    check_runs(runs, reference)


def test_minimal_host_warm_cache_exits_cleanly(hosts, fmu, reference, warm_cache, tmp_path):
    exe, env = hosts[0]["fmi_host"], hosts[1]
    with ThreadPoolExecutor(JOBS) as pool:
        runs = list(pool.map(lambda _: harness.run_host(exe, [fmu[1], STOP, STEP, "--quiet"],
                                                        warm_cache, env), range(RUNS)))
    check_runs(runs, reference)


@pytest.mark.parametrize("options", [["--threads", "worker"], ["--threads", "each"],
                                     ["--no-free"], ["--finalize"]],
                         ids=["worker-thread", "thread-per-instance", "no-free", "finalize"])
def test_minimal_host_thread_layouts_and_exit_paths(hosts, fmu, reference, warm_cache,
                                                    tmp_path, options):
    """Two instances, cold tables: FMI calls on one other thread or one thread per instance
    (pythonfmu's interpreter thread is yet another), a host that exits with its instances
    alive (fmpy does after an error), and one that calls finalizePythonInterpreter itself
    before returning (the exit hook then has nothing left to do)."""
    exe, env = hosts[0]["fmi_host"], hosts[1]
    runs = harness.run_many(exe, [fmu[1], STOP, STEP, "--quiet", "-n", 2, *options], 2, True,
                            tmp_path, env, jobs=JOBS, kernel_from=warm_cache)
    check_runs(runs, reference, instances=2)


def test_libcosimc_host_four_instances_exit_cleanly(hosts, fmu, reference, warm_cache,
                                                    tmp_path):
    exe, env = cosim_exe(hosts), hosts[1]
    runs = harness.run_many(exe, [fmu[0], STOP, STEP, "-n", 4], RUNS, True, tmp_path, env,
                            jobs=JOBS, kernel_from=warm_cache)
    check_runs(runs, reference, instances=4)


# ------------------------------------------------------------- errors that keep hosts alive
ISSUE_CASES = [("V=-1", ["V=-1"], "parameter 'V'"), ("V=nan", ["V=nan"], "parameter 'V' = nan"),
               ("N=50", ["N=50"], "parameter 'N'"), ("beta=40deg", ["beta=0.698"],
                                                      "parameter 'beta'"),
               ("fidelity", ["fidelity=unknown"], "parameter fidelity = 'unknown'"),
               ("motion", ["motion=fly"], "parameter motion = 'fly'"),
               ("mass<shell", ["motion=free_drop", "mass=100"], "shell's own mass")]
THIN = ["h=0.0005", "R=0.128", f"beta={math.radians(6.0)!r}", "V=15", "E=1.2e11",
        "rho_s=2700"]


@pytest.mark.parametrize("label, values, cause", ISSUE_CASES, ids=[c[0] for c in ISSUE_CASES])
def test_libcosimc_host_survives_a_bad_parameter(hosts, fmu, warm_cache, label, values, cause):
    """Instance 0 bad, instance 1 valid, log level warning (cosim-cli's default): libcosim
    would call std::terminate on a failed initialisation; ConeFMU defers the failure to the
    first doStep, which discards: the execution stops at t = 0, the host exits normally and
    the cause is printed twice with status error."""
    exe, env = cosim_exe(hosts), hosts[1]
    r = harness.run_host(exe, [fmu[0], STOP, STEP, "-n", 2, *[f"0:{v}" for v in values]],
                         warm_cache, env)
    assert r.returncode == 2, r.describe()
    assert r.fails == ["cosim_execution_simulate_until: 11 Simulation error: cone0: "
                       "Step not complete"], r.describe()
    text = r.stdout + r.stderr
    lines = [ln for ln in text.splitlines() if "[FMI status=error" in ln and cause in ln]
    assert len(lines) == 2, text[-3000:]
    assert "exit_initialization_mode failed (deferred to do_step" in lines[0]
    assert "do_step(t=0.0, dt=0.0001) discarded: initialization failed" in lines[1]
    assert "DONE 0\n" in r.stdout


def test_libcosimc_host_shows_a_wagner_breakdown_at_level_warning(hosts, fmu, warm_cache):
    exe, env = cosim_exe(hosts), hosts[1]
    r = harness.run_host(exe, [fmu[0], 0.004, 2.5e-5, *THIN], warm_cache, env)
    assert r.returncode == 2, r.describe()
    assert r.fails == ["cosim_execution_simulate_until: 11 Simulation error: cone0: "
                       "Step not complete"]
    text = r.stdout + r.stderr
    assert "[warning] [FMI status=warning, category=logStatusDiscard] do_step(t=" in text
    assert "discarded: WagnerBreakdown: Wagner condition" in text


@pytest.mark.parametrize("label, values, cause", ISSUE_CASES, ids=[c[0] for c in ISSUE_CASES])
def test_minimal_host_reports_a_bad_parameter_and_goes_on(hosts, fmu, reference, warm_cache,
                                                          label, values, cause):
    """Not libcosim: fmi2ExitInitializationMode fails (fmi2Fatal; pythonfmu has no
    fmi2Error) with the cause logged at status error; the valid instance beside it runs to
    the end and the host exits normally."""
    exe, env = hosts[0]["fmi_host"], hosts[1]
    r = harness.run_host(exe, [fmu[1], STOP, STEP, "-n", 2, "--quiet",
                               *[f"0:{v}" for v in values]], warm_cache, env)
    assert r.returncode == 2, r.describe()
    assert r.fails == ["cone0 fmi2ExitInitializationMode Fatal"]
    errors = [ln for ln in r.logs if ln.startswith("cone0 Error logStatusError: ")]
    assert errors and cause in errors[0], r.logs
    assert "exit_initialization_mode failed: " in errors[0]
    assert math.isclose(r.outputs["cone1"]["F"], reference["F"], rel_tol=1e-9)


@pytest.fixture(scope="module")
def body_fmu(tmp_path_factory):
    from conefmu.build import build_body
    path = build_body(tmp_path_factory.mktemp("c_hosts_body"))
    unzipped = tmp_path_factory.mktemp("c_hosts_body_x")
    with zipfile.ZipFile(path) as z:
        z.extractall(unzipped)
    return unzipped


def test_minimal_host_runs_the_drop_body_and_reports_a_bad_mass(hosts, body_fmu, warm_cache):
    """DropBody in a host without Python: unconnected it falls freely (V = V0 + g t, z = z0 +
    V0 t + g t^2 / 2, closed forms); a negative mass fails fmi2ExitInitializationMode with the
    cause logged, beside a valid instance that runs to the end; the host exits normally."""
    exe, env = hosts[0]["fmi_host"], hosts[1]
    r = harness.run_host(exe, [body_fmu, STOP, STEP, "-n", 2, "--quiet", "mass=5.0",
                               "V0=8.28", "z0=-0.001", "0:mass=-1.0"], warm_cache, env)
    assert r.returncode == 2, r.describe()
    assert len(r.fails) == 1 and "fmi2ExitInitializationMode" in r.fails[0], r.fails
    assert any("mass" in ln for ln in r.logs if " Error " in ln), r.logs
    (out,) = r.outputs.values()
    t = round(STOP / STEP) * STEP
    assert math.isclose(out["V"], 8.28 + 9.81 * t, rel_tol=1e-12)
    assert math.isclose(out["z"], -0.001 + 8.28 * t + 0.5 * 9.81 * t * t, rel_tol=1e-10)


@pytest.mark.parametrize("delta, extra", [("0.5", []), ("-30", []), ("0.5", ["--through-bytes"])],
                         ids=["trial-off", "trial-discarded", "through-bytes"])
def test_minimal_host_repeats_steps_from_saved_states(hosts, fmu, warm_cache, delta, extra):
    """An iterating master's pattern (docs/coupling.md §5) in a host without Python: each
    step first tried with V_in_end + delta from fmi2GetFMUstate, restored with
    fmi2SetFMUstate and made again; the first step crosses first contact (z0 = 1 mm at
    12 m/s: 83 us). A trial of -30 m/s makes the contact line recede: ConeFMU discards it,
    the host restores and goes on. Every output equals the run without trials to the last
    digit printed (%.17g), and the host exits 0. Through bytes: each saved state (held by
    the host as a pointer to the FMU's copy in memory) is serialised, freed, and the state
    restored is the one deserialised from its bytes, a checkpoint's way."""
    args = [fmu[1], STOP, STEP, "--quiet", "motion=input", "input_end=1", "V_in=12",
            "V_in_end=12", "z0=1e-3"]
    plain = harness.run_host(hosts[0]["fmi_host"], args, warm_cache, hosts[1])
    tried = harness.run_host(hosts[0]["fmi_host"], args + ["--retry", f"V_in_end={delta}",
                                                          *extra], warm_cache, hosts[1])
    for r in (plain, tried):
        assert r.returncode == 0, r.describe()
    trials = [line for line in tried.stdout.splitlines() if line.startswith("TRIAL ")]
    assert len(trials) == round(STOP / STEP), tried.stdout[-2000:]
    discarded = sum(line.endswith(" Discard") for line in trials)
    assert (discarded > 0) == (delta == "-30"), trials
    assert tried.outputs == plain.outputs and plain.outputs["cone0"]["a"] > 0
