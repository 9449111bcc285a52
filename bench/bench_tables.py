"""Benchmark of the modal tables (issue 2, "Speed"): build and load times against the goals

    N = 20 cold build <= 1 s,   N = 20 cached load <= 20 ms,   N = 100 cold build <= 30 s.

"Cold" means no table on disk and none in memory: every cold run gets a fresh, empty
CONEFMU_CACHE_DIR and the in-memory lru caches of model.core.tables are cleared. "Cached load" is
get_tables() reading the .npz files written by a cold build, (a) in this process after clearing
the lru caches and (b) in a fresh Python process, where the import of model (numpy, scipy) is
timed separately, since it is paid once per process whatever the cache holds.

    python bench/bench_tables.py [--repeat 3] [--profile]

--profile prints a cProfile of one cached load (what dominates it).
"""

from __future__ import annotations

import argparse
import cProfile
import io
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

import model  # noqa: E402
from model.core import tables as _tables_module  # noqa: E402

GOALS = {"cold20": 1.0, "load20": 0.020, "cold100": 30.0}


def _clear_memory():
    _tables_module._tables.cache_clear()
    _tables_module._hydro.cache_clear()


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def cold_build(n_modes: int, repeat: int) -> list[float]:
    """Times of get_tables(n_modes) with an empty disk cache and empty memory caches."""
    times = []
    for _ in range(repeat):
        with tempfile.TemporaryDirectory(prefix="conefmu-bench-") as tmp:
            os.environ["CONEFMU_CACHE_DIR"] = tmp
            _clear_memory()
            times.append(_timed(lambda: model.get_tables(n_modes)))
    _clear_memory()
    return times


def cached_load(n_modes: int, repeat: int, cache: str) -> list[float]:
    """Times of get_tables(n_modes) from the disk cache in `cache`, memory caches cleared."""
    os.environ["CONEFMU_CACHE_DIR"] = cache
    _clear_memory()
    model.get_tables(n_modes)                       # make sure the files exist
    times = []
    for _ in range(repeat):
        _clear_memory()
        times.append(_timed(lambda: model.get_tables(n_modes)))
    return times


_CHILD = """
import time
t0 = time.perf_counter()
import model
t1 = time.perf_counter()
model.get_tables({n})
t2 = time.perf_counter()
print(t1 - t0, t2 - t1)
"""


def fresh_process_load(n_modes: int, cache: str) -> tuple[float, float]:
    """(import time, cached get_tables time) measured inside a new Python process."""
    env = dict(os.environ, CONEFMU_CACHE_DIR=cache)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    out = subprocess.run([sys.executable, "-c", _CHILD.format(n=n_modes)], env=env,
                         capture_output=True, text=True, check=True).stdout.split()
    return float(out[0]), float(out[1])


def profile_load(n_modes: int, cache: str, lines: int = 15) -> str:
    os.environ["CONEFMU_CACHE_DIR"] = cache
    _clear_memory()
    prof = cProfile.Profile()
    prof.enable()
    model.get_tables(n_modes)
    prof.disable()
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("cumulative").print_stats(lines)
    return buf.getvalue()


def _fmt(seconds: float) -> str:
    return f"{seconds * 1e3:9.1f} ms" if seconds < 1 else f"{seconds:9.2f} s "


def _line(label: str, seconds: float, goal: float | None) -> str:
    if goal is None:
        return f"  {label:<44}{_fmt(seconds)}"
    verdict = "ok" if seconds <= goal else "SLOWER THAN GOAL"
    return (f"  {label:<44}{_fmt(seconds)}   goal {_fmt(goal).strip():>8}   "
            f"{seconds / goal:6.3f} of goal  {verdict}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=int, default=3, help="repetitions per figure (min taken)")
    parser.add_argument("--profile", action="store_true", help="profile one cached load")
    args = parser.parse_args(argv)
    saved = os.environ.get("CONEFMU_CACHE_DIR")
    print(f"conefmu {model.__version__}, Python {sys.version.split()[0]}, "
          f"{os.cpu_count()} CPUs; min of {args.repeat} runs (median in brackets)")
    try:
        cold20 = cold_build(20, args.repeat)
        with tempfile.TemporaryDirectory(prefix="conefmu-bench-") as cache:
            load20 = cached_load(20, max(args.repeat, 5), cache)
            imp, child = fresh_process_load(20, cache)
            prof = profile_load(20, cache) if args.profile else None
        cold100 = cold_build(100, args.repeat)
    finally:
        if saved is None:
            os.environ.pop("CONEFMU_CACHE_DIR", None)
        else:
            os.environ["CONEFMU_CACHE_DIR"] = saved
        _clear_memory()

    def row(label, times, goal):
        return _line(label, min(times), goal) + f"  [{_fmt(statistics.median(times)).strip()}]"

    print(row("N=20  cold build (empty disk + memory)", cold20, GOALS["cold20"]))
    print(row("N=20  cached load from disk (this process)", load20, GOALS["load20"]))
    print(_line("N=20  cached load from disk (fresh process)", child, GOALS["load20"]))
    print(_line("      import model in that fresh process", imp, None))
    print(row("N=100 cold build (empty disk + memory)", cold100, GOALS["cold100"]))
    if prof:
        print("\nProfile of one cached load, N=20:\n" + prof)
    slow = min(cold20) > GOALS["cold20"] or min(load20) > GOALS["load20"] \
        or child > GOALS["load20"] or min(cold100) > GOALS["cold100"]
    return 1 if slow else 0


if __name__ == "__main__":
    sys.exit(main())
