"""`conefmu sweep`: a design envelope, one row per scene (model.analysis.sweep.design_sweep).

    conefmu sweep --V 4:16:13 --h 5e-3:2e-2:7 --beta-deg 6,8,10 [--material steel,aluminium]
                  [--fidelity auto --tolerance 0.05] [--out out/sweep.csv | FILE.parquet]
                  [--resume] [--workers 2 | --dask-local N | --scheduler tcp://HOST:8786]
                  [--plot DIR --allowable-strain 1.5e-3]
    conefmu sweep --scenes scenes.csv ...

A swept input takes a value, a list `a,b,c` or a range `start:stop:count` (evenly spaced;
`start:stop:count:log` geometrically); the first two swept inputs, in the order given, are the
axes of the maps. --scenes reads the scenes from a CSV whose columns are inputs of the table
(units in brackets are ignored, so a sweep's own table can be read back); the options give
the inputs it leaves out. Every finished row goes at once to the journal
(FILE.journal.jsonl), and the table (CSV, or Parquet for .parquet) is rewritten from it every
few seconds and at the end: --resume goes on with an interrupted sweep, or extends a finished
one, without computing a finished scene again. The columns and their units are in the README
and in model.analysis.sweep.COLUMNS.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import dataclasses
import csv
import math
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np

import model
from model.analysis import sweep as ms
from model.analysis.fidelity import FIDELITIES, METRICS

from ._common import _CONE_OPTIONS, CliError, positive_int

__all__ = ["add_arguments", "run", "parse_values", "read_scenes", "write_table", "HELP"]

HELP = ("sweep scenes (a grid or a CSV) with the fidelity plan: one row per scene with the "
        "peaks, the model chosen, the regime and any breakdown (CSV or Parquet); resumable; "
        "on Dask with --dask-local/--scheduler; --plot DIR for the envelope maps")

_AXES = tuple(
    # (flag, DesignScene field, unit, help): the cone's options (beta in degrees), the drop
    (flag, "beta_deg" if field == "beta" else field, unit, text)
    for flag, field, unit, text in _CONE_OPTIONS) + (
    ("--drop-mass", "drop_mass", "kg", "free drop of a body of this mass (frame and shell, "
     "g = 9.81 m/s2) reaching the water at --V"),
)
_FLAGS = {field: flag for flag, field, _, _ in _AXES} | {"material": "--material"}
TABLE_EVERY = 10.0            # seconds between rewrites of the table while the sweep runs


class _Axis(argparse.Action):
    """Stores the option's text and remembers the order in which the axes were given."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, values)
        order = getattr(namespace, "axis_order", None) or []
        namespace.axis_order = [n for n in order if n != self.dest] + [self.dest]


