"""Fuzzing restored solver states (issue 16, Build 4: a saved state is data, checked on load).

    python bench/fuzz_state_data.py [--mutations 2000] [--seed 1] [--batch 250] [--jobs 0]
                                    [--fmu ConeFMU.fmu | --fmu DropBody.fmu | --fmu build
                                     [--body]] [--timeout 120] [--json out.json] [--show 5]

The state an FMU hands out is model.Solver.get_state_data()'s plain data (conefmu/fmi/
state.py writes and reads its bytes and refuses anything outside its encoding; the format's
reader itself has no say in what the data means). This campaign mutates that data where
it means something: five base states (case 1, N = 6, the compiled kernel where it is
available: constant speed in the impact and in the penetration stage, a free drop of 5 kg,
an input speed in both stages), each mutation changing one to three nodes of one of them
at random -- a number to 0, -1, 1, 2**31, -2**63, 1e6, -0.0, 1e-300, 1e308, NaN, +-inf, a
bool, None or a string, or scaled; an array cut by a row, grown by an entry, transposed,
given a NaN, scaled by 1e12, retyped, emptied, reversed, negated in one entry or zeroed; a
list or tuple shortened or grown; a dict without one of its keys or with one more -- then
restored into a fresh solver of the scene and, if accepted, advanced by 5 steps of
T_sc / 40.

With --fmu the same mutations are made to ConeFMU's states through fmpy (the FMU's
defaults, case 2 at 12 m/s, with N = 6 and the same five scenes in units of its T_sc): the
serialised state of a base instance decoded with the FMU's own copy of the format (meta,
variables, phase, solver), mutated, encoded again (a mutation the writer refuses, a NaN in
the JSON meta say, is `unencodable`), deserialised and set into a new instance, then 5
doSteps. The children import only fmpy and numpy, so the FMU runs the packages it ships.
With --fmu DropBody.fmu (or --fmu build --body) the states are DropBody's (the body of the
coupled drop: its parameters, the body's five numbers, the outputs, the communication
point): four scenes (the plain and the corrected scheme, with and without extrapolation,
early and late), whose inputs (force, added mass, rest force, dP_e/dt) change every step.

Outcomes counted: `refused` (ValueError or TypeError from set_state_data, or with --fmu
a failed fmi2DeSerializeFMUstate/fmi2SetFMUstate that logged its reason), `ran`,
`run_error` (ValueError, ArithmeticError or RuntimeError in the run: SolverError,
WagnerBreakdown, MotionError, a time out of range; with --fmu a failed doStep that logged
one of those or a reason of the FMI plumbing) and the failures: another exception at the
restore or in the run (the checks let through what the model cannot take), a refusal or a
failed step that logged nothing, a NaN or inf output, a child that dies (a crash on a state
the checks let through) or hangs (--timeout per mutation). Mutations run in child
processes of `--batch` each; a child that dies is a failure of the mutation it had begun,
whose scene and mutated paths are reported, and its batch goes on in a new child. Exit
status 1 if anything failed.

Found (2026-12-22), each refused at the restore since: a Z_prev of fewer stages and a
Z_prev without h_prev (a first campaign of 3 600), error-norm blocks of another system
(seed 4 of 20 000), and through the FMU a step-control exponent of the other sign (seed
20261222, mutation 105, with an input speed): the step grew at every rejection and doStep
never returned (RadauIIA now also stops after radau.MAX_REJECTIONS rejections of a step),
and a stepper with a Jacobian but no jac_fresh flag (--fmu, seed 4, mutation 5568: an
AttributeError at the first rejected step). No crash, no NaN. Since: 20 000 mutations a
seed, library seeds 2-6 and FMU seeds 2-8 and 20261222, no failure.
"""

from __future__ import annotations

import argparse
import collections
import copy
import json
import math
import os
import random
import re
import sys
import tempfile
import time
import traceback
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from fuzz_fmu import _run_child  # noqa: E402
STEPS = 5
SCENES = (("constant", 0.3), ("constant", 2.5), ("free", 0.4), ("input", 0.4), ("input", 2.2))
# DropBody's scenes (--fmu DropBody.fmu): the scheme and how many steps of DT_BODY before
BODY_SCENES = (("plain", 3), ("plain", 40), ("corrected", 10), ("extrapolated", 25))
DT_BODY = 1e-4
NUMBERS = [0, -1, 1, 2**31, -2**63, 10**6, 0.0, -0.0, 1e-300, -1e-3, 1e308, math.nan,
           math.inf, -math.inf, True, False, None, "x"]


