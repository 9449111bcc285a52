"""The compiled Radau kernel against another version of its C source, in one process.

    python bench/bench_kernel.py --against REV [--rounds 5] [--runs 10] [--N 20]
    python bench/bench_kernel.py --source OTHER.c ...

REV's model/integrate/radau_kernel.c (any git revision whose C functions take the arguments
this tree's kernel.py passes: _SIGNATURES) is compiled by kernel.py's own build (its
compilers and flags) and loaded beside this tree's kernel; the same Python code (this
tree's) then runs model.simulate of case 2 at V = 12 m/s (N modes, the default rtol, 601
outputs) with each library in turn,
--rounds times interleaved, --runs runs per round: CPU per run (time.process_time, best and
median of the rounds) and its ratio to REV's. A second pass times each C entry point (its
ctypes call included) over the same runs, for the split. Both libraries are checked to give
the same run (every array of the Result equal to the last bit), since the kernel's changes
are meant to reorder its work, not its sums; a difference is printed and fails the exit
status.

The last line is `SUMMARY {json}`.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import model  # noqa: E402
from model.integrate import kernel  # noqa: E402

ENTRY_POINTS = ("stage_tables", "radau_attempt", "radau_factor", "end_point",
                "impact_states")


def build_other(rev: str | None, source: Path | None, folder: Path):
    """REV's kernel source (or the file `source`) compiled by kernel._build, loaded with
    this tree's signatures."""
    if source is not None:
        src = Path(source).read_text()
    else:
        src = subprocess.run(["git", "-C", str(ROOT), "show",
                              f"{rev}:model/integrate/radau_kernel.c"],
                             capture_output=True, text=True, check=True).stdout
    c = folder / "radau_kernel_other.c"
    c.write_text(src)
    so = kernel._build(folder / "radau_kernel_other.so", source=c)
    if so is None:
        raise SystemExit("the other kernel did not compile: " + "; ".join(kernel.build_errors()))
    return kernel._load(so)


class _Timed:
    """A C function of a library with its CPU time summed (ctypes call included)."""

    def __init__(self, fn, acc, name):
        self.fn, self.acc, self.name = fn, acc, name

    def __call__(self, *args):
        t = time.process_time()
        try:
            return self.fn(*args)
        finally:
            self.acc[self.name] = self.acc.get(self.name, 0.0) + time.process_time() - t


class _TimedLib:
    def __init__(self, cdll, acc):
        for name in kernel.C_FUNCTIONS:
            setattr(self, name, _Timed(getattr(cdll, name), acc, name))


def _result_arrays(r):
    return {k: v for k, v in sorted(vars(r).items())
            if isinstance(v, np.ndarray) and v.dtype.kind in "fc"}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    other = ap.add_mutually_exclusive_group(required=True)
    other.add_argument("--against", help="git revision of the other C source")
    other.add_argument("--source", type=Path, help="the other C source itself")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--N", type=int, default=20)
    args = ap.parse_args(argv)
    if not kernel.available():
        print("no compiled kernel on this machine: nothing to compare")
        return 1
    cone = model.Cone()
    this = kernel.lib()
    with tempfile.TemporaryDirectory(prefix="conefmu_bench_kernel_") as tmp:
        libs = {"other": build_other(args.against, args.source, Path(tmp)), "this": this}

        def use(cdll):
            kernel._state["lib"] = cdll

        try:
            results = {}
            for name, cdll in libs.items():
                use(cdll)
                results[name] = _result_arrays(model.simulate(cone, n_modes=args.N))
            same = all(np.array_equal(results["this"][k], results["other"][k])
                       for k in results["this"]) and results["this"].keys() == \
                results["other"].keys()
            cpu = {name: [] for name in libs}
            for _ in range(args.rounds):
                for name, cdll in libs.items():
                    use(cdll)
                    t = time.process_time()
                    for _ in range(args.runs):
                        model.simulate(cone, n_modes=args.N)
                    cpu[name].append((time.process_time() - t) / args.runs)
            split = {name: {} for name in libs}
            for _ in range(args.rounds):
                for name, cdll in libs.items():
                    use(_TimedLib(cdll, split[name]))
                    for _ in range(args.runs):
                        model.simulate(cone, n_modes=args.N)
        finally:
            use(this)
    n = args.rounds * args.runs
    label = args.against or args.source.name
    print(f"case 2, V = 12 m/s, N = {args.N}: model.simulate with this tree's kernel and with "
          f"{label}'s ({args.rounds} rounds x {args.runs} runs, interleaved)")
    print(f"  same run to the last bit: {same}")
    print(f"  {'CPU per run [ms]':28s} {label[:12]:>12s} {'this':>12s} {'ratio':>8s}")
    best = {k: min(v) for k, v in cpu.items()}
    med = {k: statistics.median(v) for k, v in cpu.items()}
    for row, d in (("best of rounds", best), ("median of rounds", med)):
        print(f"  {row:28s} {1e3 * d['other']:12.2f} {1e3 * d['this']:12.2f} "
              f"{d['this'] / d['other']:8.3f}")
    print(f"  {'C entry point [ms per run]':28s}")
    for fn in ENTRY_POINTS + ("all C",):
        o = (sum(split["other"].values()) if fn == "all C" else split["other"].get(fn, 0.0))
        t = (sum(split["this"].values()) if fn == "all C" else split["this"].get(fn, 0.0))
        if o or t:
            print(f"  {fn:28s} {1e3 * o / n:12.2f} {1e3 * t / n:12.2f} "
                  f"{(t / o if o else float('nan')):8.3f}")
    summary = {"against": label, "N": args.N, "same_run": same,
               "cpu_ms": {k: 1e3 * v for k, v in best.items()},
               "ratio_best": best["this"] / best["other"],
               "ratio_median": med["this"] / med["other"],
               "c_ms": {k: {f: 1e3 * x / n for f, x in v.items()} for k, v in split.items()}}
    print("SUMMARY " + json.dumps(summary))
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
