"""Errors that keep the host alive and say why (issue 16, items 2-4), in the Python hosts.

* libcosim (libcosimpy) ends the process when an initialisation call fails, so there
  ConeFMU's initialisation never fails: fmi2ExitInitializationMode logs the cause with
  status error and returns OK, and doStep discards, logging the cause again with status
  error.  Every invalid value of the robustness fuzzer (bench/fuzz_fmu.py: NaN, +-inf,
  negative, zero, below min, above max, 1e300, 1e-300 for every Real parameter, and the
  same for the motion's mass, g and z0 where the value is invalid; bad N; h >= R), the
  issue's cases and the motion's (an unknown motion, a body lighter than its shell) run in
  one libcosimpy process at log level warning
  (cosim-cli's default; libcosimpy's own default prints everything): the host survives all
  of them, each cause is printed, and a valid execution afterwards gives model.simulate's
  numbers.
* A Wagner breakdown is logged with status warning, which libcosim prints at level warning.
* fmpy (not libcosim): fmi2ExitInitializationMode returns fmi2Fatal as before.
* Warnings raised inside FMI calls (here: the Radau kernel does not compile) reach the FMI
  logger with status warning instead of the host's stderr.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap

import fmpy
import numpy as np
import pytest

import model
from conefmu.build import build

REAL_PARAMETERS = ("h", "beta", "V", "R", "E", "rho_s", "nu", "rho", "rtol") + tuple(
    f"gauge{k}.x_rel" for k in range(1, 5)) + ("mass", "g", "z0")
KINDS = ("nan", "inf", "-inf", "negative", "zero", "below_min", "above_max", "huge", "tiny")
N_MAX = 20


@pytest.fixture(scope="module")
def fmu(tmp_path_factory):
    return build(tmp_path_factory.mktemp("host_errors_fmu"), n_max=N_MAX)


def bad_cases(fmu):
    """(label, {parameter: value}, what the message must contain)."""
    md = fmpy.read_model_description(str(fmu))
    var = {v.name: v for v in md.modelVariables}
    cases = []
    for name in REAL_PARAMETERS:
        lo, hi, start = float(var[name].min), float(var[name].max), float(var[name].start)
        values = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf, "negative": -start,
                  "zero": 0.0, "below_min": 0.5 * lo, "above_max": 2.0 * hi, "huge": 1e300,
                  "tiny": 1e-300}
        cases += [(f"{name}={kind}", {name: values[kind]}, f"parameter '{name}'")
                  for kind in KINDS
                  if not (math.isfinite(values[kind]) and lo <= values[kind] <= hi)]
    cases += [(f"N={n}", {"N": n}, "parameter 'N'")
              for n in (0, -3, N_MAX + 1, 2**31 - 1, -(2**31), 50)]
    cases += [("V=-1", {"V": -1.0}, "parameter 'V'"),
              ("beta=40deg", {"beta": 0.698}, "parameter 'beta'"),
              ("h>=R", {"R": 0.5, "h": 0.75}, "h must be smaller than R"),
              ("fidelity=unknown", {"fidelity": "unknown"}, "parameter fidelity = 'unknown'"),
              ("motion=fly", {"motion": "fly"}, "parameter motion = 'fly'"),
              ("mass<shell", {"motion": "free_drop", "mass": 100.0}, "shell's own mass")]
    return cases


COSIMPY_CHILD = r"""
import json, os, sys
from libcosimpy.CosimEnums import CosimVariableType
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimObserver import CosimObserver
from libcosimpy.CosimSlave import CosimLocalSlave

log_output_level(CosimLogLevel.WARNING)        # cosim-cli's default level
fmu, cases = sys.argv[1], json.load(open(sys.argv[2]))
report = []

def run(values, stop_ns, names=("bad", "good")):
    ex = CosimExecution.from_step_size(step_size=100_000)           # 0.1 ms
    index = [ex.add_local_slave(CosimLocalSlave(fmu_path=fmu, instance_name=n)) for n in names]
    observer = CosimObserver.create_last_value()
    ex.add_observer(observer)
    info = {v.name.decode(): v for v in ex.slave_variables(index[0])}
    for name, value in values.items():
        v = info[name]
        if v.type == CosimVariableType.REAL.value:
            assert ex.real_initial_value(index[0], v.reference, float(value))
        elif v.type == CosimVariableType.INTEGER.value:
            assert ex.integer_initial_value(index[0], v.reference, int(value))
        else:
            assert ex.string_initial_value(index[0], v.reference, str(value))
    ok = ex.simulate_until(target_time=stop_ns)
    out = {"ok": ok, "t_ns": ex.status().current_time}
    if ok:
        out["F"] = observer.last_real_values(index[-1], [info["F"].reference])[0]
    return out

for label, values in cases:
    report.append([label, run(values, 1_000_000)])      # a bad instance beside a valid one
