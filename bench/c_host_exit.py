"""Exit crash of ConeFMU in hosts without Python, with and without conefmu.fmi's exit hook.

Builds the FMU and the two C hosts of tests/support/csrc (a minimal FMI host like fmusim, and a
program linking libcosimc from the libcosimpy wheel, as cosim-cli does), then counts exit
codes (-11 SIGSEGV, -6 SIGABRT) over many runs: the minimal host with a cold table cache (a new
empty CONEFMU_CACHE_DIR per run) and a warm one, and the libcosimc host with 4 instances.

    python bench/c_host_exit.py [--runs 20] [--stop 0.02] [--without] [--fmu ConeFMU.fmu]
"""

import argparse
import json
import sys
import tempfile
import time
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests")]

from support import c_hosts as harness  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--stop", type=float, default=0.02, help="stop time [s]")
    parser.add_argument("--step", type=float, default=1e-4, help="communication step [s]")
    parser.add_argument("--without", action="store_true",
                        help="also run with CONEFMU_NO_EXIT_WORKAROUND=1")
    parser.add_argument("--fmu", help="an existing ConeFMU.fmu (default: build one)")
    parser.add_argument("--jobs", type=int, default=1)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="conefmu-c-hosts-") as tmp:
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
        settings = [("with exit hook", env)]
        if args.without:
            settings.append(("without (CONEFMU_NO_EXIT_WORKAROUND=1)",
                             dict(env, CONEFMU_NO_EXIT_WORKAROUND="1")))
        report = {}
        for label, e in settings:
            cases = [
                ("minimal host, cold cache", exe["fmi_host"], unzipped, True, []),
                ("minimal host, warm cache", exe["fmi_host"], unzipped, False, []),
                ("libcosimc host, 4 instances, cold", exe["cosim_host"], fmu, True, ["-n", 4]),
            ]
            for name, host, target, cold, extra in cases:
                work = tmp / f"work-{len(report)}"
                work.mkdir()
                t0 = time.perf_counter()
                runs = harness.run_many(host, [target, args.stop, args.step, "--quiet", *extra]
                                        if host == exe["fmi_host"] else
                                        [target, args.stop, args.step, *extra],
                                        args.runs, cold, work, env=e, jobs=args.jobs)
                key = f"{label}: {name}"
                F = sorted({o.get("F") for r in runs for o in r.outputs.values()})
                report[key] = {"exit codes": harness.summary(runs),
                               "abnormal": sum(r.abnormal for r in runs),
                               "seconds per run": round((time.perf_counter() - t0) / len(runs), 2),
                               "distinct F at stop": F}
                print(key, json.dumps(report[key]), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