def _default_text(value) -> str:
    return "none: the constant speed --V" if value is None else f"{value:g}"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    base = ms.DesignScene()
    scenes = parser.add_argument_group(
        "scenes (defaults: the paper's case 2, steel); each input a value, a list a,b,c or a "
        "range start:stop:count[:log]")
    for flag, field, unit, text in _AXES:
        scenes.add_argument(flag, dest=field, action=_Axis, default=None, metavar="VALUES",
                            help=f"{text} [{unit}] (default "
                                 f"{_default_text(getattr(base, field))})")
    scenes.add_argument("--material", action=_Axis, default=None, metavar="NAMES",
                        help=f"material(s) by name, setting E, rho_s and nu: "
                             f"{', '.join(ms.MATERIALS)}")
    scenes.add_argument("--scenes", metavar="FILE.csv",
                        help="read the scenes from a CSV (columns: inputs of the table, e.g. "
                             "h, beta_deg, V, material); the options above fill the others")
    fid = parser.add_argument_group("model")
    fid.add_argument("--fidelity", choices=FIDELITIES, default="auto",
                     help="auto (default): the fidelity plan picks the cheapest model within "
                          "--tolerance for each scene; or one model for all")
    fid.add_argument("--tolerance", type=float, default=0.05,
                     help="relative error allowed with --fidelity auto (default 0.05)")
    fid.add_argument("--metric", choices=METRICS, default="history",
                     help="the plan's error measure: history (default, the whole histories) "
                          "or peak (cheaper: the peaks of F, max |w| and xx_outer only)")
    fid.add_argument("--n-modes", type=positive_int, default=20, metavar="N",
                     help="the most modes the plan may use, or N of a fixed model (default 20)")
    fid.add_argument("--t-end", type=float, default=None, metavar="T",
                     help="end time [s] (default 3 T_sc of each scene)")
    fid.add_argument("--n-times", type=positive_int, default=601, metavar="K",
                     help="output times over which the peaks are taken (default 601)")
    where = parser.add_argument_group("where to run (one of)")
    ex = where.add_mutually_exclusive_group()
    ex.add_argument("--workers", type=positive_int, default=ms.DEFAULT_WORKERS, metavar="N",
                    help=f"local worker processes (default {ms.DEFAULT_WORKERS})")
    ex.add_argument("--dask-local", type=positive_int, metavar="N",
                    help="a dask.distributed LocalCluster of N worker processes "
                         "(pip install 'conefmu[dask]')")
    ex.add_argument("--scheduler", metavar="ADDRESS",
                    help="the Dask scheduler of a running cluster, e.g. tcp://HOST:8786")
    where.add_argument("--batch", type=positive_int, metavar="N",
                       help="scenes per Dask task (default: scenes / (16 x workers), at "
                            "most 32; a task costs the scheduler milliseconds)")
    out = parser.add_argument_group("output")
    out.add_argument("--out", default="out/sweep.csv", metavar="FILE",
                     help="the table: CSV, or Parquet if FILE ends in .parquet (needs "
                          "pyarrow) (default out/sweep.csv)")
    out.add_argument("--journal", metavar="FILE",
                     help="the journal of finished rows (default FILE.journal.jsonl)")
    out.add_argument("--resume", action="store_true",
                     help="go on with the journal's sweep: its scenes are not computed again")
    out.add_argument("--retry-failed", action="store_true",
                     help="with --resume, compute again the scenes recorded as failed")
    out.add_argument("--log", metavar="FILE",
                     help="the workers append a JSON line as they start and end each scene")
    out.add_argument("--plot", metavar="DIR",
                     help="draw the envelope maps (PNG) into DIR")
    out.add_argument("--allowable-strain", type=float, metavar="EPS",
                     help="allowable strain [1] drawn as a contour on the maps, e.g. 1.5e-3")
    out.add_argument("--no-progress", action="store_true", help="no progress bar")


# --------------------------------------------------------------------------- scenes
def parse_values(text: str, flag: str) -> list:
    """'a,b,c' or 'start:stop:count[:log]' -> floats (12 significant digits, so that a range
    gives the numbers one would type)."""
    text = text.strip()
    try:
        if ":" in text:
            parts = text.split(":")
            if len(parts) not in (3, 4) or (len(parts) == 4 and parts[3] != "log"):
                raise ValueError
            lo, hi, n = float(parts[0]), float(parts[1]), int(parts[2])
            if n < 1:
                raise ValueError
            if len(parts) == 4:
                if lo <= 0 or hi <= 0:
                    raise CliError(f"{flag}: a log range needs positive ends, got {text!r}")
                values = np.geomspace(lo, hi, n)
            else:
                values = np.linspace(lo, hi, n)
        else:
            values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise CliError(f"{flag}: expected a value, a list a,b,c or a range start:stop:count"
                       f"[:log], got {text!r}") from None
    if not len(values):
        raise CliError(f"{flag}: no values in {text!r}")
    return [float(f"{v:.12g}") for v in values]


def _base(args) -> ms.DesignScene:
    if args.t_end is not None and not (math.isfinite(args.t_end) and args.t_end > 0):
        raise CliError(f"--t-end must be a finite time > 0 s, got {args.t_end:g}")
    if not (0.0 < args.tolerance < 1.0):
        raise CliError(f"--tolerance must be in (0, 1), got {args.tolerance:g}")
    if not 2 <= args.n_modes <= model.N_MAX:
        raise CliError(f"--n-modes must be in 2..{model.N_MAX}, got {args.n_modes}")
    if args.n_times < 2:
        raise CliError(f"--n-times must be at least 2, got {args.n_times}")
    return ms.DesignScene(fidelity=args.fidelity, tolerance=args.tolerance, metric=args.metric,
                          n_modes_max=args.n_modes, t_end=args.t_end, n_times=args.n_times)


