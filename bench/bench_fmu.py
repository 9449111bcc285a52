"""Benchmark of the FMU (issue 4, "Speed") against the goals

    1000 communication steps through fmpy <= 2 x the same direct `model` run (N = 20),
    FMU instantiate + initialise with a warm table cache <= 0.2 s.

Stepping: case 2 at V = 12 m/s, 1000 steps of 3 T_sc / 1000 (impact and penetration stage).
The FMU is driven by fmpy's low-level FMU2Slave: doStep, then getReal of every Real output
and getInteger of `stage` after each step, as a master that records everything does. The
direct run is model.Solver.advance_to at the same 1000 times plus the same outputs (a, adot,
F, stage, w_max over 401 points, b[1..20], w and 4 strains at the 4 gauges), computed with
operators built once, as the slave does. Both are timed with warm tables (instances created
before the clock starts); wall (perf_counter) and CPU (process_time); min of --repeat runs.

Instantiate + initialise: FMU2Slave() (loads the binary) + fmi2Instantiate +
fmi2SetupExperiment + fmi2Enter/ExitInitializationMode,
  (a) for a second instance in this process (modules imported, tables in memory);
  (b) in a fresh Python process that imported only fmpy, with the tables on disk;
  (c) in a fresh process that imported numpy/scipy/model beforehand (what is left once the
      imports are paid), with the tables on disk.

    python bench/bench_fmu.py [--steps 1000] [--repeat 3] [--profile] [--fmu ConeFMU.fmu]

--profile prints cProfile of the FMU stepping loop and -X importtime of the fresh process.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import pstats
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import fmpy  # noqa: E402
import numpy as np  # noqa: E402

import model  # noqa: E402
from model.solver import W_MAX_POINTS  # noqa: E402

GOALS = {"ratio": 2.0, "init": 0.2}
GAUGES = (0.25, 0.5, 0.75, 0.95)
STRAINS = ("xx_inner", "xx_outer", "tt_inner", "tt_outer")
N = 20


def _clock():
    return time.perf_counter(), time.process_time()


def _since(start):
    wall, cpu = _clock()
    return wall - start[0], cpu - start[1]


# ---------------------------------------------------------------------------- stepping
class FmuRun:
    """fmpy FMU2Slave, initialised; `steps(times)` does doStep + read all outputs."""

    def __init__(self, unzip_dir, name="bench"):
        md = fmpy.read_model_description(unzip_dir)
        self.fmu = fmpy.fmi2.FMU2Slave(guid=md.guid, unzipDirectory=unzip_dir,
                                       modelIdentifier=md.coSimulation.modelIdentifier,
                                       instanceName=name)
        self.fmu.instantiate(loggingOn=False)
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        outs = [v for v in md.modelVariables if v.causality == "output"]
        self.vr_real = [v.valueReference for v in outs if v.type == "Real"]
        self.vr_int = [v.valueReference for v in outs if v.type == "Integer"]

    def steps(self, times, read=True):
        fmu, vr_real, vr_int = self.fmu, self.vr_real, self.vr_int
        last = None
        for t0, t1 in zip(times[:-1], times[1:], strict=True):
            fmu.doStep(currentCommunicationPoint=t0, communicationStepSize=t1 - t0)
            if read:
                last = (fmu.getReal(vr_real), fmu.getInteger(vr_int))
        return last

    def free(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


class DirectRun:
    """model.Solver with the FMU's outputs computed by the same precomputed operators."""

    def __init__(self, cone):
        self.solver = model.Solver(cone, n_modes=N)
        gauges = np.array(GAUGES)
        self.w_op = self.solver.deflection_operator(np.linspace(0.0, 1.0, W_MAX_POINTS))
        self.gauge_w = self.solver.deflection_operator(gauges)
        ops = self.solver.strain_operators(gauges)
        self.gauge_ops = np.stack([ops[s] for s in STRAINS])

    def steps(self, times):
        last = None
        for t in times[1:]:
            s = self.solver.advance_to(float(t))
            b = s.b
            last = (s.a, s.adot, s.F, s.stage, float(np.abs(b @ self.w_op).max()),
                    b.tolist(), (b @ self.gauge_w).tolist(),
                    np.einsum("n,snk->ks", b, self.gauge_ops).tolist())
        return last


def bench_stepping(unzip_dir, times, repeat):
    cone = model.Cone()
    res = {"fmu": [], "fmu_no_read": [], "direct": []}
    for _ in range(repeat):
        run = DirectRun(cone)
        start = _clock()
        run.steps(times)
        res["direct"].append(_since(start))
        for key, read in (("fmu", True), ("fmu_no_read", False)):
            run = FmuRun(unzip_dir)
            start = _clock()
            run.steps(times, read=read)
            res[key].append(_since(start))
            run.free()
    return res