# ------------------------------------------------------------------------------ scenes
def _scene(kind, until):
    """(solver advanced to `until` T_sc, advance(solver, t)) for one base state."""
    import model
    from model.dynamics.motion import FreeDrop, InputSpeed
    cone = model.Cone.case1()
    T = cone.T_sc
    if kind == "input":
        solver = model.Solver(cone, 6, motion=InputSpeed(), z0=1e-4)

        def advance(s, t):
            s.motion.extend(s.t, t, cone.V)
            return s.advance_to(t)
        h = T / 60
        for k in range(int(round(until * T / h))):
            solver.motion.extend(k * h, (k + 1) * h, cone.V)
            solver.advance_to((k + 1) * h)
        return solver, advance, T
    extra = {"motion": FreeDrop(5.0)} if kind == "free" else {}
    solver = model.Solver(cone, 6, z0=1e-4, **extra)
    solver.advance_to(until * T)
    return solver, (lambda s, t: s.advance_to(t)), T


# --------------------------------------------------------------------------- mutations
def _nodes(x, path=()):
    yield path, x
    if isinstance(x, dict):
        for k, v in x.items():
            yield from _nodes(v, path + (k,))
    elif isinstance(x, (list, tuple)):
        for i, v in enumerate(x):
            yield from _nodes(v, path + (i,))


def _replace(x, path, value):
    """x with the node at path replaced (tuples rebuilt on the way)."""
    if not path:
        return value
    head, rest = path[0], path[1:]
    if isinstance(x, tuple):
        items = list(x)
        items[head] = _replace(items[head], rest, value)
        return tuple(items)
    x[head] = _replace(x[head], rest, value)
    return x


def _mutate_array(rng, a):
    import numpy as np
    flat = a.size > 0
    choice = rng.randrange(10)
    if choice == 0:
        return a[:-1].copy() if a.ndim and len(a) else np.zeros(3)
    if choice == 1:
        return np.concatenate([a.ravel(), a.ravel()[:1]]) if flat else np.ones(1)
    if choice == 2:
        return a.T.copy() if a.ndim == 2 else a.reshape(-1, 1)
    if choice == 3 and flat:
        b = a.astype(float)
        b.ravel()[rng.randrange(b.size)] = math.nan
        return b
    if choice == 4:
        return a * 1e12 if a.dtype.kind in "fc" else a.astype(np.int64) + 1000
    if choice == 5:
        return a.astype(np.int64) if a.dtype.kind == "f" else a.astype(float)
    if choice == 6:
        return np.empty((0,) + a.shape[1:])
    if choice == 7 and flat and a.dtype.kind in "fci":
        b = a.copy()
        b.ravel()[rng.randrange(b.size)] *= -1
        return b
    if choice == 8:
        return a[::-1].copy()
    return np.zeros_like(a)


def mutate(rng, value):
    import numpy as np
    if isinstance(value, np.ndarray):
        return _mutate_array(rng, value)
    if isinstance(value, (list, tuple)) and rng.random() < 0.5:
        items = list(value)
        if items and rng.random() < 0.5:
            items.pop(rng.randrange(len(items)))
        else:
            items.append(items[0] if items else 1.0)
        return type(value)(items)
    if isinstance(value, dict) and rng.random() < 0.5:
        d = dict(value)
        if d and rng.random() < 0.7:
            d.pop(rng.choice(list(d)))
        else:
            d["extra"] = 1
        return d
    if isinstance(value, float) and rng.random() < 0.5:
        return value * rng.choice([-1.0, 0.5, 2.0, 1.0 + 1e-12, 1e6, 1e-6])
    return rng.choice(NUMBERS)


def mutation(seed, i, bases):
    """Mutation i of the campaign of `seed`: (scene index, mutated data, paths changed)."""
    rng = random.Random(f"{seed}:{i}")
    which = rng.randrange(len(bases))
    data = copy.deepcopy(bases[which])
    paths = []
    for _ in range(rng.choice([1, 1, 1, 2, 3])):
        path = rng.choice([p for p, _ in _nodes(data) if p])
        node = data
        for key in path:
            node = node[key]
        data = _replace(data, path, mutate(rng, node))
        paths.append("/".join(map(str, path)))
    return which, data, paths


