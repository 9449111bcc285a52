"""Where a ConeFMU communication step goes in libcosim (or fmpy): the split of issue 16.

One ConeFMU instance (the defaults: case 2 at V = 12 m/s, N = 20), --steps steps of
--step-us (default 200 of 0.1 ms: impact and penetration stage) with a last-value observer,
run --rounds times in this process. The FMU runs in this interpreter (libcosimpy and fmpy
load it here), so its own modules can be wrapped: CPU time (time.thread_time, on the thread
that makes the call) is summed per bucket, exclusive:

    C kernel             the calls into the compiled kernel (radau_kernel.c: stage tables,
                         factorisations, Newton iterations, end points, output states), out
                         of the buckets below: the arithmetic no Python work could save
    Radau steps          model.Solver._take_step (the stepper and checks, in Python)
    output states        model.Solver._impact_states (the root of (3.20) at the output
                         time and the kinematics there: one kernel call, or numpy)
    rest of states       model.Solver._states (advance_to's body) minus the two above
                         (the penetration stage, loads, SI units, the Snapshot)
    outputs              ConeFMUBase._publish (w_max, b, gauges, body into the slots)
    rest of doStep       FmiSlave.do_step minus the above (plumbing and checks)
    getters              FmiSlave.get_real / get_integer / get_boolean / get_string
    outside Python       CPU of the threads that called the FMU, minus the Python above:
                         pythonfmu's C++ side (GIL, thread states, argument lists), and
                         libcosim's own work on that thread
    host thread          CPU of the thread that called execution.step / the fmpy loop,
                         when it is not the FMU's thread (libcosim's coordinator)
    other threads        every other thread of the process (OpenBLAS's, ...)

Per-thread CPU is read from /proc/self/task/*/schedstat (ns resolution; Linux); its second
field, the time spent runnable but waiting for a CPU, is shown as "waiting" (load from
other processes: wall time minus CPU time on a shared machine).

    python bench/fmu_step_split.py [--fmu ConeFMU.fmu] [--host libcosim|fmpy] [--rounds 10]
        [--kind cone|mass|bare] [--plumbing TREE]

--kind mass / bare: the trivial FMUs of bench/bench_fmu_step.py instead (the falling mass on
conefmu's plumbing from --plumbing, or on bare pythonfmu): their floor, split the same way
(their step is in "rest of doStep", or "doStep" for bare).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def schedstat() -> dict:
    out = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/schedstat") as f:
                run, wait, _ = f.read().split()
            out[int(tid)] = (int(run), int(wait))
        except (OSError, ValueError):
            pass
    return out


class Buckets:
    def __init__(self):
        self.t = collections.defaultdict(float)
        self.tids = set()
        self.local = threading.local()

    def wrap(self, cls, name, bucket, parent=None):
        """Time cls.name into bucket; its time is taken out of the enclosing bucket."""
        orig = getattr(cls, name)
        buckets = self

        def wrapper(*args, **kwargs):
            stack = buckets.local.__dict__.setdefault("stack", [])
            stack.append(0.0)
            t0 = time.thread_time()
            try:
                return orig(*args, **kwargs)
            finally:
                spent = time.thread_time() - t0
                inner = stack.pop()
                buckets.t[bucket] += spent - inner
                if stack:
                    stack[-1] += spent
                buckets.tids.add(threading.get_native_id())
        wrapper.__wrapped__ = orig
        setattr(cls, name, wrapper)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fmu", help="ConeFMU.fmu (N_max = 20); default: build one from this tree")
    parser.add_argument("--host", default="libcosim", choices=("libcosim", "fmpy"))
    parser.add_argument("--no-kernel-bucket", action="store_true",
                        help="leave the C calls unwrapped (their ~1 us of timing each stays out "
                             "of an A/B comparison)")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--step-us", type=float, default=100.0)
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--no-observer", action="store_true")
    parser.add_argument("--kind", default="cone", choices=("cone", "mass", "bare"))
    parser.add_argument("--plumbing", default=str(ROOT))
    args = parser.parse_args(argv)
    sys.path.insert(0, str(ROOT / "bench"))
    import bench_fmu_step as bench
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    log_output_level(CosimLogLevel.ERROR)

    with tempfile.TemporaryDirectory(prefix="conefmu-split-") as tmp:
        fmu = Path(args.fmu) if args.fmu else None
        if args.kind != "cone":
            fmu = bench.build_mass_fmus(Path(tmp) / "mass", Path(args.plumbing))[args.kind]
        elif fmu is None:
            # in a child: this process must import the FMU's own copy of conefmu, not ours
            import subprocess
            code = ("import sys; sys.path.insert(0, sys.argv[1]); from conefmu.build import "
                    "build; print(build(sys.argv[2], n_max=20))")
            done = subprocess.run([sys.executable, "-c", code, str(ROOT), str(Path(tmp) / "cone")],
                                  capture_output=True, text=True, check=True)
            fmu = Path(done.stdout.splitlines()[-1])
        import fmpy
        unzip = fmpy.extract(str(fmu), unzipdir=str(Path(tmp) / "x"))
        step_ns = round(args.step_us * 1e3)
        observer = not args.no_observer

        def one_run(measure=None):
            """One run; `measure` (before, after) is called around the timed steps, while
            libcosim's worker threads are still alive."""
            if args.host == "libcosim":
                from libcosimpy.CosimExecution import CosimExecution
                from libcosimpy.CosimObserver import CosimObserver
                from libcosimpy.CosimSlave import CosimLocalSlave
                ex = CosimExecution.from_step_size(step_ns)
                ex.add_local_slave(CosimLocalSlave(fmu_path=str(fmu), instance_name="cone"))
                if observer:
                    obs = CosimObserver.create_last_value()
                    ex.add_observer(obs)
                assert ex.step(10)
                measure and measure[0]()
                assert ex.step(args.steps)
                measure and measure[1]()
                del ex
            else:
                run = bench.FmpyInstances(unzip, 1)
                fmu_, vr_real, vr_int = run.fmus[0], run.vr_real, run.vr_int
                h = step_ns / 1e9
                for k in range(10 + args.steps):
                    if k == 10 and measure:
                        measure[0]()
                    fmu_.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
                    fmu_.getReal(vr_real)
                    fmu_.getInteger(vr_int)
                measure and measure[1]()
                run.free()

        one_run()                       # loads the FMU's packages into this interpreter
        b = Buckets()
        if args.kind == "bare":
            import pythonfmu
            cls = sys.modules["BareFallingMass"].BareFallingMass
            b.wrap(cls, "do_step", "doStep")
            for name in ("get_real", "get_integer", "get_boolean", "get_string"):
                b.wrap(pythonfmu.Fmi2Slave, name, "getters")
        else:
            import conefmu.fmi as F     # the FMU's own copies (resources/ first on sys.path)
            if "resources" not in Path(F.__file__).parts:
                raise SystemExit(f"conefmu was imported from {F.__file__}, not from the FMU")
            for name in ("get_real", "get_integer", "get_boolean", "get_string"):
                b.wrap(F.FmiSlave, name, "getters")
            b.wrap(F.FmiSlave, "do_step", "rest of doStep")
        if args.kind == "cone":
            import conefmu.slaves.cone as S
            import model.solver as M
            b.wrap(S.ConeFMUBase, "_publish", "outputs")
            b.wrap(M.Solver, "_take_step", "Radau steps")
            b.wrap(M.Solver, "_states", "rest of states")
            b.wrap(M.Solver, "_impact_states", "output states")
            import model.integrate.kernel as K
            cdll = None if args.no_kernel_bucket else K._state.get("lib")   # None: numpy
            # (an FMU built before C_FUNCTIONS existed: no such bucket, its C in the others)
            for name in ([] if cdll is None else getattr(K, "C_FUNCTIONS", ())):
                b.wrap(cdll, name, "C kernel")
        one_run()
        b.t.clear()
        b.tids.clear()
        cpu = collections.defaultdict(int)
        wait = collections.defaultdict(int)
        host_tid = threading.get_native_id()
        wall = 0.0
        marks = {}

        def start():
            b.t.clear()
            marks["before"], marks["w0"] = schedstat(), time.perf_counter()

        def stop():
            nonlocal wall
            wall += time.perf_counter() - marks["w0"]
            after = schedstat()
            for tid, (run, wt) in after.items():
                r0, w0_ = marks["before"].get(tid, (0, 0))
                cpu[tid] += run - r0
                wait[tid] += wt - w0_
            for k, v in b.t.items():
                totals[k] += v

        totals = collections.defaultdict(float)
        for _ in range(args.rounds):
            one_run((start, stop))
        b.t = totals
        n = args.rounds * args.steps
        python = sum(b.t.values())
        fmu_threads = b.tids
        fmu_cpu = sum(cpu[t] for t in fmu_threads) * 1e-9
        names = {"cone": ("C kernel", "Radau steps", "output states", "rest of states",
                          "outputs", "rest of doStep", "getters"),
                 "mass": ("rest of doStep", "getters"), "bare": ("doStep", "getters")}
        rows = [(k, b.t[k]) for k in names[args.kind]]
        rows.append(("outside Python", fmu_cpu - python))
        if host_tid not in fmu_threads:
            rows.append(("host thread", cpu[host_tid] * 1e-9))
        others = sum(v for t, v in cpu.items() if t not in fmu_threads and t != host_tid) * 1e-9
        rows.append(("other threads", others))
        total = sum(v for _, v in rows)
        keep = os.environ.get("CONEFMU_KEEP_THREAD_STATE", "default")
        print(f"{args.kind} FMU in {args.host} (CONEFMU_KEEP_THREAD_STATE={keep}), "
              f"{args.steps} steps of {args.step_us:g} us, "
              f"{args.rounds} rounds, observer: {'last-value' if observer else 'none'}; "
              f"FMU calls on {len(fmu_threads)} thread(s)"
              f"{' (the host thread)' if fmu_threads == {host_tid} else ''}")
        print(f"  {'bucket':<20}{'us/step (CPU)':>14}{'share':>8}")
        for k, v in rows:
            print(f"  {k:<20}{v / n * 1e6:14.1f}{v / total:8.1%}")
        print(f"  {'total CPU':<20}{total / n * 1e6:14.1f}")
        print(f"  {'wall':<20}{wall / n * 1e6:14.1f}   (waiting for a CPU: "
              f"{sum(wait.values()) * 1e-9 / n * 1e6:.1f} us/step over all threads)")
        print("SPLIT " + json.dumps({"host": args.host, "kind": args.kind, "keep": keep,
                                     "fmu": str(fmu), "us_per_step": {
            k: v / n * 1e6 for k, v in rows}, "total_cpu_us": total / n * 1e6,
            "wall_us": wall / n * 1e6}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