def bench_simulate_fmu(unzip_dir, times):
    dt = times[1] - times[0]
    start = _clock()
    fmpy.simulate_fmu(unzip_dir, stop_time=times[-1], output_interval=dt)
    return _since(start)


def bench_get_real(unzip_dir, n=2000):
    """Cost of one getReal of all Real outputs, and of a getReal of one variable."""
    run = FmuRun(unzip_dir, name="getreal")
    run.steps(np.array([0.0, 1e-4]))
    start = _clock()
    for _ in range(n):
        run.fmu.getReal(run.vr_real)
    all_vars = _since(start)[0] / n
    one = run.vr_real[:1]
    start = _clock()
    for _ in range(n):
        run.fmu.getReal(one)
    single = _since(start)[0] / n
    run.free()
    return all_vars, single, len(run.vr_real)


def profile_fmu_steps(unzip_dir, times, lines=25):
    run = FmuRun(unzip_dir, name="profile")
    prof = cProfile.Profile()
    prof.enable()
    run.steps(times)
    prof.disable()
    run.free()
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("cumulative").print_stats(lines)
    return buf.getvalue()


# ------------------------------------------------------------------- instantiate + init
def time_instantiate(unzip_dir, name):
    """Seconds of FMU2Slave() + instantiate, setupExperiment, enter/exit initialisation."""
    md = fmpy.read_model_description(unzip_dir)
    t = [time.perf_counter()]
    fmu = fmpy.fmi2.FMU2Slave(guid=md.guid, unzipDirectory=unzip_dir,
                              modelIdentifier=md.coSimulation.modelIdentifier,
                              instanceName=name)
    fmu.instantiate(loggingOn=False)
    t.append(time.perf_counter())
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    t.append(time.perf_counter())
    fmu.exitInitializationMode()
    t.append(time.perf_counter())
    fmu.terminate()
    fmu.freeInstance()
    return {"instantiate": t[1] - t[0], "setup+enter": t[2] - t[1], "exit": t[3] - t[2],
            "total": t[3] - t[0]}


_CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
import fmpy
from fmpy.fmi2 import FMU2Slave
t1 = time.perf_counter()
unzip_dir, preimport = sys.argv[1], sys.argv[2] == "1"
if preimport:    # what a host that already uses numpy/scipy (or the library) has loaded
    sys.path.insert(0, unzip_dir + "/resources")
    import model, conefmu.slave, pythonfmu
t2 = time.perf_counter()
md = fmpy.read_model_description(unzip_dir)
t = [time.perf_counter()]
fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip_dir,
                modelIdentifier=md.coSimulation.modelIdentifier, instanceName="fresh")
fmu.instantiate(loggingOn=False)
t.append(time.perf_counter())
fmu.setupExperiment(startTime=0.0)
fmu.enterInitializationMode()
t.append(time.perf_counter())
fmu.exitInitializationMode()
t.append(time.perf_counter())
fmu.terminate()
fmu.freeInstance()
print(json.dumps({"instantiate": t[1] - t[0], "setup+enter": t[2] - t[1], "exit": t[3] - t[2],
                  "total": t[3] - t[0], "imports": t1 - t0, "preimports": t2 - t1}))
