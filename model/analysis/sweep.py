"""Many scenes at once: `sweep(scenes, run=...)` on any `concurrent.futures.Executor`.

    import model
    from model import sweep, Scene

    scenes = [Scene(model.Cone.case2(V=v), {"n_modes": 20}) for v in (2, 4, 6, 8, 12)]
    results = sweep(scenes)                 # local process pool, 2 workers, progress bar
    [r["w_peak"] for r in results]          # in the order of `scenes`

Scenes and results cross process boundaries, so they must be picklable, and `run` must be a
module-level function (not a lambda or a closure). `run_scene` (the default) takes a `Scene`
(or a bare `Cone`) and returns a small dict of histories and peaks, not the `Result` object,
which holds the solver and its tables. Failures of the physics (`WagnerBreakdown`,
`SolverError`, any `ArithmeticError`) are returned as {"status": "breakdown" | "failed", ...}
so one bad scene does not stop a sweep of thousands; other exceptions (bad inputs, bugs)
propagate unless `errors="return"`.

On a cluster, any executor works; with Dask (not a dependency of conefmu):

    from dask.distributed import Client
    client = Client("tcp://scheduler:8786")      # or Client() for a local cluster
    results = sweep(scenes, executor=client.get_executor())

The Dask workers need `model` importable (install conefmu on them, or
`client.upload_file` a wheel). The table cache is per machine (model/cache.py): each worker
builds or loads its tables once per process. An executor you pass is not shut down.
"""

from __future__ import annotations

import math
import sys
import time
from concurrent.futures import Executor, as_completed
from dataclasses import dataclass, field

import numpy as np

from ..core.cone import Cone
from ..dynamics.wagner import WagnerBreakdown
from ..results import default_times
from .fidelity import simulate

__all__ = ["Scene", "sweep", "run_scene", "ProgressBar", "DEFAULT_WORKERS"]

DEFAULT_WORKERS = 2
GAUGE_X_REL = 0.95


@dataclass(frozen=True)
class Scene:
    """A cone and the options of one run (`simulate` keywords such as n_modes, method, model,
    rtol, da, fidelity, tolerance, t_end, n_times); `tag` is carried through untouched."""
    cone: Cone
    options: dict = field(default_factory=dict)
    tag: object = None


