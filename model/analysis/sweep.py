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

Design sweeps (the envelope a designer reads; `conefmu sweep` is the command line over them):
`DesignScene` holds one scene's inputs as given, `scene_grid` makes the cartesian product of
swept values, `design_row` computes one row of the table (`COLUMNS`: inputs, the model the
fidelity plan chose and why, t*, the peaks of F, |w| and the four tension-positive strains with
where and when, T_im/T_1^(w) and the regime, the Wagner breakdown, CPU), and `design_sweep`
runs them on an executor (by default a local `WorkerPool`, in which a dying worker loses only
its scene), appending each finished row to a journal (JSON lines) so that a sweep stopped
anywhere resumes without computing a finished scene again. Every worker loads its tables
once, before its first scene (`warm_up`: the pool's initializer; on Dask the plugin of
model/analysis/cluster.py); the table caches' own counters (`memory_cache_info`) show it.

    scenes = scene_grid({"V": [4, 8, 12], "h": [5e-3, 1e-2]}, DesignScene(n_times=201))
    rows = design_sweep(scenes, journal="out/sweep.journal.jsonl")
    [(r["V"], r["h"], r["model"], r["eps_max"]) for r in rows]
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import os
import socket
import sys
import time
import warnings
from concurrent.futures import CancelledError, Executor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.cone import INPUTS as CONE_INPUTS
from ..core.cone import Cone
from ..core.tables import get_tables, memory_cache_info
from ..core.wetdry import regime, time_ratio
from ..dynamics.motion import FreeDrop
from ..dynamics.wagner import WagnerBreakdown
from ..integrate import DEFAULT_METHOD, DEFAULT_RTOL
from ..results import default_times
from ..solver import W_MAX_POINTS
from .fidelity import FIDELITIES, plan, simulate
from .pool import PoolBroken, WorkerPool

__all__ = ["Scene", "sweep", "run_scene", "ProgressBar", "DEFAULT_WORKERS", "DesignScene",
           "MATERIALS", "COLUMNS", "STRAINS", "scene_grid", "design_row", "failed_row",
           "design_sweep", "warm_up", "warm_keys", "Journal", "collect_rows"]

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


# =================================================================== design sweeps (issue 14)
MATERIALS = {
    # name: E [Pa], rho_s [kg/m^3], nu [1]
    "steel": {"E": 2.1e11, "rho_s": 7850.0, "nu": 0.3},               # the paper's case 2
    "aluminium": {"E": 7.0e10, "rho_s": 2700.0, "nu": 0.33},
    "aluminium-case1": {"E": 1.2e11, "rho_s": 2700.0, "nu": 0.3},     # the paper's case 1
}
STRAINS = ("xx_inner", "xx_outer", "tt_inner", "tt_outer")
# The strain peaks are taken over x/R in [STRAIN_X_MIN, 1] at STRAIN_POINTS points (0.02 R
# apart; a finer grid moves the peaks by < 0.2 %). The vertex region is left out: there the
# membrane strains of the shell equations grow like log(1/x) and do not converge in N (at
# x = 1e-3 R, N = 40 gives 20 % more than N = 20), while on [0.1 R, R] N = 20 and 40 agree
# within 2 %.
STRAIN_X_MIN = 0.1
STRAIN_POINTS = 46
W_POINTS = W_MAX_POINTS         # points over which max |w| is taken (x = 0 to R)
# The plan's "strain" is xx_outer at the gauge x = 0.95 R. The closed-form models have no free
# vibration after t*, where the shell springs back and the dry surface and the hoop direction
# go into tension: at case 2, V = 1.5 m/s, metric "peak" picks the quasi-static model, whose
# F, max |w| and xx_outer peaks are within 0.6 % of the shell's but whose xx_inner and hoop
# tension peaks are 59 % and 94 % low. The row's reason says so.
CLOSED_FORM_CAVEAT = ("; the tolerance does not cover its strain peaks other than xx_outer "
                      "(no free vibration after t*: tension on the dry surface and in the "
                      "hoop direction can be missed)")

DROP_CAVEAT = ("; planned at the constant speed V and run as the free drop (the plan's "
               "error model does not know the body's deceleration)")

_FLOAT_INPUTS = ("h", "beta_deg", "V", "R", "E", "rho_s", "nu", "rho", "drop_mass", "tolerance",
                 "t_end")
_INT_INPUTS = ("n_modes_max", "n_times")


