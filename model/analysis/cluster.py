"""Design sweeps on Dask (the optional extra `pip install ".[dask]"`, dask[distributed]).

    from dask.distributed import Client
    client = Client("tcp://scheduler:8786")          # or Client(LocalCluster(n_workers=4))
    rows = design_sweep(scenes, executor=dask_executor(client, scenes))

`dask_executor` registers `WarmUp`, a worker plugin that runs `warm_up` (sweep.py) on every
worker of the cluster, those that join or restart later included, before it takes a scene:
the tables are loaded once per worker process, not once per scene. It returns a
`DaskExecutor`: `client.map` and `distributed.as_completed` on Dask's own futures, which
design_sweep uses as it uses an executor's. Bridging them to concurrent.futures futures, as
`client.get_executor()` does, cost 6.7 ms per task here (200 tasks of 20 ms on 2 workers:
3.69 s against 2.34 s with Dask's futures and 2.13 s on the local pool); one client.map and
results gathered in batches take another 1-2 ms per task off (400 tasks of 10 ms: 5.0-6.5 s
one submit each, 2.8-4.0 s mapped, under load). The workers need conefmu
installed (the same version: the table cache and the kernel are keyed by it).

Scenes go to Dask in batches, one task each (DaskExecutor says why). A worker that dies (its
nanny restarts it) loses only its batch: Dask runs it again on another worker, up to
`distributed.scheduler.allowed-failures` times (3 by default), then its future raises
KilledWorker; the scenes of such a batch then run one per task, so that only a scene that
kills every worker it runs on ends as failed, with that cause. A task queued on the dying
worker behind it (worker-saturation 1.1 queues one per worker of one thread) counts a
failure too and runs again elsewhere.
Dask's nanny starts its workers with MALLOC_TRIM_THRESHOLD_=65536 (to hand freed memory back
to the system), which also turns off glibc's adaptive mmap threshold: every array of a scene
above 128 kB is then mapped and unmapped again, and the same 100 scenes took 4.5 s of CPU
instead of 3.3 s on the local pool with that one variable set (two runs each). `local_cluster`
starts its workers without it (LOCAL_CLUSTER_CONFIG); a cluster of your own takes the same
setting: distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_ = None. LOCAL_CLUSTER_CONFIG
also slows the workers' housekeeping (the statistical profiler off, the event-loop tick and
the system and memory monitors less often): on 2 cores it took Dask's CPU beyond the scenes'
from 20-22 % of the bare simulate CPU to 11-13 % (bench/bench_sweep.py, 2026-12-22); a cluster
of your own may set the same keys.

This module imports distributed; nothing else in model/ does.
"""

from __future__ import annotations

import asyncio
import functools
from concurrent.futures import CancelledError

import distributed
from distributed.diagnostics.plugin import WorkerPlugin

from .sweep import warm_keys, warm_up

__all__ = ["WarmUp", "DaskExecutor", "dask_executor", "local_cluster", "PLUGIN_NAME",
           "LOCAL_CLUSTER_CONFIG"]

PLUGIN_NAME = "conefmu-warm-up"
LOCAL_CLUSTER_CONFIG = {
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
    # housekeeping that wakes each worker's event loop (and takes the GIL from the scene):
    # the statistical profiler (every 10 ms), the loop-blocking monitor (20 ms), the system
    # and memory monitors (0.5 s, 0.1 s)
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "500ms",
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.worker.memory.monitor-interval": "1s",
}


class WarmUp(WorkerPlugin):
    """Runs warm_up(keys, log) once in each worker process, off its event loop (loading
    tables can take seconds, and a blocked loop misses the scheduler's heartbeats)."""

    def __init__(self, keys, log=None):
        self.keys, self.log = tuple(keys), log

    async def setup(self, worker):
        await asyncio.get_running_loop().run_in_executor(None, warm_up, self.keys, self.log)