"""


def fresh_process_instantiate(unzip_dir, preimport=False, importtime=False):
    """time_instantiate in a new Python process that imported only fmpy (and, with
    `preimport`, the FMU's own packages); returns (timings, stderr)."""
    cmd = [sys.executable] + (["-X", "importtime"] if importtime else []) + [
        "-c", _CHILD, unzip_dir, "1" if preimport else "0"]
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)          # the FMU runs on the packages it ships
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tempfile.gettempdir())
    if proc.returncode != 0:
        raise RuntimeError(f"child failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    line = [s for s in proc.stdout.splitlines() if s.startswith("{")][-1]
    return json.loads(line), proc.stderr


def top_imports(stderr, names=("scipy", "model", "conefmu", "pythonfmu", "ConeFMU_n20"), k=12):
    """Largest cumulative import times from -X importtime for top-level packages."""
    rows = []
    for line in stderr.splitlines():
        if not line.startswith("import time:") or "|" not in line:
            continue
        parts = [p.strip() for p in line[len("import time:"):].split("|")]
        try:
            cum = int(parts[1])
        except ValueError:
            continue
        name = parts[2]
        depth = (len(name) - len(name.lstrip())) // 2
        name = name.strip()
        if name.split(".")[0] in names and depth <= 2:
            rows.append((cum / 1e6, depth, name))
    rows.sort(reverse=True)
    return rows[:k]


# ---------------------------------------------------------------------------------- main
def _fmt(seconds):
    return f"{seconds * 1e3:8.1f} ms" if seconds < 1 else f"{seconds:8.3f} s "


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--repeat", type=int, default=3, help="repetitions (min taken)")
    parser.add_argument("--profile", action="store_true")
    parser.add_argument("--fmu", help="an existing ConeFMU.fmu (N_max = 20); default: build one")
    args = parser.parse_args(argv)

    cone = model.Cone()
    times = np.arange(args.steps + 1) * (3 * cone.T_sc / args.steps)
    print(f"conefmu {model.__version__}, Python {sys.version.split()[0]}, fmpy "
          f"{fmpy.__version__}, {os.cpu_count()} CPUs; min of {args.repeat} runs "
          f"(median in brackets)")
    with tempfile.TemporaryDirectory(prefix="conefmu-bench-") as tmp:
        if args.fmu:
            fmu_path = Path(args.fmu)
        else:
            from conefmu.build import build
            start = _clock()
            fmu_path = build(tmp, n_max=N)
            print(f"built {fmu_path.name} (N_max = {N}) in {_since(start)[0]:.2f} s")
        unzip_dir = fmpy.extract(str(fmu_path), unzipdir=str(Path(tmp) / "x"))

        # warm everything: tables on disk and in memory, modules imported
        first = time_instantiate(unzip_dir, "first")
        res = bench_stepping(unzip_dir, times, args.repeat)
        sim = bench_simulate_fmu(unzip_dir, times)
        get_all, get_one, n_real = bench_get_real(unzip_dir)
        second = [time_instantiate(unzip_dir, f"second{i}") for i in range(max(args.repeat, 3))]
        fresh = [fresh_process_instantiate(unzip_dir)[0] for _ in range(args.repeat)]
        fresh_pre = [fresh_process_instantiate(unzip_dir, preimport=True)[0]
                     for _ in range(args.repeat)]
        prof = profile_fmu_steps(unzip_dir, times) if args.profile else None
        imports = fresh_process_instantiate(unzip_dir, importtime=True)[1] if args.profile else None

    def best(key, i):
        return min(r[i] for r in res[key])

    def med(key, i):
        return statistics.median(r[i] for r in res[key])

    print(f"\nStepping: {args.steps} communication steps of {times[1] * 1e6:.3f} us "
          f"(3 T_sc, case 2, V = 12 m/s, N = {N})")
    print(f"  {'':34}{'wall':>11}{'cpu':>12}")
    for key, label in (("direct", "direct model (advance_to + outputs)"),
                       ("fmu", "FMU via fmpy (doStep + all outputs)"),
                       ("fmu_no_read", "FMU via fmpy (doStep only)")):
        print(f"  {label:<34}{_fmt(best(key, 0))}{_fmt(best(key, 1))}   "
              f"[{_fmt(med(key, 0)).strip()}]")
    print(f"  {'fmpy.simulate_fmu (recorder)':<34}{_fmt(sim[0])}{_fmt(sim[1])}")
    ratio_wall = best("fmu", 0) / best("direct", 0)
    ratio_cpu = best("fmu", 1) / best("direct", 1)
    per_step = (best("fmu", 0) - best("direct", 0)) / args.steps
    ok_ratio = ratio_wall <= GOALS["ratio"]
    print(f"  ratio FMU / direct: wall {ratio_wall:.3f}, cpu {ratio_cpu:.3f}   goal <= "
          f"{GOALS['ratio']:.0f}   {'ok' if ok_ratio else 'SLOWER THAN GOAL'}")
    print(f"  FMU overhead per step {per_step * 1e6:.0f} us; getReal of all {n_real} Real "
          f"outputs {get_all * 1e6:.0f} us, of one {get_one * 1e6:.0f} us")

    print("\nInstantiate + initialise (FMU2Slave + instantiate + setup + enter/exit init)")

    def show(label, runs, goal=True):
        total = min(r["total"] for r in runs)
        parts = ", ".join(f"{k} {_fmt(min(r[k] for r in runs)).strip()}"
                          for k in ("instantiate", "setup+enter", "exit"))
        verdict = ("ok" if total <= GOALS["init"] else "SLOWER THAN GOAL") if goal else ""
        print(f"  {label:<52}{_fmt(total)}  ({parts})  {verdict}")
        return total <= GOALS["init"]

    show("first instance in this process (tables on disk)", [first], goal=False)
    ok_second = show("second instance, same process", second)
    ok_fresh = show("fresh process, warm disk cache (imports fmpy only)", fresh)
    show("fresh process, the FMU's packages imported first", fresh_pre, goal=False)
    if fresh and "imports" in fresh[0]:
        print(f"  (fresh process: import fmpy took {_fmt(min(r['imports'] for r in fresh)).strip()}"
              f", excluded; goal {GOALS['init'] * 1e3:.0f} ms)")
    if prof:
        print("\ncProfile of the FMU stepping loop:\n" + prof)
    if imports:
        print("Largest imports done by the FMU in a fresh process (-X importtime, cumulative):")
        for cum, depth, name in top_imports(imports):
            print(f"  {'  ' * depth}{name:<40}{_fmt(cum)}")
    return 0 if (ok_ratio and ok_second and ok_fresh) else 1


if __name__ == "__main__":
    sys.exit(main())