# ------------------------------------------------------------------------------- child
def run_one(scene, data):
    """(outcome, detail) of restoring `data` into a fresh solver of `scene` and running it."""
    import numpy as np
    solver, advance, T = _scene(scene[0], 1e-9)
    try:
        solver.set_state_data(data)
    except (ValueError, TypeError):
        return "refused", ""
    except Exception as exc:
        return "restore_exception", f"{type(exc).__name__}: {exc}"[:300]
    try:
        t = solver.t
        for _ in range(STEPS):
            t += T / 40
            snap = advance(solver, t)
            for name in ("a", "F", "V", "z", "b"):
                if not np.all(np.isfinite(getattr(snap, name))):
                    return "nan_output", f"{name} at t = {t!r}"
    except (ValueError, ArithmeticError, RuntimeError):
        return "run_error", ""
    except Exception:
        return "run_exception", traceback.format_exc(limit=3)[-400:]
    return "ran", ""


def _begin(i, scene, paths, inject):
    """Say which mutation runs now (the parent blames it if the child dies or hangs), then
    the faults injected by the test of this harness."""
    print(json.dumps({"begin": i, "scene": "%s@%g" % scene, "paths": paths}), flush=True)
    if inject.get("crash") == str(i):
        os.abort()
    if inject.get("hang") == str(i):
        time.sleep(3600)


def child_main(seed, first, count, unzip_dir=None):
    if unzip_dir is not None:
        return fmu_child_main(seed, first, count, unzip_dir)
    inject = dict(x.split(":") for x in filter(None, os.environ.get(
        "FUZZ_STATE_INJECT", "").split(",")))            # e.g. "crash:3,hang:5" (the test)
    bases = [_scene(kind, until)[0].get_state_data() for kind, until in SCENES]
    for i in range(first, first + count):
        which, data, paths = mutation(seed, i, bases)
        _begin(i, SCENES[which], paths, inject)
        outcome, detail = run_one(SCENES[which], data)
        print(json.dumps({"i": i, "scene": "%s@%g" % SCENES[which], "paths": paths,
                          "outcome": outcome, "detail": detail}), flush=True)


# ------------------------------------------------------------------------- FMU child
FMU_N = 6
# The exceptions a doStep may fail with on a state the checks let through: the model's own
# errors (SolverError, WagnerBreakdown, MotionError are ValueError or ArithmeticError
# subclasses) and the plumbing's; the FMU logs "do_step(...) failed|discarded: Name: ...".
MODEL_ERRORS = {"SolverError", "WagnerBreakdown", "MotionError", "ValueError",
                "ArithmeticError", "RuntimeError", "OverflowError", "ZeroDivisionError",
                "FloatingPointError", "SlaveError"}


REFUSALS = {"StateError", "SlaveError", "ValueError", "TypeError"}


def _named_error(message):
    name = re.search(r"(?:failed|discarded): ([A-Za-z_]\w*(?:Error|Breakdown|Exception)): ",
                     message)
    return None if name is None else name.group(1)


def _fmu_refusal(message):
    """refused, or a failure: refused_silently, restore_exception (another exception than
    the checks' refusals)."""
    if not message:
        return "refused_silently"
    return "refused" if _named_error(message) in REFUSALS | {None} else "restore_exception"


def _fmu_run_error(message):
    """run_error, or a failure: run_error_silently (no reason logged), run_exception (an
    exception of another kind: the checks let through what the model cannot take)."""
    if not message:
        return "run_error_silently"
    return "run_error" if _named_error(message) in MODEL_ERRORS | {None} else "run_exception"