@dataclass(frozen=True)
class DesignScene:
    """One scene of a design sweep, its inputs as given, in the table's units (beta in
    degrees, the rest SI). Nothing is checked here: the worker builds the Cone, so a bad scene
    (beta_deg = 0) becomes a failed row with its cause and the sweep goes on. Numbers are
    stored as float (n_modes_max, n_times as int) so that 12 and 12.0 are the same scene.

    `scene_id` hashes the inputs that are not None: an optional input added later with
    default None (as `drop_mass`) leaves the ids, and so the journals, of existing sweeps
    unchanged."""
    # the cone's inputs (model.core.cone.INPUTS, beta in degrees), with Cone's defaults (the
    # paper's case 2)
    h: float = Cone.h
    beta_deg: float = math.degrees(Cone.beta)
    V: float = Cone.V
    R: float = Cone.R
    E: float = Cone.E
    rho_s: float = Cone.rho_s
    nu: float = Cone.nu
    rho: float = Cone.rho
    drop_mass: float | None = None
    """mass of a dropped body, frame and shell [kg] (model.FreeDrop, g = 9.81 m/s2, speed V
    at contact); None: the paper's constant speed V"""
    material: str = ""
    """name of the material (MATERIALS), "" when given by E, rho_s, nu"""
    fidelity: str = "auto"
    """"auto" (model.plan chooses) or a model: rigid, quasistatic, plate, shell"""
    tolerance: float = 0.05
    """relative error allowed with fidelity auto (docs/fidelity.md)"""
    metric: str = "history"
    """the plan's error measure: "history" or "peak" """
    n_modes_max: int = 20
    """the most modes the plan may use (the reference's N), or N of a fixed fidelity"""
    t_end: float | None = None
    """end time [s]; None: 3 T_sc, the horizon of the plan's error definition"""
    n_times: int = 601
    """output times in [0, t_end], over which the peaks are taken"""

    def __post_init__(self):
        for name in _FLOAT_INPUTS + _INT_INPUTS:
            value = getattr(self, name)
            if value is None or isinstance(value, bool):
                continue
            try:
                value = int(value) if name in _INT_INPUTS and float(value) == int(value) \
                    else float(value)
            except (TypeError, ValueError, OverflowError):
                continue                        # left as given: the worker reports it
            object.__setattr__(self, name, value)

    @property
    def scene_id(self) -> str:
        items = {k: v for k, v in dataclasses.asdict(self).items() if v is not None}
        text = json.dumps(items, sort_keys=True, default=repr)
        return hashlib.sha1(text.encode()).hexdigest()[:16]

    def cone(self) -> Cone:
        """The model.Cone of the scene (raises ValueError or TypeError for a bad input)."""
        if isinstance(self.beta_deg, bool) or not isinstance(self.beta_deg, (int, float)):
            raise TypeError(f"beta_deg must be a number of degrees, got {self.beta_deg!r}")
        return Cone(h=self.h, beta=math.radians(self.beta_deg), V=self.V, R=self.R, E=self.E,
                    rho_s=self.rho_s, nu=self.nu, rho=self.rho)

    def inputs(self) -> dict:
        return {"scene_id": self.scene_id, **dataclasses.asdict(self)}


_INPUT_COLUMNS = tuple(
    # (name, type, unit, meaning), in the order of DesignScene's fields: the cone's inputs
    # (model.core.cone.INPUTS, beta in degrees), then the scene's own
    ("beta_deg", "float", "deg", text) if name == "beta" else (name, "float", unit, text)
    for name, unit, text, _ in CONE_INPUTS) + (
    ("drop_mass", "float", "kg", "mass of a free-dropped body (g = 9.81, speed V at contact); "
     "empty: constant speed V"),
    ("material", "str", "", "material name (MATERIALS), empty if given by E, rho_s, nu"),
    ("fidelity", "str", "", "auto (the plan chooses) or the model asked for"),
    ("tolerance", "float", "1", "relative error allowed with fidelity auto"),
    ("metric", "str", "", "the plan's error measure: history or peak"),
    ("n_modes_max", "int", "", "most modes the plan may use; N of a fixed fidelity"),
    ("t_end", "float", "s", "end time as given (empty: 3 T_sc)"),
    ("n_times", "int", "", "output times over which the peaks are taken"),
)

INPUTS = tuple(f.name for f in dataclasses.fields(DesignScene))
if INPUTS != tuple(c[0] for c in _INPUT_COLUMNS):
    raise ImportError("_INPUT_COLUMNS must list DesignScene's fields in order")


