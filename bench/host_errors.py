"""What a user sees in each host when ConeFMU gets a bad parameter or breaks down.

Runs the FMU with each bad parameter (V = -1, V = NaN, N = 50, beta = 40 deg, an unknown
fidelity) and with a shell that breaks the Wagner condition, next to a valid second
instance where the host allows it, in four hosts, each at its default log level:

* fmpy.simulate_fmu (debug_logging=False, its default; and =True);
* libcosimpy (libcosim from Python; its default: no log level set);
* tests/support/csrc/cosim_host.c (libcosimc from C, console log at warning like cosim-cli);
* tests/support/csrc/fmi_host.c (a minimal C host; it prints every log message).

For each: the exit status (negative: killed by that signal) and the lines a user sees that
mention the cause or the failure.  Prints a JSON report.

    python bench/host_errors.py [--fmu ConeFMU.fmu] [--cases V=-1,N=50]
"""

import argparse
import json
import math
import subprocess
import sys
import tempfile
import textwrap
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests")]

from support import c_hosts as harness  # noqa: E402

THIN = {"h": 0.5e-3, "R": 0.128, "beta": math.radians(6.0), "V": 15.0, "E": 1.2e11,
        "rho_s": 2700.0}
CASES = {
    "V=-1": {"V": -1.0},
    "V=nan": {"V": float("nan")},
    "N=50": {"N": 50},
    "beta=40deg": {"beta": 0.698},
    "fidelity=unknown": {"fidelity": "unknown"},
    "wagner-breakdown": THIN,
}
STOP, STEP = 0.005, 1e-4
THIN_STOP = 3 * THIN["R"] * math.sin(THIN["beta"]) / THIN["V"]

FMPY_CHILD = textwrap.dedent("""
    import json, sys, fmpy
    values = json.loads(sys.argv[2])
    try:
        r = fmpy.simulate_fmu(sys.argv[1], stop_time=float(sys.argv[3]),
                              output_interval=float(sys.argv[4]), start_values=values,
                              debug_logging=sys.argv[5] == "1")
        print("RESULT rows", len(r), "t_end", r["time"][-1], "F_end", r["F"][-1])
    except Exception as exc:
        print("EXCEPTION", type(exc).__name__ + ":", exc)
""")

COSIMPY_CHILD = textwrap.dedent("""
    import json, math, sys
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave
    from libcosimpy.CosimEnums import CosimVariableType
    fmu, values = sys.argv[1], json.loads(sys.argv[2])
    stop, step = float(sys.argv[3]), float(sys.argv[4])
    ex = CosimExecution.from_step_size(step_size=round(step * 1e9))
    bad = ex.add_local_slave(CosimLocalSlave(fmu_path=fmu, instance_name="bad"))
    good = ex.add_local_slave(CosimLocalSlave(fmu_path=fmu, instance_name="good"))
    obs = CosimObserver.create_last_value(); ex.add_observer(obs)
    info = {v.name.decode(): v for v in ex.slave_variables(bad)}
    for name, value in values.items():
        v = info[name]
        if v.type == CosimVariableType.REAL.value:
            ex.real_initial_value(bad, v.reference, float(value))
        elif v.type == CosimVariableType.INTEGER.value:
            ex.integer_initial_value(bad, v.reference, int(value))
        else:
            ex.string_initial_value(bad, v.reference, str(value))
    ok = ex.simulate_until(target_time=round(stop * 1e9))
    from libcosimpy._internal import get_last_error_message
    print("RESULT ok", ok, "t", ex.status().current_time / 1e9,
          "error", repr(get_last_error_message()) if not ok else "")
""")


def interesting(text):
    keep = []
    for line in text.splitlines():
        low = line.lower()
        if line.startswith(("RESULT", "EXCEPTION", "FAIL", "STOPPED", "DONE", "EXIT")) or any(
                w in low for w in ("error", "fatal", "discard", "warning", "parameter",
                                   "wagner", "terminate", "abort", "step not complete")):
            if not line.startswith("OUT "):
                keep.append(line[:400])
    return keep


def main():
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--fmu")
    parser.add_argument("--cases", help="comma-separated subset of " + ",".join(CASES))
    args = parser.parse_args()
    cases = args.cases.split(",") if args.cases else list(CASES)
    report = {}
    with tempfile.TemporaryDirectory(prefix="conefmu-host-errors-") as tmp:
        tmp = Path(tmp)
        if args.fmu:
            fmu = Path(args.fmu).resolve()
        else:
            from conefmu.build import build
            fmu = build(tmp / "dist")
        unzipped = tmp / "fmu"
        with zipfile.ZipFile(fmu) as z:
            z.extractall(unzipped)
        exe = {name: harness.build(name, tmp) for name in ("fmi_host", "cosim_host")}
        env = harness.host_env.apply()
        cache = tmp / "cache"
        cache.mkdir()
        penv = dict(env, CONEFMU_CACHE_DIR=str(cache))
        penv.pop("LD_PRELOAD")
        for case in cases:
            values = CASES[case]
            stop = THIN_STOP if case == "wagner-breakdown" else STOP
            step = stop / 100 if case == "wagner-breakdown" else STEP
            row = {}
            for label, debug in (("fmpy", "0"), ("fmpy debug_logging", "1")):
                p = subprocess.run([sys.executable, "-c", FMPY_CHILD, str(fmu),
                                    json.dumps(values), str(stop), str(step), debug],
                                   capture_output=True, text=True, env=penv, timeout=300)
                row[label] = {"rc": p.returncode, "seen": interesting(p.stdout + p.stderr)}
            p = subprocess.run([sys.executable, "-c", COSIMPY_CHILD, str(fmu), json.dumps(values),
                                str(stop), str(step)], capture_output=True, text=True, env=penv,
                               timeout=300)
            row["libcosimpy (2 instances)"] = {"rc": p.returncode,
                                               "seen": interesting(p.stdout + p.stderr)}
            overrides = [f"0:{k}={v}" for k, v in values.items()]
            r = harness.run_host(exe["cosim_host"], [fmu, stop, step, "-n", 2, *overrides],
                                 cache, env)
            row["libcosimc C host (2 instances)"] = {"rc": r.returncode,
                                                     "seen": interesting(r.stdout + r.stderr)}
            r = harness.run_host(exe["fmi_host"], [unzipped, stop, step, "-n", 2, "--quiet",
                                                   *overrides], cache, env)
            row["minimal C host (2 instances)"] = {"rc": r.returncode,
                                                   "seen": interesting(r.stdout + r.stderr)}
            report[case] = row
            print(json.dumps({case: row}, indent=1), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