class DaskExecutor:
    """What design_sweep needs of an executor, on Dask's own futures: submit_all(fn, argsets)
    and outcomes(handles), which yields (handle, get) per scene as their tasks finish.

    Scenes go to Dask `batch` at a time, one task per batch (pure=False: computed when
    asked, not taken from Dask's memory), each scene's outcome kept apart in the batch's
    result, so one failing scene fails only its own row. Batches, because a Dask task costs
    milliseconds of scheduler and worker CPU, which on a 2-core machine compete with the
    scenes themselves: 200 scenes of 30 ms on 2 workers ran at 0.65 of the local pool's rate
    one task per scene (bench/bench_sweep.py). batch=None chooses ceil(n / (16 workers)),
    at most 32: some 16 tasks per worker keep the load balanced and the progress fine.
    A batch whose worker dies is run again scene by scene (outcomes): a scene that kills its
    workers fails its own row only."""

    def __init__(self, client, batch: int | None = None):
        if batch is not None and (isinstance(batch, bool) or not isinstance(batch, int)
                                  or batch < 1):
            raise ValueError(f"batch must be an integer >= 1 (scenes per Dask task) or None, "
                             f"got {batch!r}")
        self.client, self.batch = client, batch

    def _batch_size(self, n: int) -> int:
        if self.batch is not None:
            return self.batch
        workers = max(1, len(self.client.scheduler_info().get("workers", {})))
        return max(1, min(32, -(-n // (16 * workers))))

    def submit(self, fn, /, *args, **kwargs):
        return self.client.submit(fn, *args, pure=False, **kwargs)

    def submit_all(self, fn, argsets) -> list:
        argsets = list(argsets)
        if not argsets:
            return []
        size = self._batch_size(len(argsets))
        chunks = [argsets[i:i + size] for i in range(0, len(argsets), size)]
        tasks = self.client.map(_run_batch, [fn] * len(chunks), chunks, pure=False)
        return [_Scene(task, k, fn, args) for task, chunk in zip(tasks, chunks, strict=True)
                for k, args in enumerate(chunk)]

    def outcomes(self, handles):
        """(handle, get) per scene as the tasks finish. A batch of several scenes whose worker
        died (KilledWorker: one of them may kill any worker it runs on) is run again one
        scene per task, so only the scene that kills its workers fails."""
        by_task = {}
        for h in handles:
            by_task.setdefault(h.task.key, []).append((h, h.index))
        pending = distributed.as_completed([hs[0][0].task for hs in by_task.values()],
                                           with_results=True, raise_errors=False)
        for fut, res in pending:
            members = by_task.pop(fut.key)
            if fut.status == "error" and len(members) > 1 and \
                    isinstance(res[1], distributed.KilledWorker):
                for h, _ in members:
                    task = self.client.submit(_run_batch, h.fn, [h.args], pure=False)
                    h.task, h.index = task, 0
                    by_task[task.key] = [(h, 0)]
                    pending.add(task)
                continue
            for h, k in members:
                if fut.status == "error":
                    yield h, functools.partial(_raise, res[1])
                elif fut.status == "cancelled":
                    yield h, functools.partial(_raise, CancelledError(fut.key))
                else:
                    ok, value = res[k]
                    yield h, functools.partial(_identity if ok else _raise, value)

    def shutdown(self, wait: bool = True, **_) -> None:
        """Nothing to do: the client and its cluster belong to the caller."""


class _Scene:
    """One scene of a batch: its task (a Dask future), its place in the task's batch, and
    what it runs (to run it alone if its batch's worker dies)."""

    __slots__ = ("task", "index", "fn", "args")

    def __init__(self, task, index: int, fn, args):
        self.task, self.index, self.fn, self.args = task, index, fn, args

    def cancel(self) -> None:
        self.task.cancel()


def _run_batch(fn, argsets) -> list:
    """What a Dask task runs: fn(*args) for each scene, (True, result) or (False, exception)."""
    out = []
    for args in argsets:
        try:
            out.append((True, fn(*args)))
        except Exception as exc:                    # noqa: BLE001 - the scene's row says it
            out.append((False, exc))
    return out


def _raise(exc):
    raise exc


def _identity(value):
    return value


def local_cluster(n_workers: int, **kwargs):
    """A dask.distributed.LocalCluster of `n_workers` processes of one thread each, their
    nannies configured by LOCAL_CLUSTER_CONFIG (see the module docstring)."""
    import dask
    with dask.config.set(LOCAL_CLUSTER_CONFIG):
        return distributed.LocalCluster(n_workers=n_workers, threads_per_worker=1,
                                        processes=True, **{"dashboard_address": None,
                                                           **kwargs})


def dask_executor(client, scenes, log=None, batch: int | None = None) -> DaskExecutor:
    """A DaskExecutor on `client` whose workers have warmed up for `scenes` (registering the
    plugin waits for the current workers to finish their warm-up); `batch` scenes per Dask
    task (None: chosen from the number of scenes and workers, see DaskExecutor)."""
    executor = DaskExecutor(client, batch)
    client.register_plugin(WarmUp(warm_keys(scenes), log), name=PLUGIN_NAME)
    return executor