def _columns():
    """(name, type, unit, meaning) of every column of a design sweep's table."""
    c = [("index", "int", "", "position of the scene in the sweep"),
         ("scene_id", "str", "", "hash of the inputs: the key of --resume")]
    c += list(_INPUT_COLUMNS)
    c += [
        ("status", "str", "", "ok, breakdown (Wagner condition failed) or failed"),
        ("message", "str", "", "the cause of a breakdown or failure; warnings"),
        ("model", "str", "", "model run: rigid, quasistatic, plate or shell"),
        ("n_modes", "int", "", "modes N of the run"),
        ("method", "str", "", "integrator (closed-form for rigid and quasistatic)"),
        ("solver_rtol", "float", "1", "the integrator's relative tolerance"),
        ("predicted_error", "float", "1", "the plan's predicted error (fidelity auto)"),
        ("meets_tolerance", "bool", "", "the plan found a model within the tolerance"),
        ("reason", "str", "", "why this model (the plan's reason)"),
        ("time_ratio", "float", "1", "T_im / T_1^(w): wetting time over first wet period"),
        ("regime", "str", "", "impulsive (< 1), dynamic, quasi-static (> 2)"),
        ("t_star", "float", "s", "end of the impact stage (empty: beyond t_end)"),
        ("F_max", "float", "N", "largest hydrodynamic force (upward positive)"),
        ("t_F_max", "float", "s", "when F_max occurs"),
        ("w_max", "float", "m", "largest |w| over the shell and the output times"),
        ("x_w_max", "float", "m", "where w_max occurs (distance from the vertex)"),
        ("t_w_max", "float", "s", "when w_max occurs"),
        ("V_end", "float", "m/s", "body speed at t_end (drop_mass given; else V)"),
        ("acc_min", "float", "m/s2", "largest deceleration of the body, most negative dV/dt "
         "(drop_mass given; else 0)"),
    ]
    for name in STRAINS:
        surface, direction = name.split("_")[1], name.split("_")[0]
        c += [(f"eps_{name}", "float", "1",
               f"largest tension-positive {'meridional' if direction == 'xx' else 'hoop'} "
               f"strain on the {surface} ({'dry' if surface == 'inner' else 'wetted'}) "
               f"surface, x in [{STRAIN_X_MIN:g} R, R]"),
              (f"x_eps_{name}", "float", "m", f"where eps_{name} occurs"),
              (f"t_eps_{name}", "float", "s", f"when eps_{name} occurs")]
    c += [
        ("eps_max", "float", "1", "the largest of the four strain peaks"),
        ("eps_max_at", "str", "", "which of them (xx_inner, xx_outer, tt_inner, tt_outer)"),
        ("breakdown_a", "float", "m", "wetted radius where the Wagner condition failed"),
        ("breakdown_t", "float", "s", "time when the Wagner condition failed"),
        ("cpu_s", "float", "s", "CPU time of the scene in its worker's thread"),
        ("worker", "str", "", "host:pid of the worker process"),
    ]
    return tuple(c)


COLUMNS = _columns()
COLUMN_NAMES = tuple(c[0] for c in COLUMNS)
MACHINE_COLUMNS = ("cpu_s", "worker")    # measurements of the run, not results of the scene


def _blank_row(scene) -> dict:
    row = dict.fromkeys(COLUMN_NAMES)
    row.pop("index")
    if isinstance(scene, DesignScene):
        row.update(scene.inputs())
    row["message"] = ""
    return row


def failed_row(scene, cause: str) -> dict:
    """The row of a scene whose worker gave no row (it died, or the executor failed)."""
    row = _blank_row(scene)
    row.update(status="failed", message=cause, cpu_s=None)
    return row


def _peak(values, t, x):
    """(largest value, its x, its t) of a (T, X) field; x and t None if it is 0 everywhere."""
    k = int(np.argmax(values))
    i, j = np.unravel_index(k, values.shape)
    top = float(values[i, j])
    if top == 0.0 and not np.any(values):
        return 0.0, None, None
    return top, float(x[j]), float(t[i])


