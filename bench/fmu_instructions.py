"""Instructions per ConeFMU communication step, against the trivial FMU (issue 16, Build 5).

The per-step timings of bench_fmu_step.py and fmu_step_split.py move by up to 2x from
minute to minute on this shared 2-core machine; instruction counts do not. This runs each FMU
through fmpy (doStep, then getReal of every Real output: what a recording master does) under
valgrind's callgrind, with instrumentation switched on (callgrind_control -i on) only for
--steps communication steps after the first, so imports, instantiation and initialisation
are not counted. It reports, per communication step:

    cone        all instructions of a ConeFMU step (the defaults: case 2, V = 12 m/s, N = 20,
                0.1 ms steps: impact and penetration stage)
    kernel      the part inside the compiled kernel (radau_kernel.c: stage tables, the Newton
                iterations, factorisations, end and output points), called through ctypes,
                counted inclusive of libffi's nested ffi_call
    python      cone - kernel: the interpreter, numpy, pythonfmu and fmpy, split into
      host        fmpy's side, outside the FMU's functions (ctypes arrays of the value
                  references and values, the status checks): what any FMU with as many
                  outputs costs the host, whatever it computes
      fmu         inside fmi2DoStep and fmi2GetReal (the outer ffi_call) but not in the
                  kernel: pythonfmu, conefmu's plumbing, the solver's Python and numpy
    mass        a whole step of the trivial FMU (bench_fmu_step.py's falling mass on the same
                plumbing), and its host share mass_host

and the ratios cone / mass (the goal's ratio, in instructions) and (kernel + mass) / mass, the
ratio a ConeFMU would have if it did nothing in Python beyond what the trivial FMU does: a
floor no plumbing work can go below; host / mass, what fmpy itself spends on the ConeFMU's
doStep and its getReal of 53 outputs, against the trivial FMU's whole step, and
(host + kernel + mass - mass_host) / mass, the floor with that host share counted.
Instructions are not time (cache misses, branch mispredictions and the C's floating point
weigh differently), but they are repeatable to the last digit: an A/B of two builds (--fmu,
one after the other) needs no interleaving.

    python bench/fmu_instructions.py [--fmu ConeFMU.fmu] [--steps 200] [--skip 0] [--no-mass]
        [--set NAME=VALUE ...]      (ConeFMU parameters, set in initialisation mode)

Needs valgrind (callgrind_control and callgrind_annotate come with it). Takes 2-4 minutes.
The last line is `SUMMARY {json}`.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

# The child: one FMU through fmpy, instrumented for steps skip+1..skip+n (steps 0..skip warm the
# caches and bring the run to the stage to be counted).
# It sets the parameters itself rather than through conefmu.cosim's _FmpySlave: a process
# imports a module name once, and importing conefmu there would make the FMU run this tree's
# copy instead of its own (bench_fmu_step.py's rule), which an A/B of two builds must avoid.
CHILD_OPEN = r"""
import os, subprocess, sys
import fmpy
from fmpy.fmi2 import FMU2Slave
unzip = fmpy.extract({fmu!r}, unzipdir={unzip!r})
md = fmpy.read_model_description(unzip)
byname = {{v.name: v for v in md.modelVariables}}
vr = [v.valueReference for v in md.modelVariables
      if v.causality == "output" and v.type == "Real"]
fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                modelIdentifier=md.coSimulation.modelIdentifier, instanceName="i0")
fmu.instantiate(loggingOn=False)
fmu.setupExperiment(startTime=0.0)
fmu.enterInitializationMode()
for name, value in {settings!r}.items():
    var = byname[name]
    if var.type == "String":
        fmu.setString([var.valueReference], [value])
    elif var.type in ("Integer", "Enumeration"):
        fmu.setInteger([var.valueReference], [int(value)])
    elif var.type == "Boolean":
        fmu.setBoolean([var.valueReference], [value.lower() in ("1", "true")])
    else:
        fmu.setReal([var.valueReference], [float(value)])
fmu.exitInitializationMode()
"""

# What is counted (after CHILD_OPEN, whose instance it steps).
_CHILD = CHILD_OPEN + r"""
def step(k):
    fmu.doStep(currentCommunicationPoint=k * {h!r}, communicationStepSize={h!r})
    fmu.getReal(vr)
for k in range({skip} + 1):
    step(k)
toggle = ["callgrind_control", "-i"]
subprocess.run(toggle + ["on", str(os.getpid())], check=True, capture_output=True)
for k in range({skip} + 1, {skip} + {n} + 1):
    step(k)