report.append(["valid", run({}, 2_000_000, names=("after",))])
sys.stdout.flush()
print("REPORT " + json.dumps(report), flush=True)
"""


def test_libcosimpy_survives_every_bad_parameter_of_the_fuzzer(fmu, tmp_path):
    cases = bad_cases(fmu)
    spec = tmp_path / "cases.json"
    spec.write_text(json.dumps([[label, values] for label, values, _ in cases]))
    env = dict(os.environ, CONEFMU_CACHE_DIR=str(tmp_path / "cache"))
    proc = subprocess.run([sys.executable, "-c", COSIMPY_CHILD, str(fmu), str(spec)],
                          capture_output=True, text=True, timeout=600, env=env)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    report = json.loads(proc.stdout.split("REPORT ", 1)[1])
    text = proc.stdout + proc.stderr
    # libcosim prints the FMU's log lines in call order: one pair per bad case
    deferred = [ln for ln in text.splitlines() if "[FMI status=error, category=logStatusError] "
                "exit_initialization_mode failed (deferred to do_step" in ln]
    rejected = [ln for ln in text.splitlines() if "[FMI status=error, category=logStatusError] "
                "do_step(t=0.0, dt=0.0001) discarded: initialization failed: " in ln]
    assert len(deferred) == len(rejected) == len(cases), text[-3000:]
    for (label, _, name), (label2, out), line, line2 in zip(cases, report, deferred, rejected,
                                                            strict=False):
        assert label2 == label
        assert out == {"ok": False, "t_ns": 0}, (label, out)
        assert name in line and name in line2, (label, line, line2)
    assert report[-1][0] == "valid" and report[-1][1]["ok"]
    t = np.array([0.002])
    want = model.simulate(model.Cone(), N_MAX, t_eval=t).F[-1]
    assert math.isclose(report[-1][1]["F"], want, rel_tol=1e-9)


FMPY_CHILD = textwrap.dedent(r"""
    import json, sys
    import fmpy
    logs = []
    def logger(_env, _name, status, category, message):
        logs.append([status, category.decode(), message.decode()])
    error = None
    try:
        fmpy.simulate_fmu(sys.argv[1], stop_time=float(sys.argv[3]),
                          output_interval=float(sys.argv[4]), start_values=json.loads(sys.argv[2]),
                          logger=logger, debug_logging=True)
    except Exception as exc:
        error = str(exc)
    print("REPORT " + json.dumps({"error": error, "logs": logs}), flush=True)
""")


def fmpy_child(fmu, values, stop, step, env=None):
    proc = subprocess.run([sys.executable, "-c", FMPY_CHILD, str(fmu), json.dumps(values),
                           str(stop), str(step)], capture_output=True, text=True, timeout=300,
                          env=env)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return json.loads(proc.stdout.split("REPORT ", 1)[1]), proc.stderr


def test_fmpy_still_fails_initialisation_with_the_cause_logged(fmu):
    report, _ = fmpy_child(fmu, {"V": -1.0}, 0.001, 1e-4)
    assert report["error"] == "fmi2ExitInitializationMode failed with status 4 (fatal)."
    errors = [m for s, c, m in report["logs"] if s == 3]
    assert errors[0].startswith("exit_initialization_mode failed: parameter 'V'")


THIN = dict(h=0.5e-3, R=0.128, beta=math.radians(6.0), V=15.0, E=1.2e11, rho_s=2700.0)


def test_wagner_breakdown_is_logged_with_status_warning(fmu):
    t_sc = THIN["R"] * math.sin(THIN["beta"]) / THIN["V"]
    report, _ = fmpy_child(fmu, THIN, 3 * t_sc, t_sc / 100)
    assert report["error"] is None          # fmpy stops at a Discard with fmi2Terminated
    discards = [(s, c, m) for s, c, m in report["logs"] if c == "logStatusDiscard"]
    assert discards and discards[0][0] == 1, report["logs"][-5:]   # 1: fmi2Warning
    assert "WagnerBreakdown" in discards[0][2]


def test_kernel_build_warning_goes_to_the_fmi_logger(tmp_path):
    """An FMU without the shipped kernel (built where no compiler works, or for another
    platform), no working C compiler (cc, gcc and clang on PATH all fail) and an empty
    cache: the Radau kernel's build warning arrives through the FMI logger, not on
    stderr."""
    fmu = build(tmp_path / "dist", n_max=N_MAX, ship_kernel=False)
    fake = tmp_path / "bin"
    fake.mkdir()
    for name in ("cc", "gcc", "clang"):
        (fake / name).write_text("#!/bin/sh\necho 'no compiler here' >&2\nexit 1\n")
        (fake / name).chmod(0o755)
    env = dict(os.environ, PATH=f"{fake}{os.pathsep}{os.environ.get('PATH', '')}",
               CC=str(fake / "cc"), CONEFMU_CACHE_DIR=str(tmp_path / "cache"))
    env.pop("CONEFMU_KERNEL", None)
    report, stderr = fmpy_child(fmu, {}, 0.001, 1e-4, env=env)
    assert report["error"] is None
    warnings = [(c, m) for s, c, m in report["logs"] if s == 1]
    hits = [m for c, m in warnings if "Radau kernel could not be built" in m]
    assert hits, report["logs"]
    assert hits[0].startswith("RuntimeWarning: conefmu: the compiled Radau kernel")
    assert "no compiler here" in hits[0]
    assert "Radau kernel could not be built" not in stderr