def _fill(scene: DesignScene, row: dict) -> None:
    cone = scene.cone()
    n_max = scene.n_modes_max
    ratio = time_ratio(cone, n_max)
    row.update(time_ratio=ratio, regime=regime(ratio))
    t_eval = default_times(cone, scene.t_end, scene.n_times)
    if scene.fidelity == "auto":
        chosen = plan(cone, rtol=scene.tolerance, n_modes_max=n_max, metric=scene.metric)
        row.update(model=chosen.model, n_modes=chosen.n_modes, method=chosen.method,
                   solver_rtol=chosen.solver_rtol, predicted_error=chosen.predicted_error,
                   meets_tolerance=chosen.meets_tolerance, reason=chosen.reason)
    else:
        if scene.fidelity not in FIDELITIES:
            raise ValueError(f"fidelity must be one of {FIDELITIES}, got {scene.fidelity!r}")
        chosen = scene.fidelity
        closed = chosen in ("rigid", "quasistatic")
        row.update(model=chosen, n_modes=n_max,
                   method="closed-form" if closed else DEFAULT_METHOD,
                   solver_rtol=None if closed else DEFAULT_RTOL,
                   reason=f"fidelity {chosen} given")
    if row["model"] in ("rigid", "quasistatic"):
        row["reason"] += CLOSED_FORM_CAVEAT
    motion = {}
    if scene.drop_mass is not None:
        motion = {"motion": FreeDrop(scene.drop_mass)}
        if scene.fidelity == "auto":          # the plan knows the constant speed only
            row["reason"] += DROP_CAVEAT
    res = simulate(cone, n_modes=n_max, t_eval=t_eval, fidelity=chosen,
                   tolerance=scene.tolerance, metric=scene.metric, **motion)
    t = res.t
    row.update(V_end=float(res.V[-1]), acc_min=float(res.acc.min()))
    i = int(np.argmax(res.F))
    row.update(t_star=res.t_star, F_max=float(res.F[i]), t_F_max=float(t[i]),
               method=res.solver.method)
    x_w = np.linspace(0.0, cone.R, W_POINTS)
    row["w_max"], row["x_w_max"], row["t_w_max"] = _peak(np.abs(res.w(x_w)), t, x_w)
    x_e = np.linspace(STRAIN_X_MIN, 1.0, STRAIN_POINTS) * cone.R
    strains = res.strains(x_e)
    best = None
    for name in STRAINS:
        peak = _peak(strains[name], t, x_e)
        row[f"eps_{name}"], row[f"x_eps_{name}"], row[f"t_eps_{name}"] = peak
        if best is None or peak[0] > row[f"eps_{best}"]:
            best = name
    row["eps_max"] = row[f"eps_{best}"]
    row["eps_max_at"] = None if row[f"x_eps_{best}"] is None else best      # None: b = 0


def design_row(scene: DesignScene) -> dict:
    """One row of a design sweep (COLUMNS, without index), in SI units with beta in degrees:
    the plan (fidelity auto) or the given model, then `simulate` at n_times output times up to
    t_end (3 T_sc by default). A Wagner breakdown gives status "breakdown" with where and
    when; any other error (a bad input such as beta_deg = 0, a failed integration) status
    "failed" with its cause; warnings go to `message`. Never raises for a scene. cpu_s is
    the CPU time of the thread that ran it (time.thread_time: on a Dask worker, whose event
    loop and profiler threads run beside it, the process's CPU time is 1.8x as much; the
    workers' BLAS runs one thread, in this one)."""
    t0 = time.thread_time()
    row = _blank_row(scene)
    row["status"] = "ok"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            if not isinstance(scene, DesignScene):
                raise TypeError(f"scene must be a DesignScene, got {type(scene).__name__}")
            _fill(scene, row)
        except WagnerBreakdown as exc:
            row.update(status="breakdown", message=str(exc))
            R, beta, V = scene.R, math.radians(scene.beta_deg), scene.V
            row["breakdown_a"] = None if exc.a is None else float(exc.a) * R
            row["breakdown_t"] = None if exc.t is None else float(exc.t) * R * math.sin(beta) / V
        except Exception as exc:                 # noqa: BLE001 - one failed row, not a stop
            row.update(status="failed", message=f"{type(exc).__name__}: {exc}")
    notes = list(dict.fromkeys(f"warning: {w.message}" for w in caught))
    if notes:
        row["message"] = "; ".join(([row["message"]] if row["message"] else []) + notes)
    for k, v in row.items():
        if isinstance(v, (float, np.floating)) and not math.isfinite(v):
            row[k] = None                        # NaN/inf: not a number the table can hold
        elif isinstance(v, np.generic):
            row[k] = v.item()
    row["cpu_s"] = time.thread_time() - t0
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    return row


