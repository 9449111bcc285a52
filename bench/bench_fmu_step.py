"""Per-step cost of the FMU against a trivial pythonfmu FMU, in libcosim and fmpy (issue 16).

Goal (issue 16, Build 5): one ConeFMU instance (N = 20, 0.1 ms communication steps, a
last-value observer) costs at most 2x the step of a trivial pythonfmu FMU in the same
libcosim run, and the same in fmpy; beyond that a real-time factor >= 1.

Everything runs in this one process, and every figure that is compared is a ratio to a
baseline measured in the same process a moment before or after: the machine is small and
shared, so absolute timings vary by tens of per cent from run to run.

The FMUs:
  cone   ConeFMU (N_max = N = 20, the defaults: case 2 at V = 12 m/s), built with
         conefmu.build (or --fmu);
  mass   a falling mass (one input "force", three outputs z, v, acc) built with the same
         plumbing, conefmu.fmi.FmiSlave + conefmu.fmi.build_fmu: the trivial FMU of the goal;
  bare   the same falling mass on pythonfmu's Fmi2Slave alone (no conefmu plumbing): what
         pythonfmu itself costs, for the split.

A Python host imports each module name once: all FMUs loaded into one process run on the
first copy of `conefmu` imported there. This script never imports conefmu itself (the mass
FMUs and a default ConeFMU are built in child processes) and loads the ConeFMU first, so the
mass runs on the ConeFMU's own plumbing -- the same code on both sides of the ratio; the
path of that copy is printed. To measure another version, pass its FMU with --fmu (and
--plumbing its source tree, which the mass FMU ships for hosts where it loads first).

Hosts:
  libcosim  libcosimpy CosimExecution.from_step_size(step), K instances of one FMU, a
            last-value observer (it reads every variable of every instance after every
            step; --no-observer drops it), execution.step(n) timed after a warm-up;
  fmpy      fmpy's FMU2Slave, K instances, each step doStep then getReal of all Real outputs
            and getInteger of the Integer ones (what a recording master does).

For K = 1, 2, 4 it prints the wall time per communication step (of all K instances), the
real-time factor (simulated time / wall time), and the ratio cone / mass; the median over
--repeat rounds, each round running cone, mass and bare back to back. The last line is
`SUMMARY {json}`.

    python bench/bench_fmu_step.py [--fmu ConeFMU.fmu] [--sim-ms 20] [--step-us 100]
        [--instances 1,2,4] [--repeat 5] [--hosts libcosim,fmpy] [--no-observer]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

GOAL_RATIO = 2.0

# pythonfmu 0.7.0 re-executes the slave script on every fmi2Instantiate and drops a
# reference to its namespace each time (NTNU-IHB/PythonFMU#228, see conefmu/build.py): the
# same two guards as the ConeFMU script.
_MASS_SCRIPT = '''"""A falling mass: the trivial FMU of bench/bench_fmu_step.py ({base})."""
import ctypes

ctypes.pythonapi.Py_IncRef(ctypes.py_object(globals()))

if "{cls}" in globals():
    {cls} = globals()["{cls}"]
else:
{body}
'''

_PLUMBING_BODY = '''\
    from conefmu.fmi import DefaultExperiment, FmiSlave

    class FallingMass(FmiSlave):
        """m z'' = force - m g"""
        description = "falling mass (trivial FMU for the per-step benchmark)"
        default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=1e-4)
        check_finite_outputs = False        # as ConeFMU

        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.force, self.z, self.v, self.acc = 0.0, 0.0, 0.0, -9.81
            self.input("force", unit="N", description="external force on the 1 kg mass")
            self.output("z", unit="m", description="height")
            self.output("v", unit="m/s", description="velocity")
            self.output("acc", unit="m/s2", description="acceleration")

        def step(self, current_time, step_size):
            acc = self.force - 9.81
            self.z += step_size * (self.v + 0.5 * step_size * acc)
            self.v += step_size * acc
            self.acc = acc
            return True
'''

_BARE_BODY = '''\
    from pythonfmu import Fmi2Causality, Fmi2Slave, Real

    class BareFallingMass(Fmi2Slave):
        """m z'' = force - m g, on pythonfmu's Fmi2Slave only"""
        description = "falling mass on bare pythonfmu (per-step benchmark)"

        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.force, self.z, self.v, self.acc = 0.0, 0.0, 0.0, -9.81
            self.register_variable(Real("force", causality=Fmi2Causality.input))
            for name in ("z", "v", "acc"):
                self.register_variable(Real(name, causality=Fmi2Causality.output))

        def do_step(self, current_time, step_size):
            acc = self.force - 9.81
            self.z += step_size * (self.v + 0.5 * step_size * acc)
            self.v += step_size * acc
            self.acc = acc
            return True