def fmu_child_main(seed, first, count, unzip_dir):
    """The same mutations of ConeFMU states, through fmpy: only fmpy and numpy are imported
    (the FMU runs the packages it ships), and the state format's writer and reader are the
    FMU's own copy of conefmu/fmi/state.py, loaded under another name."""
    import importlib.util
    from ctypes import byref

    import fmpy
    import numpy as np
    from fmpy.fmi1 import FMICallException, calloc, free
    from fmpy.fmi2 import (
        FMU2Slave,
        fmi2CallbackAllocateMemoryTYPE,
        fmi2CallbackFreeMemoryTYPE,
        fmi2CallbackFunctions,
        fmi2CallbackLoggerTYPE,
    )
    from fmpy.logging import addLoggerProxy

    spec = importlib.util.spec_from_file_location(
        "_fmu_state_format", Path(unzip_dir, "resources", "conefmu", "fmi", "state.py"))
    fmt = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fmt)
    md = fmpy.read_model_description(unzip_dir)
    var = {v.name: v for v in md.modelVariables}
    outs = [v for v in md.modelVariables if v.causality == "output"]
    vr_real = [v.valueReference for v in outs if v.type == "Real"]
    vr_int = [v.valueReference for v in outs if v.type == "Integer"]
    body = md.coSimulation.modelIdentifier == "DropBody"
    scenes = BODY_SCENES if body else SCENES
    if body:
        dt = DT_BODY
    else:
        defaults = {n: float(var[n].start) for n in ("R", "beta", "V")}
        dt = defaults["R"] * math.sin(defaults["beta"]) / defaults["V"] / 40

    def set_inputs(fmu, k, kind):
        if body:                      # inputs that change every step, as a cone's would
            vr = [var[n].valueReference for n in ("F", "m_added", "F_rest", "Pdot_e")]
            x = k * dt / 1e-3
            values = [400.0 * x, 0.8 * x * x, 300.0 * x, 2.0 * x]
            if kind == "plain":
                values[1:] = [0.0, 0.0, 0.0]
            fmu.setReal(vr, values)
        elif kind == "input":
            fmu.setReal([var["V_in"].valueReference], [defaults["V"]])

    class Host:
        def __init__(self, name):
            self.logs = []

            def logger(_env, _inst, status, _cat, message):
                self.logs.append((status, (message or b"").decode(errors="replace")))
            self.cb = cb = fmi2CallbackFunctions()
            cb.logger = fmi2CallbackLoggerTYPE(logger)
            cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
            cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
            addLoggerProxy(byref(cb))
            self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip_dir,
                                 modelIdentifier=md.coSimulation.modelIdentifier,
                                 instanceName=name)
            self.fmu.instantiate(callbacks=cb, loggingOn=True)

        def step(self, k, kind):
            set_inputs(self.fmu, k, kind)
            self.fmu.doStep(currentCommunicationPoint=k * dt, communicationStepSize=dt)
            return self.outputs()

        def outputs(self):
            return list(self.fmu.getReal(vr_real)) + list(self.fmu.getInteger(vr_int))

        def message(self):
            """The first message of status Warning or above (the reason; pythonfmu's own
            'Fatal py exception encountered' comes after it)."""
            return next((m for s, m in self.logs if s >= 1), "")

        def free(self):
            self.fmu.freeInstance()
            self.fmu.component = None            # never twice (tests/support/hosts.py)

    def base(kind, until):
        host = Host("base")
        host.fmu.setupExperiment(startTime=0.0)
        if body:
            steps = until
            host.fmu.setBoolean([var["corrected"].valueReference], [kind != "plain"])
            host.fmu.setInteger([var["extrapolate"].valueReference], [kind == "extrapolated"])
        else:
            steps = int(round(until * 40))
            host.fmu.setInteger([var["N"].valueReference], [FMU_N])
            host.fmu.setString([var["motion"].valueReference], [kind.replace("free",
                                                                             "free_drop")])
        host.fmu.enterInitializationMode()
        host.fmu.exitInitializationMode()
        for k in range(steps):
            host.step(k, kind)
        state = host.fmu.getFMUstate()
        blob = bytes(host.fmu.serializeFMUstate(state))
        host.fmu.freeFMUstate(state)
        host.free()
        meta, tree = fmt.loads(blob)
        return {"meta": meta, "tree": tree}, steps

    inject = dict(x.split(":") for x in filter(None, os.environ.get(
        "FUZZ_STATE_INJECT", "").split(",")))
    bases, k0 = zip(*(base(kind, until) for kind, until in scenes), strict=True)
    for i in range(first, first + count):
        which, data, paths = mutation(seed, i, list(bases))
        _begin(i, scenes[which], paths, inject)
        motion = scenes[which][0]
        rec = {"i": i, "scene": "%s@%g" % scenes[which], "paths": paths, "detail": ""}
        try:
            blob = fmt.dumps(data["meta"], data["tree"])
        except (TypeError, ValueError, KeyError):
            rec["outcome"] = "unencodable"             # the writer's refusal, not the FMU's
            print(json.dumps(rec), flush=True)
            continue
        host = Host(f"fuzz{i}")
        call = "fmi2DeSerializeFMUstate"
        try:
            state = host.fmu.deSerializeFMUstate(blob)
            call = "fmi2SetFMUstate"
            try:
                host.fmu.setFMUstate(state)
            finally:
                host.fmu.freeFMUstate(state)
        except FMICallException:
            message = host.message()
            rec["outcome"] = _fmu_refusal(message)
            rec["detail"] = f"{call}: {message[:200]}"
        else:
            rec["outcome"] = "ran"
            try:
                # what a master reads right after the restore, before any step
                if not all(np.isfinite(host.outputs())):
                    rec["outcome"], rec["detail"] = "nan_output", "after the restore"
                else:
                    for k in range(k0[which], k0[which] + STEPS):
                        if not all(np.isfinite(host.step(k, motion))):
                            rec["outcome"], rec["detail"] = "nan_output", f"step {k}"
                            break
            except FMICallException:
                message = host.message()
                rec["outcome"], rec["detail"] = _fmu_run_error(message), message[:200]
        host.free()
        print(json.dumps(rec), flush=True)