subprocess.run(toggle + ["off", str(os.getpid())], check=True, capture_output=True)
fmu.terminate()
fmu.freeInstance()
"""


def count(fmu: Path, steps: int, step_s: float, work: Path, settings=None, skip: int = 0) -> dict:
    """Instructions of `steps` communication steps of `fmu`: total, and inside the nested
    ffi_call (the compiled kernel, called through ctypes from within fmpy's own ctypes call
    of fmi2DoStep)."""
    work.mkdir(parents=True, exist_ok=True)
    script = work / "child.py"
    script.write_text(_CHILD.format(fmu=str(fmu),
                                    unzip=str(work / "unzip"), h=step_s, n=steps, skip=skip,
                                    settings=dict(settings or {})))
    out = work / "callgrind.out"
    done = subprocess.run(["valgrind", "--tool=callgrind", "--instr-atstart=no",
                           f"--callgrind-out-file={out}", sys.executable, str(script)],
                          capture_output=True, text=True, timeout=1800)
    if done.returncode != 0 or not out.exists():
        raise SystemExit(f"callgrind run of {fmu} failed:\n{done.stderr[-2000:]}")
    annotate = subprocess.run(["callgrind_annotate", "--inclusive=yes", str(out)],
                              capture_output=True, text=True, check=True).stdout
    total = _number(re.search(r"^\s*([\d,]+) \(100\.0+%\)\s+PROGRAM TOTALS", annotate, re.M))
    # ffi_call: fmpy's ctypes calls of the FMU's functions; ffi_call'2, the same nested
    # inside them: the solver's ctypes calls of the kernel
    outer = re.search(r"^\s*([\d,]+) \([\d.]+%\)\s+\S*:ffi_call \[", annotate, re.M)
    nested = re.search(r"^\s*([\d,]+) \([\d.]+%\)\s+\S*:ffi_call'2 ", annotate, re.M)
    return {"total": total, "fmu": _number(outer), "kernel": _number(nested) if nested else 0}


def _number(match) -> int:
    if match is None:
        raise SystemExit("callgrind_annotate: no PROGRAM TOTALS line")
    return int(match.group(1).replace(",", ""))


def need_valgrind() -> None:
    for tool in ("valgrind", "callgrind_control", "callgrind_annotate"):
        if shutil.which(tool) is None:
            raise SystemExit(f"{tool} not found: this benchmark needs valgrind")


def this_tree_fmu(tmp: Path) -> Path:
    """ConeFMU.fmu (N_max = 20) built from this tree into tmp/cone."""
    subprocess.run([sys.executable, str(ROOT / "build_fmu.py"), "--n-max", "20", "--dest",
                    str(tmp / "cone")], check=True, capture_output=True,
                   env={**os.environ, "PYTHONPATH": str(ROOT)})
    return tmp / "cone" / "ConeFMU.fmu"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fmu", help="ConeFMU.fmu (default: build one from this tree)")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--step-us", type=float, default=100.0)
    parser.add_argument("--skip", type=int, default=0,
                        help="communication steps taken before counting (e.g. 200 to count "
                             "the penetration stage only, which begins at step 117)")
    parser.add_argument("--no-mass", action="store_true", help="count the ConeFMU only")
    parser.add_argument("--set", nargs="+", default=[], metavar="NAME=VALUE",
                        help="ConeFMU parameters, e.g. fidelity=auto tolerance=0.01")
    args = parser.parse_args(argv)
    need_valgrind()
    import bench_fmu_step as bench
    with tempfile.TemporaryDirectory(prefix="conefmu-instr-") as tmp:
        tmp = Path(tmp)
        fmu = Path(args.fmu) if args.fmu else this_tree_fmu(tmp)
        h = args.step_us * 1e-6
        settings = dict(item.split("=", 1) for item in args.set)
        cone = count(fmu, args.steps, h, tmp / "run-cone", settings, args.skip)
        mass = None if args.no_mass else \
            count(bench.build_mass_fmus(tmp / "mass")["mass"], args.steps, h, tmp / "run-mass",
                  skip=args.skip)
    n = args.steps
    per = {"cone": cone["total"] / n, "kernel": cone["kernel"] / n,
           "python": (cone["total"] - cone["kernel"]) / n,
           "host": (cone["total"] - cone["fmu"]) / n, "fmu": (cone["fmu"] - cone["kernel"]) / n}
    if mass is not None:
        per["mass"] = mass["total"] / n
        per["mass_host"] = (mass["total"] - mass["fmu"]) / n
    print(f"instructions per communication step ({n} steps of {args.step_us:g} us after "
          f"{args.skip}, fmpy, callgrind), {fmu} {' '.join(args.set)}:")
    for key, value in per.items():
        print(f"  {key:<8}{value:14,.0f}")
    summary = {"fmu": str(fmu), "steps": n, "skip": args.skip, "settings": settings,
               "per_step": per}
    if mass is not None:
        summary["cone_over_mass"] = per["cone"] / per["mass"]
        summary["floor_over_mass"] = (per["kernel"] + per["mass"]) / per["mass"]
        summary["host_over_mass"] = per["host"] / per["mass"]
        summary["floor_with_host_over_mass"] = (
            per["host"] + per["kernel"] + per["mass"] - per["mass_host"]) / per["mass"]
        print(f"  cone / mass {summary['cone_over_mass']:.1f}; with no Python beyond the "
              f"trivial FMU's: (kernel + mass) / mass = {summary['floor_over_mass']:.1f} "
              "(goal 2)")
        print(f"  the host's own share of a ConeFMU step (fmpy reading its outputs) / mass = "
              f"{summary['host_over_mass']:.2f}; with the FMU doing nothing beyond the kernel "
              f"and the trivial FMU's work: {summary['floor_with_host_over_mass']:.2f}")
    print("SUMMARY " + json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