def _material(name, where="--material") -> dict:
    """E, rho_s and nu of the material `name`; a CliError beginning `where` if it is unknown."""
    if name not in ms.MATERIALS:
        raise CliError(f"{where}: unknown material {name!r}; known: {', '.join(ms.MATERIALS)}")
    return ms.MATERIALS[name]


def _grid(args, base):
    """Scenes of the grid options and the swept axes [(name, values)] in the order given."""
    axes = {}
    for name in getattr(args, "axis_order", None) or []:
        text = getattr(args, name)
        if name == "material":
            names = [m.strip() for m in text.split(",") if m.strip()]
            for m in names or [text]:             # no names at all (",", ""): the error shows text
                _material(m)
            axes[name] = names
        else:
            axes[name] = parse_values(text, _FLAGS[name])
    scenes = ms.scene_grid(axes, base)
    swept = [(n, v) for n, v in axes.items() if len(v) > 1]
    return scenes, swept


def read_scenes(path, base: ms.DesignScene):
    """Scenes of a CSV (see the module docstring) and its varying inputs [(name, values)]."""
    fields = set(ms.INPUTS)
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            records = list(reader)
    except OSError as exc:
        raise CliError(f"--scenes: cannot read {path}: {exc.strerror or exc}") from None
    if not header:
        raise CliError(f"--scenes: {path} is empty")
    names = [h.split("[")[0].strip() for h in header]
    unknown = [n for n in names if n not in fields and n not in ms.COLUMN_NAMES]
    if unknown:
        raise CliError(f"--scenes: unknown column {unknown[0]!r} in {path}; the inputs are "
                       f"{', '.join(ms.INPUTS)}")
    scenes = []
    for line, rec in enumerate(records, start=2):
        if not any(v.strip() for v in rec):
            continue
        if len(rec) != len(names):
            raise CliError(f"--scenes: line {line} of {path} has {len(rec)} fields, the "
                           f"header {len(names)}")
        values = {}
        for n, v in zip(names, rec, strict=True):
            v = v.strip()
            if n not in fields or v == "":
                continue
            if n in ("material", "fidelity", "metric"):
                values[n] = v
                continue
            try:
                values[n] = float(v)
            except ValueError:
                raise CliError(f"--scenes: line {line}, column {n}: {v!r} is not a "
                               "number") from None
        material = values.get("material")
        if material:
            for k, v in _material(material, f"--scenes: line {line}").items():
                if values.setdefault(k, v) != v:
                    raise CliError(f"--scenes: line {line}: {k} = {values[k]:g} contradicts "
                                   f"material {material} ({k} = {v:g})")
        elif {"E", "rho_s", "nu"} & set(values):
            values["material"] = ""               # given by its constants
        scenes.append(ms.DesignScene(**{**dataclasses.asdict(base), **values}))
    if not scenes:
        raise CliError(f"--scenes: {path} has no scenes")
    swept = []
    for n in names:
        if n in fields and n not in (k for k, _ in swept):
            vals = list(dict.fromkeys(getattr(s, n) for s in scenes))
            if len(vals) > 1:
                swept.append((n, vals))
    return scenes, swept


