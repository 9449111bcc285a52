"""Exit-time abort of pythonfmu 0.7.0 hosts, with and without conefmu.fmi's workaround.

Builds the toy FMU (tests/toy_slave.py), then runs N host processes per setting that
make the FMU fail initialization via fmpy.simulate_fmu and exit without freeing it,
and counts exit codes (-6 = SIGABRT, -11 = SIGSEGV).  Optionally (--valgrind) runs one
host per setting under valgrind and reports the invalid accesses at exit.

    python bench/fmi_exit_crash.py --runs 200 [--jobs 3] [--valgrind]
"""

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests")]

from conefmu import fmi  # noqa: E402
from support import hosts as fmi_testing  # noqa: E402


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", type=int, default=200)
    parser.add_argument("--jobs", type=int, default=0)
    parser.add_argument("--valgrind", action="store_true")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory(prefix="conefmu_bench_") as tmp:
        pkg = Path(tmp, "stage", "conefmu")
        pkg.mkdir(parents=True)
        shutil.copy(REPO / "conefmu" / "fmi.py", pkg)
        fmu = fmi.build_fmu(REPO / "tests" / "toy_slave.py", tmp, packages=[pkg])
        report = {"runs": args.runs}
        for workaround in (True, False):
            key = "with_workaround" if workaround else "without_workaround"
            t0 = time.perf_counter()
            codes, results = fmi_testing.exit_stress(
                fmu, {"mass": -1.0}, runs=args.runs, jobs=args.jobs, workaround=workaround
            )
            report[key] = {
                "exit_codes": {str(k): v for k, v in sorted(codes.items())},
                "seconds": round(time.perf_counter() - t0, 1),
                "first_failure_stderr": next((r["stderr"] for r in results if r["rc"]), None),
            }
            print(key, report[key]["exit_codes"], f"{report[key]['seconds']} s", flush=True)
        if args.valgrind:
            for workaround in (True, False):
                hits, _ = fmi_testing.valgrind_exit_errors(
                    fmu, {"mass": -1.0}, workaround=workaround
                )
                key = "valgrind_with_workaround" if workaround else "valgrind_without_workaround"
                report[key] = [h.splitlines()[0] + " | " + h.splitlines()[1].strip() for h in hits]
                print(key, report[key], flush=True)
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