'''


def build_mass_fmus(dest: Path, plumbing: Path = ROOT) -> dict:
    """The two falling-mass FMUs: {"mass": path, "bare": path}; the plumbing (the package
    conefmu/fmi/) from the source tree `plumbing`.

    Built in a child process: a host imports a module name once, so every FMU loaded into
    this process runs on the first copy of conefmu it imported -- which must be the FMU's
    own, not this tree's (and with the ConeFMU loaded first, the mass runs on the cone's
    plumbing: the same code on both sides of the ratio)."""
    import subprocess
    done = subprocess.run([sys.executable, __file__, "--build-mass", str(dest), str(plumbing)],
                          capture_output=True, text=True, check=True)
    return {k: Path(v) for k, v in json.loads(done.stdout.splitlines()[-1]).items()}


def _build_mass_fmus(dest: Path, plumbing: Path) -> dict:
    import shutil

    from conefmu import fmi
    stage = dest / "stage"
    (stage / "conefmu").mkdir(parents=True, exist_ok=True)
    # ship the plumbing only (conefmu/fmi/, which imports nothing else of the package)
    shutil.copytree(Path(plumbing) / "conefmu" / "fmi", stage / "conefmu" / "fmi",
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    (stage / "conefmu" / "__init__.py").write_text('"""conefmu plumbing only."""\n')
    out = {}
    for key, cls, base, body in (("mass", "FallingMass", "conefmu.fmi.FmiSlave", _PLUMBING_BODY),
                                 ("bare", "BareFallingMass", "pythonfmu.Fmi2Slave", _BARE_BODY)):
        script = dest / f"{cls}.py"
        script.write_text(_MASS_SCRIPT.format(cls=cls, base=base, body=body))
        folder = dest / key
        if key == "mass":
            out[key] = fmi.build_fmu(script, folder, packages=[stage / "conefmu"])
        else:
            from pythonfmu.builder import FmuBuilder
            out[key] = Path(FmuBuilder.build_FMU(script, dest=folder))
    return out


# -------------------------------------------------------------------------------- hosts
def libcosim_run(fmu_path, instances, n_steps, step_ns, observer=True, warm=10):
    """Wall and CPU seconds per execution step of `instances` instances, and the end time."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    execution = CosimExecution.from_step_size(step_ns)
    for i in range(instances):
        execution.add_local_slave(CosimLocalSlave(fmu_path=str(fmu_path), instance_name=f"i{i}"))
    if observer:
        obs = CosimObserver.create_last_value()
        execution.add_observer(obs)
    if not execution.step(warm):                      # initialisation + warm-up
        raise RuntimeError(f"libcosim: warm-up of {fmu_path} failed")
    w0, c0 = time.perf_counter(), time.process_time()
    ok = execution.step(n_steps)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    if not ok:
        raise RuntimeError(f"libcosim: stepping {fmu_path} failed")
    end_ns = execution.status().current_time
    if end_ns != (warm + n_steps) * step_ns:
        raise RuntimeError(f"libcosim: ended at {end_ns} ns")
    del execution
    return wall / n_steps, cpu / n_steps


class FmpyInstances:
    def __init__(self, unzip_dir, instances):
        import fmpy
        from fmpy.fmi2 import FMU2Slave
        md = fmpy.read_model_description(unzip_dir)
        outs = [v for v in md.modelVariables if v.causality == "output"]
        self.vr_real = [v.valueReference for v in outs if v.type == "Real"]
        self.vr_int = [v.valueReference for v in outs if v.type == "Integer"]
        self.fmus = []
        for i in range(instances):
            fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip_dir,
                            modelIdentifier=md.coSimulation.modelIdentifier,
                            instanceName=f"i{i}")
            fmu.instantiate(loggingOn=False)
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
            fmu.exitInitializationMode()
            self.fmus.append(fmu)

    def free(self):
        for fmu in self.fmus:
            fmu.terminate()
            fmu.freeInstance()


def fmpy_run(unzip_dir, instances, n_steps, step, warm=10):
    run = FmpyInstances(unzip_dir, instances)
    fmus, vr_real, vr_int = run.fmus, run.vr_real, run.vr_int

    def steps(k0, k1):
        for k in range(k0, k1):
            t = k * step
            for fmu in fmus:
                fmu.doStep(currentCommunicationPoint=t, communicationStepSize=step)
                fmu.getReal(vr_real)
                if vr_int:
                    fmu.getInteger(vr_int)
    steps(0, warm)
    w0, c0 = time.perf_counter(), time.process_time()
    steps(warm, warm + n_steps)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    run.free()
    return wall / n_steps, cpu / n_steps


# --------------------------------------------------------------------------------- main
def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--build-mass"]:
        out = _build_mass_fmus(Path(argv[1]), Path(argv[2]))
        print(json.dumps({k: str(v) for k, v in out.items()}))
        return 0
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fmu", help="an existing ConeFMU.fmu (N_max = 20); default: build one")
    parser.add_argument("--sim-ms", type=float, default=20.0, help="simulated time per run")
    parser.add_argument("--step-us", type=float, default=100.0, help="communication step")
    parser.add_argument("--instances", default="1,2,4")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--hosts", default="libcosim,fmpy")
    parser.add_argument("--no-observer", action="store_true",
                        help="libcosim without the last-value observer")
    parser.add_argument("--kinds", default="cone,mass,bare")
    parser.add_argument("--plumbing", default=str(ROOT),
                        help="source tree whose conefmu/fmi/ the mass FMU ships (e.g. another "
                             "checkout, to measure before/after with the same baseline build)")
    args = parser.parse_args(argv)

    import fmpy
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    log_output_level(CosimLogLevel.ERROR)        # libcosim prints FMI debug logs otherwise

    step_ns = round(args.step_us * 1e3)
    step = step_ns / 1e9
    n_steps = round(args.sim_ms * 1e-3 / step)
    counts = [int(x) for x in args.instances.split(",")]
    hosts = args.hosts.split(",")
    kinds = args.kinds.split(",")
    observer = not args.no_observer

    with tempfile.TemporaryDirectory(prefix="conefmu-bench-step-") as tmp:
        tmp = Path(tmp)
        fmus = build_mass_fmus(tmp, Path(args.plumbing))
        if args.fmu:
            fmus["cone"] = Path(args.fmu)
        else:
            import subprocess
            code = ("import sys; sys.path.insert(0, sys.argv[1]); from conefmu.build import "
                    "build; print(build(sys.argv[2], n_max=20))")
            done = subprocess.run([sys.executable, "-c", code, str(ROOT), str(tmp / "cone")],
                                  capture_output=True, text=True, check=True)
            fmus["cone"] = Path(done.stdout.splitlines()[-1])
        fmus = {k: fmus[k] for k in kinds}
        unzipped = {k: fmpy.extract(str(p), unzipdir=str(tmp / f"x_{k}")) for k, p in fmus.items()}
        # warm: tables on disk and in memory, modules imported, libcosim's FMU cache
        for k in kinds:
            if "libcosim" in hosts:
                libcosim_run(fmus[k], 1, 10, step_ns, observer)
            if "fmpy" in hosts:
                fmpy_run(unzipped[k], 1, 10, step)

        shared = sys.modules.get("conefmu.fmi")
        print(f"the FMUs' conefmu.fmi in this process: "
              f"{shared.__file__ if shared else '(none loaded)'}")
        print(f"Python {sys.version.split()[0]}, {os.cpu_count()} CPUs; {n_steps} steps of "
              f"{args.step_us:g} us ({args.sim_ms:g} ms simulated) per run, median of "
              f"{args.repeat} rounds; libcosim observer: {'last-value' if observer else 'none'}")
        results = {}
        for host in hosts:
            results[host] = {}
            for n_inst in counts:
                rows = {k: [] for k in kinds}
                for _ in range(args.repeat):
                    for k in kinds:
                        if host == "libcosim":
                            rows[k].append(libcosim_run(fmus[k], n_inst, n_steps, step_ns,
                                                        observer))
                        else:
                            rows[k].append(fmpy_run(unzipped[k], n_inst, n_steps, step))
                entry = {}
                for k in kinds:
                    entry[f"{k}_us"] = statistics.median(r[0] for r in rows[k]) * 1e6
                    entry[f"{k}_min_us"] = min(r[0] for r in rows[k]) * 1e6
                    entry[f"{k}_cpu_us"] = statistics.median(r[1] for r in rows[k]) * 1e6
                    entry[f"rtf_{k}"] = step / (entry[f"{k}_us"] * 1e-6)
                    entry[f"rtf_{k}_best"] = step / (entry[f"{k}_min_us"] * 1e-6)
                if "cone" in kinds and "mass" in kinds:
                    # ratios per round (the two runs were back to back), then the median
                    pairs = list(zip(rows["cone"], rows["mass"], strict=True))
                    entry["ratio"] = statistics.median(c[0] / m[0] for c, m in pairs)
                    entry["ratio_cpu"] = statistics.median(c[1] / m[1] for c, m in pairs)
                    entry["ratio_min"] = entry["cone_min_us"] / entry["mass_min_us"]
                if "bare" in kinds and "mass" in kinds:
                    entry["mass_over_bare"] = statistics.median(
                        m[0] / b[0] for m, b in zip(rows["mass"], rows["bare"], strict=True))
                results[host][str(n_inst)] = entry

        print("\nus per communication step (all K instances): median wall / min wall / median "
              "CPU of the process; cone/mass: median over rounds of the ratio of back-to-back "
              "runs (wall, CPU); RTF: simulated / wall time (median, best)")
        for host, per_count in results.items():
            print(f"\n{host}" + (" (last-value observer)" if host == "libcosim" and observer
                                 else " (doStep + getReal/getInteger of all outputs)"))
            head = "".join(f"{k + ' wall/min/cpu':>22}" for k in kinds)
            print(f"  {'K':>2}{head}{'cone/mass':>16}{'RTF cone':>13}{'RTF mass':>13}")
            for n_inst, e in per_count.items():
                cols = "".join(f"{e[k + '_us']:8.1f}{e[k + '_min_us']:7.1f}{e[k + '_cpu_us']:7.1f}"
                               for k in kinds)
                ratio = (f"{e['ratio']:9.2f}/{e['ratio_cpu']:<6.2f}" if "ratio" in e
                         else f"{'':16}")
                rtf = "".join(f"{e['rtf_' + k]:7.2f}/{e['rtf_' + k + '_best']:<5.2f}"
                              if k in kinds else f"{'':13}" for k in ("cone", "mass"))
                print(f"  {n_inst:>2}{cols}{ratio}{rtf}")
        one = results.get("libcosim", {}).get("1", {})
        ok = all(e.get("ratio", 0) <= GOAL_RATIO for h in results.values() for e in h.values()
                 if "ratio" in e)
        print(f"\ngoal: cone/mass <= {GOAL_RATIO:g} (wall) in every row: "
              f"{'met' if ok else 'NOT MET'}"
              + (f"; RTF of one cone in libcosim {one['rtf_cone']:.2f} (best "
                 f"{one['rtf_cone_best']:.2f}; goal >= 1)" if "rtf_cone" in one else ""))
        summary = {"step_us": args.step_us, "sim_ms": args.sim_ms, "repeat": args.repeat,
                   "observer": observer, "python": sys.version.split()[0],
                   "cpus": os.cpu_count(), "results": results, "goal_ratio_met": ok,
                   "fmu": str(fmus.get("cone")), "plumbing": args.plumbing,
                   "conefmu_fmi": shared.__file__ if shared else None}
        print("SUMMARY " + json.dumps(summary, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