# ------------------------------------------------------------------------ scene grids
def scene_grid(axes: dict, base: DesignScene | None = None) -> list:
    """The cartesian product of the swept values `axes` ({input name: values}, the first axis
    varying slowest) on top of `base`. "material" takes names of MATERIALS and sets E, rho_s
    and nu (not to be swept with them)."""
    base = DesignScene() if base is None else base
    names = list(axes)
    for name in names:
        if name not in INPUTS:
            raise ValueError(f"cannot sweep {name!r}: the inputs are {INPUTS}")
        if len(axes[name]) == 0:
            raise ValueError(f"axis {name!r} has no values")
    if "material" in names and {"E", "rho_s", "nu"} & set(names):
        raise ValueError("sweep material or E/rho_s/nu, not both")
    for m in axes.get("material", ()):
        if m not in MATERIALS:
            raise ValueError(f"unknown material {m!r}; known: {', '.join(MATERIALS)}")
    scenes = []
    for values in itertools.product(*(axes[n] for n in names)):
        changes = dict(zip(names, values, strict=True))
        if "material" in changes:
            changes.update(MATERIALS[changes["material"]])
        scenes.append(dataclasses.replace(base, **changes))
    return scenes


# -------------------------------------------------------------------- worker warm-up
def warm_keys(scenes) -> tuple:
    """The (nu, n_modes_max) pairs of the scenes (what their tables depend on)."""
    keys = set()
    for s in scenes:
        if isinstance(s.nu, float) and isinstance(s.n_modes_max, int):
            keys.add((s.nu, s.n_modes_max))
    return tuple(sorted(keys))


def _log(path, event: str, **fields) -> None:
    """One JSON line appended to the workers' log (one write in append mode, so the lines of
    several processes do not mix)."""
    if not path:
        return
    entry = {"time": time.time(), "host": socket.gethostname(), "pid": os.getpid(),
             "event": event, **fields}
    try:
        with open(path, "a", encoding="utf-8") as fh:
            fh.write(json.dumps(entry) + "\n")
    except OSError:
        pass                    # a diagnostic: it never fails a scene


def warm_up(keys, log=None) -> None:
    """Load or build, in this process, what the scenes of `keys` (warm_keys) need before the
    first of them runs: the compiled kernel, the tables of every N the plan may try, the
    plan's operators and the strain and deflection grids at n_modes_max. A key that cannot be
    warmed (a bad nu) is skipped: its scenes report the error themselves."""
    from ..integrate import kernel
    kernel.lib()
    for nu, n_max in keys:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                plan(Cone(nu=nu), n_modes_max=n_max)
                tables = get_tables(n_max, nu)
                tables.mode_integrals(np.linspace(STRAIN_X_MIN, 1.0, STRAIN_POINTS))
                tables.psi(np.linspace(0.0, 1.0, W_POINTS))
        except (ValueError, TypeError, ArithmeticError):
            continue
    _log(log, "warmup", tables=memory_cache_info()["tables"])


def _compute(run, scene, log):
    """What a worker runs for a scene: `run(scene)` between two lines of the log."""
    _log(log, "start", scene_id=scene.scene_id)
    row = run(scene)
    _log(log, "end", scene_id=scene.scene_id, status=row.get("status"),
         cpu_s=row.get("cpu_s"), tables=memory_cache_info()["tables"])
    return row