# ------------------------------------------------------------------------------ parent
def run_batch(seed, first, count, timeout, fmu_dir=None):
    """The records of mutations first..first+count-1, in children (fuzz_fmu.py's _run_child:
    a mutation that takes more than `timeout` seconds is a hang); a child that dies or hangs
    is recorded against the mutation it had begun, and the batch goes on in a new child."""
    records, i, end = [], first, first + count
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1"}
    while i < end:
        cmd = [sys.executable, __file__, "--child", str(seed), str(i), str(end - i)]
        rc, messages, err, hung = _run_child(cmd + ([str(fmu_dir)] if fmu_dir else []), env,
                                             ROOT, timeout)
        current = None
        for msg in messages:
            if "begin" in msg:
                current = msg
            else:
                records.append(msg)
                i, current = msg["i"] + 1, None
        if rc == 0 and not hung and i >= end:
            break
        blamed = current or {"begin": i, "scene": "?", "paths": []}
        records.append({"i": blamed["begin"], "outcome": "hang" if hung else "child_died",
                        "scene": blamed["scene"], "paths": blamed["paths"],
                        "detail": f"exit {rc}: {err.strip()[-300:]}"})
        i = blamed["begin"] + 1
    return records


FAILURES = ("restore_exception", "run_exception", "nan_output", "child_died", "hang",
            "refused_silently", "run_error_silently")


def main(argv=None) -> int:
    if argv is None and len(sys.argv) > 1 and sys.argv[1] == "--child":
        child_main(int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), *sys.argv[5:])
        return 0
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--mutations", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--batch", type=int, default=250)
    ap.add_argument("--jobs", type=int, default=0, help="parallel children (0: CPU count)")
    ap.add_argument("--timeout", type=float, default=120.0,
                    help="seconds a mutation may take (the child's set-up included)")
    ap.add_argument("--fmu", help="mutate FMU states through fmpy instead: this FMU (ConeFMU "
                    "or DropBody), or 'build' for one built from this tree")
    ap.add_argument("--body", action="store_true",
                    help="with --fmu build: DropBody's states, not ConeFMU's")
    ap.add_argument("--json", help="write the summary here")
    ap.add_argument("--show", type=int, default=5, help="failures shown")
    args = ap.parse_args(argv)
    starts = range(0, args.mutations, args.batch)
    jobs = args.jobs or os.cpu_count() or 1
    with tempfile.TemporaryDirectory(prefix="conefmu_state_fuzz_") as scratch:
        unzip_dir = None
        if args.fmu:
            import fmpy
            fmu = args.fmu
            if fmu == "build":
                sys.path.insert(0, str(ROOT))
                from conefmu.build import build, build_body
                fmu = (build_body(Path(scratch, "fmu")) if args.body
                       else build(Path(scratch, "fmu"), n_max=20))
            unzip_dir = fmpy.extract(str(fmu), unzipdir=str(Path(scratch, "unzipped")))
        with ThreadPoolExecutor(jobs) as pool:
            batches = pool.map(lambda s: run_batch(args.seed, s, min(args.batch,
                                                                      args.mutations - s),
                                                   args.timeout, unzip_dir), starts)
            records = sorted((r for b in batches for r in b), key=lambda r: r["i"])
    counts = collections.Counter(r["outcome"] for r in records)
    failures = [r for r in records if r["outcome"] in FAILURES]
    # what the refusals and the run errors said, by their first words (the FMU's reasons)
    said = collections.Counter(" ".join(r["detail"].split()[:7]) for r in records
                               if r["outcome"] in ("refused", "run_error") and r["detail"])
    summary = {"mutations": args.mutations, "seed": args.seed, "counts": dict(counts),
               "failures": failures, "recorded": len(records),
               "messages": dict(said.most_common())}
    for r in failures[:args.show]:
        print(f"FAILED {r['i']} {r['scene']} {r['paths']}: {r['outcome']} {r['detail']}")
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=1))
    print("SUMMARY " + json.dumps({k: v for k, v in summary.items()
                                   if k not in ("failures", "messages")}
                                  | {"failures": len(failures)}))
    return 1 if failures or len(records) != args.mutations else 0


if __name__ == "__main__":
    sys.exit(main())
