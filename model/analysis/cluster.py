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

A worker that dies (its nanny restarts it) loses only its scene: Dask runs the scene again on
another worker, up to `distributed.scheduler.allowed-failures` times (3 by default), then its
future raises KilledWorker and design_sweep records the scene as failed with that cause. A
scene queued on the dying worker behind it (worker-saturation 1.1 queues one per worker of
one thread) counts a failure too and runs again elsewhere.
Dask's nanny starts its workers with MALLOC_TRIM_THRESHOLD_=65536 (to hand freed memory back
to the system), which also turns off glibc's adaptive mmap threshold: every array of a scene
above 128 kB is then mapped and unmapped again, and the same 100 scenes took 4.5 s of CPU
instead of 3.3 s on the local pool with that one variable set (two runs each). `local_cluster`
starts its workers without it (LOCAL_CLUSTER_CONFIG); a cluster of your own takes the same
setting: distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_ = None.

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
LOCAL_CLUSTER_CONFIG = {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}


class WarmUp(WorkerPlugin):
    """Runs warm_up(keys, log) once in each worker process, off its event loop (loading
    tables can take seconds, and a blocked loop misses the scheduler's heartbeats)."""

    def __init__(self, keys, log=None):
        self.keys, self.log = tuple(keys), log

    async def setup(self, worker):
        await asyncio.get_running_loop().run_in_executor(None, warm_up, self.keys, self.log)


class DaskExecutor:
    """What design_sweep needs of an executor, on Dask's own futures: submit_all(fn, argsets)
    (client.map, pure=False: every scene a task of its own, computed when asked, not taken
    from Dask's memory) and outcomes(futures), which yields (future, get) as they finish,
    their results gathered in batches (distributed.as_completed with_results)."""

    def __init__(self, client):
        self.client = client

    def submit(self, fn, /, *args, **kwargs):
        return self.client.submit(fn, *args, pure=False, **kwargs)

    def submit_all(self, fn, argsets) -> list:
        argsets = list(argsets)
        if not argsets:
            return []
        return self.client.map(fn, *zip(*argsets, strict=True), pure=False)

    @staticmethod
    def outcomes(futures):
        for fut, res in distributed.as_completed(list(futures), with_results=True,
                                                 raise_errors=False):
            if fut.status == "error":
                yield fut, functools.partial(_raise, res[1])
            elif fut.status == "cancelled":
                yield fut, functools.partial(_raise, CancelledError(fut.key))
            else:
                yield fut, functools.partial(_identity, res)

    def shutdown(self, wait: bool = True, **_) -> None:
        """Nothing to do: the client and its cluster belong to the caller."""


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


def dask_executor(client, scenes, log=None) -> DaskExecutor:
    """A DaskExecutor on `client` whose workers have warmed up for `scenes` (registering the
    plugin waits for the current workers to finish their warm-up)."""
    client.register_plugin(WarmUp(warm_keys(scenes), log), name=PLUGIN_NAME)
    return DaskExecutor(client)