class ProgressBar:
    """A one-line text progress bar on a stream (stderr by default); no dependencies."""

    def __init__(self, total: int, label: str = "sweep", stream=None, width: int = 30,
                 enabled: bool = True, min_interval: float = 0.2):
        self.total, self.label, self.width = total, label, width
        self.stream = sys.stderr if stream is None else stream
        self.enabled = enabled
        self.done = 0
        self.failed = 0
        self.start = time.perf_counter()
        self._last = -math.inf
        self.min_interval = min_interval
        self._draw(force=True)

    def update(self, n: int = 1, failed: int = 0) -> None:
        self.done += n
        self.failed += failed
        self._draw(force=self.done >= self.total)

    def _draw(self, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if not force and now - self._last < self.min_interval:
            return
        self._last = now
        frac = self.done / self.total if self.total else 1.0
        fill = int(round(self.width * frac))
        elapsed = now - self.start
        eta = elapsed / self.done * (self.total - self.done) if self.done else math.nan
        eta_txt = f" eta {eta:5.0f} s" if math.isfinite(eta) and self.done < self.total else ""
        fail_txt = f" ({self.failed} failed)" if self.failed else ""
        self.stream.write(f"\r{self.label} [{'#' * fill}{'.' * (self.width - fill)}] "
                          f"{self.done}/{self.total}{fail_txt} {elapsed:6.1f} s{eta_txt}   ")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            if self.done < self.total:
                self._draw(force=True)
            self.stream.write("\n")
            self.stream.flush()


def _failed(result) -> bool:
    return isinstance(result, BaseException) or (
        isinstance(result, dict) and result.get("status", "ok") != "ok")


def sweep(scenes, run=None, executor: Executor | None = None, progress: bool = True,
          max_workers: int = DEFAULT_WORKERS, errors: str = "raise", label: str = "sweep",
          stream=None) -> list:
    """[run(scene) for scene in scenes], computed on `executor`, results in the input order.

    run: a picklable (module-level) function of one scene; default `run_scene`.
    executor: any concurrent.futures.Executor (ThreadPoolExecutor, ProcessPoolExecutor, a
    Dask `Client.get_executor()`, ...); default a local ProcessPoolExecutor with
    `max_workers` processes, created and shut down here.
    progress: draw a text progress bar on `stream` (stderr by default).
    errors: "raise" re-raises the first exception of a run (after cancelling the rest);
    "return" puts the exception object in its place in the result list.
    """
    if errors not in ("raise", "return"):
        raise ValueError(f"errors must be 'raise' or 'return', got {errors!r}")
    scenes = list(scenes)
    run = run_scene if run is None else run
    if not callable(run):
        raise TypeError(f"run must be callable, got {type(run).__name__}")
    own = executor is None
    if own:
        max_workers = int(max_workers)
        if max_workers < 1:
            raise ValueError(f"max_workers must be >= 1, got {max_workers}")
        from concurrent.futures import ProcessPoolExecutor    # multiprocessing: only if used
        executor = ProcessPoolExecutor(max_workers=max_workers)
    bar = ProgressBar(len(scenes), label=label, stream=stream, enabled=progress)
    results: list = [None] * len(scenes)
    futures = {}
    try:
        futures = {executor.submit(run, scene): i for i, scene in enumerate(scenes)}
        for fut in as_completed(futures):
            i = futures[fut]
            try:
                results[i] = fut.result()
            except Exception as exc:            # noqa: BLE001 - reported per scene
                if errors == "raise":
                    for other in futures:
                        other.cancel()
                    raise
                results[i] = exc
            bar.update(failed=int(_failed(results[i])))
    finally:
        bar.close()
        if own:
            executor.shutdown(wait=True, cancel_futures=True)
    return results


# ------------------------------------------------------------------ default run
def run_scene(scene) -> dict:
    """Run one scene with `simulate` and return its histories and peaks (SI units).

    Keys: status ("ok", "breakdown", "failed"), message, cpu [s] (process time of the run),
    t, F, w_max, strain (xx_outer at the gauge x = 0.95 R unless options give gauge_x),
    stage, t_star, peaks F_peak, w_peak, strain_peak, n_steps, model, method, n_modes, and,
    for fidelity="auto", the plan."""
    if isinstance(scene, Cone):
        scene = Scene(scene)
    cone, options = scene.cone, dict(scene.options)
    gauge_x = options.pop("gauge_x", GAUGE_X_REL * cone.R)
    strain_name = options.pop("strain", "xx_outer")
    n_times = options.pop("n_times", 601)
    if "t_eval" not in options:
        options["t_eval"] = default_times(cone, options.get("t_end"), n_times)
    out = {"status": "ok", "message": "", "tag": scene.tag}
    t0 = time.process_time()
    try:
        res = simulate(cone, **options)
        w = res.w_max()
        e = res.strains([gauge_x])[strain_name][:, 0]
    except WagnerBreakdown as exc:
        out.update(status="breakdown", message=str(exc), cpu=time.process_time() - t0)
        return out
    except ArithmeticError as exc:
        out.update(status="failed", message=f"{type(exc).__name__}: {exc}",
                   cpu=time.process_time() - t0)
        return out
    t_star = res.t_star
    if t_star is None and res.solver.closed_form:
        t_star = math.pi / 4 * cone.T_sc            # rigid-cone wetting time
    out.update(cpu=time.process_time() - t0, t=res.t, F=res.F, w_max=w, strain=e,
               stage=res.stage, t_star=t_star, F_peak=float(np.abs(res.F).max()),
               w_peak=float(w.max()), strain_peak=float(np.abs(e).max()),
               n_steps=res.solver.nsteps, model=res.solver.model, method=res.solver.method,
               n_modes=res.n_modes, plan=getattr(res, "plan", None))
    return out
