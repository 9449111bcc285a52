"""Benchmark of design sweeps (issue 14, "Speed"): scenes per second for 200 scenes with 1 and
2 local workers and with a 2-worker Dask LocalCluster, against the goals

    2 local workers >= 1.8 x one worker,
    the Dask cluster within 10 % of the local pool (2 workers each),
    per-scene overhead of the sweep machinery <= 5 % of the bare `simulate` CPU.

Scenes: case 2 steel, V = 4..16 m/s (10) x h = 5..20 mm (5) x beta = 6, 8, 10, 12 deg, fidelity
auto at 0.05 (the command's defaults: N <= 20, 601 output times).

Baseline, in this process with warm tables: `model.simulate(cone, fidelity="auto")` of every
scene (the bare simulate: plan + run), then `design_row` of every scene (the same plus the
row's peaks), wall and CPU. Then `design_sweep` with a journal (the sweep machinery: pickling,
pipes or Dask, journal, as_completed) on a WorkerPool of 1 and of 2 warm workers and on a
warm 2-worker LocalCluster, each --repeat times (the fastest counts); pool and cluster
start-up (spawn, imports, warm_up) are timed apart, since a sweep of thousands of scenes pays
them once. The machinery's overhead is its CPU (this process's, and the workers' outside
design_row, from psutil and the rows' cpu_s) over the bare simulates' CPU: CPU, not wall,
because other jobs load this 2-core machine (the load average is printed before and after);
the wall-clock version (1-worker sweep against the in-process loop) is printed too. Every
process runs one BLAS thread.

    python bench/bench_sweep.py [--scenes 200] [--repeat 1] [--quick]

prints each measurement, the ratios and one `SUMMARY {json}` line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
# The workers run one BLAS thread each (model.analysis.pool.WORKER_ENV, as Dask's nanny sets
# it), and so does the in-process baseline: on this 2-core machine under load a 601 x 20 x 401
# matmul took 7.5 ms of CPU with two OpenBLAS threads against 1.5 ms with one.
for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import numpy as np  # noqa: E402

import model  # noqa: E402
from model.analysis import sweep as ms  # noqa: E402
from model.analysis.pool import WorkerPool  # noqa: E402
from model.results import default_times  # noqa: E402

GOALS = {"speedup_2_vs_1": 1.8, "dask_vs_local": 0.9, "machinery_overhead": 0.05}


def scenes(n: int, quick: bool):
    axes = {"V": list(np.linspace(4.0, 16.0, 10)), "h": list(np.linspace(5e-3, 2e-2, 5)),
            "beta_deg": [6.0, 8.0, 10.0, 12.0]}
    base = ms.DesignScene(material="steel", n_times=121 if quick else 601,
                          n_modes_max=12 if quick else 20)
    grid = ms.scene_grid(axes, base)
    while len(grid) < n:                      # more than 200: the grid again at other R
        grid += [dataclasses.replace(s, R=s.R * (1 + len(grid) / 1e4)) for s in grid]
    return grid[:n]


def _ready(pool):
    """Wait until every worker of a new pool has warmed up (one trivial task each)."""
    futs = [pool.submit(os.getpid) for _ in range(4 * len(pool.pids))]
    return {f.result() for f in futs}


def _cpu(pids) -> float:
    """User + system CPU seconds of the processes so far."""
    import psutil
    return sum(sum(psutil.Process(p).cpu_times()[:2]) for p in pids)


def _sweeps(grid, executor, pids, tmp: Path, tag: str, repeat: int) -> dict:
    """design_sweep of the grid `repeat` times (the fastest counts): wall, this process's
    CPU (journal, dispatch; on a LocalCluster also Dask's scheduler), the CPU of the worker
    processes `pids` and the part of it spent outside design_row (the rows' cpu_s)."""
    best = None
    for k in range(repeat):
        w0, c0, t0 = _cpu(pids), time.process_time(), time.perf_counter()
        rows = ms.design_sweep(grid, executor=executor, journal=tmp / f"{tag}-{k}.jsonl")
        run = {"wall": time.perf_counter() - t0, "parent_cpu": time.process_time() - c0,
               "worker_cpu": _cpu(pids) - w0, "rows": rows}
        run["row_cpu"] = sum(r["cpu_s"] for r in rows)
        if best is None or run["wall"] < best["wall"]:
            best = run
    return best


def run_pool(grid, workers: int, tmp: Path, repeat: int):
    t0 = time.perf_counter()
    pool = WorkerPool(workers, initializer=ms.warm_up, initargs=(ms.warm_keys(grid), None))
    _ready(pool)
    start = time.perf_counter() - t0
    try:
        return {"start": start, **_sweeps(grid, pool, pool.pids, tmp, f"pool{workers}", repeat)}
    finally:
        pool.shutdown()


def run_dask(grid, workers: int, tmp: Path, repeat: int):
    from dask.distributed import Client

    from model.analysis.cluster import DaskExecutor, dask_executor, local_cluster
    t0 = time.perf_counter()
    with local_cluster(workers) as cluster, Client(cluster) as client:
        executor = dask_executor(client, grid)
        start = time.perf_counter() - t0
        pids = list(client.run(os.getpid).values()) + list(client.run(os.getppid).values())
        # one scene per Dask task first (the executor before batches), then the batches
        one = _sweeps(grid, DaskExecutor(client, batch=1), pids, tmp, "dask1", repeat)
        return {"start": start, "one_per_task": one,
                **_sweeps(grid, executor, pids, tmp, "dask", repeat)}


def baseline(grid, repeat: int):
    """Bare simulate and design_row of every scene in this process (tables warm: warm_up,
    then one untimed pass, which also builds the strain grids of the N the plan picks)."""
    ms.warm_up(ms.warm_keys(grid))
    for s in grid:
        ms.design_row(s)
    best = {}
    for _ in range(repeat):
        c0, t0 = time.process_time(), time.perf_counter()
        for s in grid:
            cone = s.cone()
            try:
                model.simulate(cone, n_modes=s.n_modes_max, fidelity="auto",
                               tolerance=s.tolerance, t_eval=default_times(cone, s.t_end,
                                                                           s.n_times))
            except model.WagnerBreakdown:
                pass                          # thin and fast scenes: a row of the sweep too
        sim = (time.perf_counter() - t0, time.process_time() - c0)
        c0, t0 = time.process_time(), time.perf_counter()
        rows = [ms.design_row(s) for s in grid]
        row = (time.perf_counter() - t0, time.process_time() - c0)
        for key, value in (("sim", sim), ("row", row)):
            best[key] = min(best.get(key, value), value)
    return {"sim_wall": best["sim"][0], "sim_cpu": best["sim"][1], "row_wall": best["row"][0],
            "row_cpu": best["row"][1], "rows": rows}


def _same(a, b) -> bool:
    """The same rows, but for the index and the machine columns (CPU, worker)."""
    keys = [k for k in ms.COLUMN_NAMES if k not in ms.MACHINE_COLUMNS and k != "index"]
    return [[r[k] for k in keys] for r in a] == [[r[k] for k in keys] for r in b]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenes", type=int, default=200)
    parser.add_argument("--repeat", type=int, default=2, help="sweeps per setting (min wall)")
    parser.add_argument("--quick", action="store_true", help="N <= 12, 121 output times")
    parser.add_argument("--no-dask", action="store_true")
    args = parser.parse_args(argv)
    grid = scenes(args.scenes, args.quick)
    load0 = os.getloadavg()
    print(f"{len(grid)} scenes, fidelity auto 0.05, N <= {grid[0].n_modes_max}, "
          f"{grid[0].n_times} output times; load average {load0[0]:.2f} {load0[1]:.2f} "
          f"on {os.cpu_count()} cores; kernel {model.integrate.kernel.origin()}")
    base = baseline(grid, args.repeat)
    n = len(grid)
    print(f"in-process: bare simulate {base['sim_wall']:.3f} s wall, {base['sim_cpu']:.3f} s "
          f"CPU ({1e3 * base['sim_cpu'] / n:.2f} ms/scene); design_row {base['row_wall']:.3f} s "
          f"wall, {base['row_cpu']:.3f} s CPU")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        runs = {"1": run_pool(grid, 1, tmp, args.repeat), "2": run_pool(grid, 2, tmp, args.repeat)}
        if not args.no_dask:
            runs["dask"] = run_dask(grid, 2, tmp, args.repeat)
    for key, r in runs.items():
        label = f"{key} local worker(s)" if key != "dask" else "Dask LocalCluster, 2 workers"
        print(f"{label}: start-up {r['start']:.2f} s; sweep {r['wall']:.3f} s wall = "
              f"{n / r['wall']:.1f} scenes/s; CPU: this process {r['parent_cpu']:.3f} s, "
              f"workers {r['worker_cpu']:.3f} s of which design_row {r['row_cpu']:.3f} s; "
              f"rows equal to in-process: {_same(r['rows'], base['rows'])}")
        if "one_per_task" in r:
            o = r["one_per_task"]
            print(f"  the same, one scene per Dask task: {o['wall']:.3f} s wall = "
                  f"{n / o['wall']:.1f} scenes/s; CPU: this process {o['parent_cpu']:.3f} s, "
                  f"workers {o['worker_cpu']:.3f} s of which design_row {o['row_cpu']:.3f} s")
    load1 = os.getloadavg()
    rate = {k: n / r["wall"] for k, r in runs.items()}

    def machinery(r):
        """CPU of the sweep machinery per scene over the bare simulate's."""
        return (r["parent_cpu"] + r["worker_cpu"] - r["row_cpu"]) / base["sim_cpu"]

    summary = {
        "scenes": n, "quick": args.quick,
        "rate_1": rate["1"], "rate_2": rate["2"], "rate_dask": rate.get("dask"),
        "speedup_2_vs_1": rate["2"] / rate["1"],
        "dask_vs_local": rate["dask"] / rate["2"] if "dask" in rate else None,
        "dask_one_per_task_vs_local": n / runs["dask"]["one_per_task"]["wall"] / rate["2"]
        if "dask" in runs else None,
        "machinery_overhead": machinery(runs["1"]),
        "machinery_overhead_2": machinery(runs["2"]),
        "machinery_overhead_dask": machinery(runs["dask"]) if "dask" in runs else None,
        "machinery_overhead_wall": (runs["1"]["wall"] - base["row_wall"]) / base["sim_wall"],
        "row_vs_simulate": base["row_cpu"] / base["sim_cpu"] - 1.0,
        "simulate_cpu_per_scene_ms": 1e3 * base["sim_cpu"] / n,
        "row_cpu_per_scene_ms": 1e3 * base["row_cpu"] / n,
        "start_1": runs["1"]["start"], "start_2": runs["2"]["start"],
        "start_dask": runs["dask"]["start"] if "dask" in runs else None,
        "load_before": load0[0], "load_after": load1[0], "cores": os.cpu_count(),
    }
    summary["goals_met"] = {k: (summary[k] is not None and (
        summary[k] <= g if k == "machinery_overhead" else summary[k] >= g))
        for k, g in GOALS.items()}
    print(f"ratios: 2 workers / 1 = {summary['speedup_2_vs_1']:.2f} (goal >= 1.8); "
          + (f"Dask / local = {summary['dask_vs_local']:.2f} (goal >= 0.9); "
             if summary["dask_vs_local"] is not None else "")
          + f"machinery CPU {100 * summary['machinery_overhead']:.1f} % of the bare simulate "
          f"CPU with 1 worker (goal <= 5 %; 2 workers "
          f"{100 * summary['machinery_overhead_2']:.1f} %"
          + (f", Dask {100 * summary['machinery_overhead_dask']:.1f} % with its scheduler"
             if summary["machinery_overhead_dask"] is not None else "")
          + f"; wall against the in-process loop {100 * summary['machinery_overhead_wall']:.1f}"
          f" %); the row's peaks add {100 * summary['row_vs_simulate']:.1f} % to simulate; "
          f"load average {load0[0]:.2f} -> {load1[0]:.2f}")
    print("SUMMARY " + json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