# ---------------------------------------------------------------------------- tables
def _text(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    return str(value)


def write_table(rows, path) -> Path:
    """The rows as CSV (header `name [unit]`) or, for a .parquet name, as Parquet (plain
    names; unit and meaning in each field's metadata); written to a temporary file and
    renamed, so a reader never sees half a table."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    if path.suffix == ".parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq
        types = {"int": pa.int64(), "float": pa.float64(), "str": pa.string(),
                 "bool": pa.bool_()}
        schema = pa.schema(
            [pa.field(n, types[k], metadata={"unit": u, "description": d})
             for n, k, u, d in ms.COLUMNS],
            metadata={"conefmu_version": model.__version__})
        table = pa.table({n: [r.get(n) for r in rows] for n in ms.COLUMN_NAMES},
                         schema=schema)
        pq.write_table(table, tmp)
    else:
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            writer = csv.writer(fh)
            writer.writerow([f"{n} [{u}]" if u else n for n, _, u, _ in ms.COLUMNS])
            for r in rows:
                writer.writerow([_text(r.get(n)) for n in ms.COLUMN_NAMES])
    os.replace(tmp, path)
    return path


# ------------------------------------------------------------------------------ run
class _Progress:
    """tqdm bar of the scenes done, with ok / breakdown / failed counts and the ETA."""

    def __init__(self, total: int, initial: int, counts, enabled: bool):
        from tqdm import tqdm
        self.counts = counts
        self.bar = tqdm(total=total, initial=initial, unit="scene", desc="sweep",
                        disable=not enabled, file=sys.stderr, mininterval=0.5,
                        dynamic_ncols=True)
        self._postfix()

    def _postfix(self):
        self.bar.set_postfix_str(", ".join(f"{k} {self.counts[k]}" for k in
                                           ("ok", "breakdown", "failed") if self.counts[k]),
                                 refresh=False)

    def update(self):
        self._postfix()
        self.bar.update(1)

    def close(self):
        self.bar.close()


@contextlib.contextmanager
def _executor(args, scenes):
    """None (design_sweep's local pool) or a Dask executor, closed afterwards."""
    if (args.dask_local is None and args.scheduler is None) or not scenes:
        yield None                                # nothing to compute: no cluster either
        return
    try:
        from dask.distributed import Client

        from model.analysis.cluster import dask_executor, local_cluster
    except ImportError:
        raise CliError("--dask-local and --scheduler need dask.distributed: "
                       "pip install 'conefmu[dask]'") from None
    with contextlib.ExitStack() as stack:
        if args.dask_local is not None:
            cluster = stack.enter_context(local_cluster(args.dask_local))
            client = stack.enter_context(Client(cluster))
        else:
            try:
                client = stack.enter_context(Client(args.scheduler, timeout=30))
            except (OSError, TimeoutError, ValueError) as exc:
                raise CliError(f"--scheduler: cannot connect to {args.scheduler}: "
                               f"{exc}") from None
        yield dask_executor(client, scenes, log=args.log, batch=args.batch)


def _where(args) -> str:
    if args.dask_local is not None:
        return f"Dask LocalCluster of {args.dask_local} workers"
    if args.scheduler is not None:
        return f"Dask scheduler {args.scheduler}"
    return f"{args.workers} local worker{'s' if args.workers > 1 else ''}"


def run(args: argparse.Namespace) -> int:
    base = _base(args)
    order = getattr(args, "axis_order", None) or []
    if "material" in order and {"E", "rho_s", "nu"} & set(order):
        raise CliError("give --material or --E/--rho-s/--nu, not both")
    if not {"material", "E", "rho_s", "nu"} & set(order):
        base = dataclasses.replace(base, material="steel")     # the defaults are steel's
    if args.scenes:
        for name in order:                        # single values: the CSV's defaults
            values = args.material.split(",") if name == "material" else \
                parse_values(getattr(args, name), _FLAGS[name])
            if len(values) > 1:
                raise CliError(f"--scenes takes the scenes from {args.scenes}: give single "
                               f"values of the other inputs (got {_FLAGS[name]} "
                               f"{getattr(args, name)})")
            if name == "material":
                m = values[0].strip()
                base = dataclasses.replace(base, material=m, **_material(m))
            else:
                base = dataclasses.replace(base, **{name: values[0]})
                if name in ("E", "rho_s", "nu"):
                    base = dataclasses.replace(base, material="")
        scenes, swept = read_scenes(args.scenes, base)
    else:
        scenes, swept = _grid(args, base)
    out = Path(args.out)
    if out.suffix == ".parquet":
        try:
            import pyarrow.parquet  # noqa: F401
        except ImportError:
            raise CliError("--out: writing Parquet needs pyarrow (pip install pyarrow), "
                           "or give a .csv name") from None
    if args.retry_failed and not args.resume:
        raise CliError("--retry-failed goes with --resume")
    if args.allowable_strain is not None and not (args.allowable_strain > 0):
        raise CliError(f"--allowable-strain must be > 0, got {args.allowable_strain:g}")
    journal = Path(args.journal) if args.journal else out.with_name(out.name + ".journal.jsonl")
    if args.log:
        args.log = str(Path(args.log).resolve())            # the workers' cwd may differ
        try:
            Path(args.log).parent.mkdir(parents=True, exist_ok=True)
            Path(args.log).touch()
        except OSError as exc:
            raise CliError(f"--log: cannot write {args.log}: {exc.strerror or exc}") from None
    book = ms.Journal(journal)
    if book.exists() and not args.resume:
        raise CliError(f"{journal} holds the rows of an earlier sweep: add --resume to go on "
                       "with it, or delete it to start again")
    known = book.read() if args.resume else {}
    if args.retry_failed:
        known = {k: r for k, r in known.items() if r.get("status") != "failed"}
    unique = list(dict.fromkeys(s.scene_id for s in scenes))
    resumed = sum(1 for k in unique if k in known)
    counts = collections.Counter(known[k]["status"] for k in unique if k in known)

    t0, cpu = time.perf_counter(), [0.0]
    state = {"written": time.monotonic(), "rows": dict(known)}

    def on_row(row):
        counts[row["status"]] += 1
        cpu[0] += row.get("cpu_s") or 0.0
        state["rows"][row["scene_id"]] = row
        bar.update()
        if time.monotonic() - state["written"] > TABLE_EVERY:
            write_table(ms.collect_rows(scenes, state["rows"]), out)
            state["written"] = time.monotonic()

    print(f"sweep: {len(scenes)} scenes ({len(unique) - resumed} to compute, {resumed} from "
          f"{journal}) on {_where(args)}", file=sys.stderr)
    previous = signal.signal(signal.SIGTERM, _terminate)
    bar = None
    try:
        with _executor(args, [s for s in scenes if s.scene_id not in known]) as executor:
            bar = _Progress(len(unique), resumed, counts, not args.no_progress)
            rows = ms.design_sweep(scenes, executor=executor, workers=args.workers,
                                   journal=journal, resume=args.resume,
                                   retry_failed=args.retry_failed, log=args.log,
                                   on_row=on_row)
    except BlockingIOError as exc:
        raise CliError(f"{exc}: wait for it to finish, or give another --out") from None
    except (KeyboardInterrupt, SystemExit) as exc:
        if bar is not None:
            bar.close()
        rows = ms.collect_rows(scenes, ms.Journal(journal).read())
        write_table(rows, out)
        print(f"sweep: interrupted with {len(rows)} of {len(scenes)} scenes done (in {out}); "
              f"the journal {journal} keeps them: run again with --resume", file=sys.stderr)
        code = exc.code if isinstance(exc, SystemExit) and isinstance(exc.code, int) else 130
        return code
    finally:
        signal.signal(signal.SIGTERM, previous)
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - t0
    path = write_table(rows, out)
    _summary(rows, len(unique) - resumed, resumed, cpu[0], wall, args, path, journal)
    if args.plot:
        from .sweep_maps import plot_maps
        files = plot_maps(rows, swept, args.plot, args.allowable_strain)
        print(f"wrote {len(files)} map{'s' if len(files) != 1 else ''} in {args.plot}/: "
              + ", ".join(Path(f).name for f in files))
    return 0


def _terminate(signum, frame):
    raise SystemExit(128 + signum)


def _summary(rows, computed, resumed, cpu, wall, args, path, journal):
    status = collections.Counter(r["status"] for r in rows)
    models = collections.Counter(r["model"] for r in rows if r["status"] == "ok")
    print(f"{len(rows)} scenes ({computed} computed, {resumed} from the journal): "
          + ", ".join(f"{status[k]} {k}" for k in ("ok", "breakdown", "failed") if status[k]))
    if models:
        print("models: " + ", ".join(f"{m} {n}" for m, n in models.most_common()))
    ok = [r for r in rows if r["eps_max"] is not None]
    if ok:
        top = max(ok, key=lambda r: r["eps_max"])
        print(f"largest strain {top['eps_max'] * 1e6:.4g} microstrain ({top['eps_max_at']}, "
              f"scene {top['index']}: h = {top['h']:g} m, beta = {top['beta_deg']:g} deg, "
              f"V = {top['V']:g} m/s)")
        if args.allowable_strain is not None:
            over = sum(r["eps_max"] > args.allowable_strain for r in ok)
            print(f"{over} of {len(ok)} scenes above the allowable strain "
                  f"{args.allowable_strain:g}")
    print(f"CPU in the scenes {cpu:.3g} s, wall {wall:.3g} s on {_where(args)}")
    print(f"wrote {path} ({len(rows)} rows, {len(ms.COLUMNS)} columns); journal {journal}")