# ---------------------------------------------------------------------------- journal
class Journal:
    """A design sweep's record: one JSON line per finished scene, appended and flushed as
    each finishes, so a sweep stopped anywhere (SIGTERM, SIGKILL, a power cut after the
    flush) keeps every finished row. A last line cut short by a kill is dropped on reading.
    `lock()` takes an exclusive lock on the file (POSIX), so two sweeps cannot write one
    journal at once."""

    def __init__(self, path):
        self.path = Path(path)
        self._fh = None

    def exists(self) -> bool:
        return self.path.exists() and self.path.stat().st_size > 0

    def lock(self) -> None:
        """Open the journal for appending and lock it; BlockingIOError names the file if
        another process holds it."""
        if self._fh is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = open(self.path, "a", encoding="utf-8")
        try:
            import fcntl
        except ImportError:                         # Windows: no advisory locks here
            return
        try:
            fcntl.flock(self._fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self.close()
            raise BlockingIOError(f"{self.path} is being written by another sweep") from None

    def read(self) -> dict:
        """{scene_id: row} of the journal, the last row of a scene winning; cuts a partial
        last line off the file so that appending goes on cleanly."""
        if not self.path.exists():
            return {}
        data = self.path.read_bytes()
        end = data.rfind(b"\n") + 1
        if end < len(data):
            with open(self.path, "r+b") as fh:
                fh.truncate(end)
        rows = {}
        for line in data[:end].splitlines():
            try:
                row = json.loads(line)
            except ValueError:
                continue
            if isinstance(row, dict) and "scene_id" in row:
                rows[row["scene_id"]] = row
        return rows

    def append(self, row: dict) -> None:
        if self._fh is None:
            self.lock()
        self._fh.write(json.dumps(row, allow_nan=False) + "\n")
        self._fh.flush()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def collect_rows(scenes, rows: dict) -> list:
    """The rows of `scenes` found in `rows` ({scene_id: row}), in the order of the scenes,
    with their index (scenes not finished are left out)."""
    out = []
    for i, s in enumerate(scenes):
        row = rows.get(s.scene_id)
        if row is not None:
            out.append({"index": i, **{k: row.get(k) for k in COLUMN_NAMES if k != "index"}})
    return out


# ------------------------------------------------------------------------------ runner
def design_sweep(scenes, executor: Executor | None = None, workers: int = DEFAULT_WORKERS,
                 journal=None, resume: bool = False, retry_failed: bool = False, log=None,
                 on_row=None, run=None) -> list:
    """The rows of `scenes` (DesignScene), computed on `executor`, in the order of the scenes.

    executor: any concurrent.futures.Executor, or an object with submit_all(fn, argsets) and
    outcomes(futures) -> (future, get) as they finish (model.analysis.cluster.dask_executor's,
    on a Dask client, after registering the warm-up); default a WorkerPool of `workers`
    processes, each warmed up (warm_up) before its first scene, shut down here.
    journal: a file (JSON lines) to which every finished row is appended at once; an existing
    one is an error unless `resume`, which reuses its rows (a scene of the journal is not
    computed again; with `retry_failed` those of status "failed" are). Scenes with the same
    inputs are computed once. log: a file to which the workers append one line as they start
    and finish each scene (with their pid and how many tables they hold).
    on_row(row): called in this process as each row comes in (progress).
    run: the function of a scene (default design_row; module-level, picklable).

    A scene whose worker died or whose executor failed on it is a row of status "failed"
    with the cause; a pool that cannot start its workers (PoolBroken) stops the sweep. On
    KeyboardInterrupt or SystemExit the pending scenes are cancelled, an own pool is
    terminated and the exception goes on: the journal holds what was finished."""
    scenes = list(scenes)
    for s in scenes:
        if not isinstance(s, DesignScene):
            raise TypeError(f"scenes must be DesignScene objects, got {type(s).__name__}")
    run = design_row if run is None else run
    book = None if journal is None else Journal(journal)
    if book is not None and book.exists() and not resume:
        raise FileExistsError(f"{book.path} holds the rows of an earlier sweep: resume it, "
                              "or remove the file to start again")
    done, futures, own = {}, {}, False
    try:
        if book is not None:
            book.lock()
            if resume:
                done = book.read()
                if retry_failed:
                    done = {k: r for k, r in done.items() if r.get("status") != "failed"}
        todo = {}
        for s in scenes:
            if s.scene_id not in done:
                todo.setdefault(s.scene_id, s)
        if executor is None and todo:
            executor, own = WorkerPool(workers, initializer=warm_up,
                                       initargs=(warm_keys(todo.values()), log)), True
        submit_all = getattr(executor, "submit_all", None)
        if submit_all is not None:
            submitted = submit_all(_compute, [(run, s, log) for s in todo.values()])
        else:
            submitted = [executor.submit(_compute, run, s, log) for s in todo.values()]
        futures = dict(zip(submitted, todo, strict=True))
        outcomes = getattr(executor, "outcomes", None)
        pairs = outcomes(futures) if outcomes is not None else \
            ((f, f.result) for f in as_completed(futures))
        for fut, get in pairs:
            key = futures[fut]
            try:
                row = get()
            except CancelledError:
                continue
            except PoolBroken:
                raise                               # the pool's fault, not the scene's
            except Exception as exc:                # noqa: BLE001 - the scene's row says it
                row = failed_row(todo[key], f"{type(exc).__name__}: {exc}")
            done[key] = row
            if book is not None:
                book.append(row)
            if on_row is not None:
                on_row(row)
    except BaseException:
        for fut in futures:
            fut.cancel()
        if own:
            executor.terminate()
            own = False
        raise
    finally:
        if own:
            executor.shutdown(wait=True)
        if book is not None:
            book.close()
    return collect_rows(scenes, done)
