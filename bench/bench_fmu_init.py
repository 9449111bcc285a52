"""Cold initialisation of ConeFMU on a fresh table cache, with and without the kernel shipped.

    python bench/bench_fmu_init.py [--runs 3]

Builds the FMU twice (conefmu.build: with radau13's compiled kernel in its model/, and with
ship_kernel=False) and runs each in fresh processes, each on an empty CONEFMU_CACHE_DIR:
import of fmpy, instantiate, fmi2ExitInitializationMode (the table build, and the kernel's
compilation where it is not shipped) and the first doStep, with the `kernel:` line the FMU
logs. Also the same with a warm cache (tables on disk). Prints the medians and one
`SUMMARY {json}` line with the ratios "not shipped / shipped" in the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CHILD = r"""
import json, sys, time
sys.path.insert(0, sys.argv[2])
t0 = time.perf_counter()
from support.hosts import open_slave
slave = open_slave(sys.argv[1])
t1 = time.perf_counter()
slave.fmu.setupExperiment(startTime=0.0)
slave.fmu.enterInitializationMode()
t2 = time.perf_counter()
slave.fmu.exitInitializationMode()
t3 = time.perf_counter()
slave.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-4)
t4 = time.perf_counter()
kernel = [r.message for r in slave.logs if r.message.startswith("kernel:")]
print(json.dumps({"instantiate": t1 - t0, "exit_init": t3 - t2, "first_step": t4 - t3,
                  "kernel": kernel}))
"""


def run_once(fmu: Path, cache: str) -> dict:
    env = {**os.environ, "CONEFMU_CACHE_DIR": cache}
    proc = subprocess.run([sys.executable, "-c", CHILD, str(fmu), str(ROOT / "tests")],
                          capture_output=True, text=True, env=env, timeout=600)
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr[-2000:])
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args(argv)
    from conefmu.build import build
    out = {}
    with tempfile.TemporaryDirectory(prefix="conefmu_init_") as tmp:
        fmus = {"shipped": build(Path(tmp) / "with", 20),
                "not shipped": build(Path(tmp) / "without", 20, ship_kernel=False)}
        for label, fmu in fmus.items():
            cold = [run_once(fmu, tempfile.mkdtemp(dir=tmp)) for _ in range(args.runs)]
            warm_cache = tempfile.mkdtemp(dir=tmp)
            run_once(fmu, warm_cache)
            warm = [run_once(fmu, warm_cache) for _ in range(args.runs)]
            out[label] = {k: statistics.median(r[k] for r in cold)
                          for k in ("instantiate", "exit_init", "first_step")}
            out[label]["exit_init_warm"] = statistics.median(r["exit_init"] for r in warm)
            out[label]["kernel"] = cold[0]["kernel"][0].split(" (")[0] if cold[0]["kernel"] else ""
            print(f"{label:12s} cold cache: instantiate {out[label]['instantiate']:.3f} s, "
                  f"exitInitializationMode {out[label]['exit_init']:.3f} s, first doStep "
                  f"{out[label]['first_step']:.4f} s; warm cache: exitInitializationMode "
                  f"{out[label]['exit_init_warm']:.3f} s; {out[label]['kernel']}")
    summary = {"exit_init_cold_shipped_s": round(out["shipped"]["exit_init"], 3),
               "exit_init_cold_not_shipped_s": round(out["not shipped"]["exit_init"], 3),
               "cold_ratio_not_shipped_over_shipped":
                   round(out["not shipped"]["exit_init"] / out["shipped"]["exit_init"], 2),
               "exit_init_warm_shipped_s": round(out["shipped"]["exit_init_warm"], 3),
               "runs": args.runs}
    print("SUMMARY " + json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
