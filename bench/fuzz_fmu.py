"""Fuzzing the FMU (issue 6, item 4): random parameter sets through fmpy in child processes.

    python bench/fuzz_fmu.py [--sets 500] [--seed 20240601] [--batch 25] [--jobs 0]
                             [--fmu ConeFMU.fmu] [--json out.json] [--show 5]

Each set: instantiate (logging on), setupExperiment, set all parameters, enter/exit
initialisation, 5 doSteps to 0.5 T_sc (T_sc = R sin(beta) / V of the set, 10 ms if that is not
a positive finite number), reading every output after initialisation and after every step,
then terminate and free (a failed instance is freed too: FmiSlave makes that safe).

Sets are of three kinds; every third set is invalid:

* physical: every parameter drawn in the range of real cones (R 5 cm - 5 m, h/R 0.1 - 5 %,
  deadrise 2 - 30 deg, V 0.5 - 50 m/s, rubber-hard plastics to steel, N 1..N_max, ...);
* extreme: a physical set with one to three parameters drawn log-uniformly over the whole
  range the FMU declares (still valid for the FMU's min/max; the model may still refuse it,
  e.g. h >= R, or the Wagner condition may break down);
* invalid: a physical set with one to three parameters replaced by NaN, +-inf, a negative
  value, zero, a value just outside the declared range, 1e300, 1e-300 (for N: 0, -3, N_max + 1,
  2**31 - 1, -2**31), or h >= R with both in range.

Sets run in child processes of `--batch` sets each (`--jobs` in parallel, default: CPU count);
the children import only fmpy, so the FMU runs on the packages it ships, and use a scratch
table cache (CONEFMU_CACHE_DIR) so random Poisson ratios do not fill the user's cache. A child
that dies (negative return code = killed by a signal), exits non-zero or hangs (--timeout per
set) is a host failure; the set it was running is recorded and the rest of its batch goes on in
a new child.

Counted: host crashes, hangs, NaN/inf outputs under an OK status, invalid sets that passed
initialisation, OK runs, initialisation errors, discards, step errors. Exit status 1 if any of
the first four is not 0.
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import os
import queue
import random
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STEPS = 5
STOP_FRACTION = 0.5               # of T_sc: the impact stage (t* = 0.81 T_sc)
GAUGES = tuple(f"gauge{k}.x_rel" for k in range(1, 5))
REAL_PARAMETERS = ("h", "beta", "V", "R", "E", "rho_s", "nu", "rho", "rtol") + GAUGES


# ------------------------------------------------------------------------- parameter sets
def _log_uniform(rng, lo, hi):
    return math.exp(rng.uniform(math.log(lo), math.log(hi)))


def physical_set(rng, n_max):
    R = _log_uniform(rng, 0.05, 5.0)
    return {
        "R": R,
        "h": R * _log_uniform(rng, 1e-3, 0.05),
        "beta": math.radians(rng.uniform(2.0, 30.0)),
        "V": _log_uniform(rng, 0.5, 50.0),
        "E": _log_uniform(rng, 1e8, 4e11),
        "rho_s": rng.uniform(800.0, 9000.0),
        "nu": rng.uniform(0.05, 0.49),
        "rho": rng.uniform(700.0, 1500.0),
        "N": rng.randint(1, n_max),
        "rtol": _log_uniform(rng, 1e-9, 1e-4),
        **{g: rng.uniform(0.02, 1.0) for g in GAUGES},
    }


def _bad_value(rng, name, value, lo, hi, n_max):
    """(new value, label) outside what the FMU accepts for parameter `name`."""
    if name == "N":
        choice = rng.choice([0, -3, n_max + 1, 2**31 - 1, -(2**31)])
        return choice, f"N={choice}"
    kinds = ["nan", "inf", "-inf", "negative", "zero", "below_min", "above_max", "huge",
             "tiny"]
    kind = rng.choice(kinds)
    new = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf, "negative": -abs(value),
           "zero": 0.0, "below_min": lo * rng.uniform(0.01, 0.9), "above_max":
           hi * rng.uniform(1.0001, 10.0), "huge": 1e300, "tiny": 1e-300}[kind]
    return new, f"{name}={kind}"


def make_sets(n, seed, ranges, n_max):
    """n parameter sets, every third one invalid; each {"id", "kind", "why", "params"}."""
    rng = random.Random(seed)
    sets = []
    for i in range(n):
        params = physical_set(rng, n_max)
        why = []
        if i % 3 == 2:
            kind = "invalid"
            if rng.random() < 0.1:          # both in range, but h >= R
                params["R"] = rng.uniform(0.01, 0.9)
                params["h"] = min(1.0, params["R"] * rng.uniform(1.0, 3.0))
                why.append("h>=R")
            else:
                for name in rng.sample(REAL_PARAMETERS + ("N",), rng.choice([1, 1, 1, 2, 3])):
                    lo, hi = ranges[name]
                    params[name], label = _bad_value(rng, name, params[name], lo, hi, n_max)
                    why.append(label)
        elif rng.random() < 0.3:
            kind = "extreme"
            for name in rng.sample(REAL_PARAMETERS + ("N",), rng.choice([1, 2, 3])):
                lo, hi = ranges[name]
                if name == "N":
                    params[name] = rng.choice([1, n_max])
                else:
                    params[name] = _log_uniform(rng, lo, hi)
                why.append(name)
        else:
            kind = "physical"
        sets.append({"id": i, "kind": kind, "why": why, "params": params})
    return sets


def stop_time(params):
    try:
        t_sc = params["R"] * math.sin(params["beta"]) / params["V"]
    except (ArithmeticError, ValueError):
        t_sc = math.nan
    if not (math.isfinite(t_sc) and t_sc > 0):
        t_sc = 0.01 / STOP_FRACTION
    return STOP_FRACTION * t_sc


# --------------------------------------------------------------------------- child host
def child_main(unzip_dir, sets_file):
    """Runs in the child: only fmpy is imported (the FMU uses the packages it ships)."""
    from ctypes import byref

    import fmpy
    from fmpy.fmi1 import FMICallException, calloc, free
    from fmpy.fmi2 import (
        FMU2Slave,
        fmi2CallbackAllocateMemoryTYPE,
        fmi2CallbackFreeMemoryTYPE,
        fmi2CallbackFunctions,
        fmi2CallbackLoggerTYPE,
    )
    from fmpy.logging import addLoggerProxy

    md = fmpy.read_model_description(unzip_dir)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    types = {v.name: v.type for v in md.modelVariables}
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    real_out = [v.name for v in outputs if v.type == "Real"]
    int_out = [v.name for v in outputs if v.type == "Integer"]
    vr_real, vr_int = [vr[n] for n in real_out], [vr[n] for n in int_out]

    def run_set(item):
        logs = []

        def logger(_env, _inst, status, _cat, message):
            logs.append((status, (message or b"").decode(errors="replace")))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(byref(cb))
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip_dir,
                        modelIdentifier=md.coSimulation.modelIdentifier,
                        instanceName=f"fuzz{item['id']}")
        fmu.instantiate(callbacks=cb, loggingOn=True)
        res = {"id": item["id"], "outcome": None, "steps": 0, "nonfinite": []}
        t0 = time.perf_counter()

        def read(where):
            values = list(fmu.getReal(vr_real)) + list(fmu.getInteger(vr_int))
            bad = [n for n, v in zip(real_out + int_out, values, strict=True)
                   if not math.isfinite(v)]
            if bad:
                res["nonfinite"].append({"at": where, "names": bad[:8]})

        phase = "setupExperiment"
        try:
            fmu.setupExperiment(startTime=0.0)
            phase = "set"
            for name, value in item["params"].items():
                if types[name] == "Integer":
                    fmu.setInteger([vr[name]], [int(value)])
                else:
                    fmu.setReal([vr[name]], [float(value)])
            phase = "init"
            fmu.enterInitializationMode()
            fmu.exitInitializationMode()
            read("init")
            phase = "step"
            dt = stop_time(item["params"]) / STEPS
            for k in range(STEPS):
                fmu.doStep(currentCommunicationPoint=k * dt, communicationStepSize=dt)
                res["steps"] = k + 1
                read(f"step{k + 1}")
            res["outcome"] = "ok"
        except FMICallException as exc:
            res["status"], res["function"] = exc.status, exc.function
            if phase == "step":
                res["outcome"] = "discard" if exc.status == 2 else "step_error"
            else:
                res["outcome"] = "set_error" if phase == "set" else "init_error"
        res["time"] = time.perf_counter() - t0
        if res["nonfinite"]:
            res["outcome_status"] = res["outcome"]
            res["outcome"] = "nan_ok"      # read only after calls that returned OK
        res["message"] = next((m for s, m in logs if s >= 2), "")[:400]
        if res["outcome"] in ("ok", "discard"):
            fmu.terminate()
        fmu.freeInstance()                 # also after fmi2Fatal: balanced by FmiSlave._fail
        return res

    # Fault injection to test this harness (tests/test_fmu_fuzz.py): "crash:ID", "hang:ID",
    # "nan:ID" make set ID kill the child with SIGSEGV, sleep forever, or report a NaN output.
    inject = dict(x.split(":") for x in os.environ.get("FUZZ_FMU_INJECT", "").split(",") if x)
    inject = {int(v): k for k, v in inject.items()}
    for item in json.loads(Path(sets_file).read_text()):
        print(json.dumps({"begin": item["id"]}), flush=True)
        fault = inject.get(item["id"])
        if fault == "crash":
            import signal
            os.kill(os.getpid(), signal.SIGSEGV)
        elif fault == "hang":
            time.sleep(1e6)
        res = run_set(item)
        if fault == "nan" and res["outcome"] == "ok":
            res["outcome"], res["nonfinite"] = "nan_ok", [{"at": "injected", "names": ["F"]}]
        print(json.dumps(res), flush=True)
    return 0


# ------------------------------------------------------------------------------ parent
def _child_env(cache_dir):
    env = dict(os.environ)
    env["CONEFMU_CACHE_DIR"] = str(cache_dir)
    env.pop("CONEFMU_NO_EXIT_WORKAROUND", None)
    return env


def _run_child(cmd, env, cwd, timeout_per_set):
    """Run one child; returns (return code, messages, stderr, hung). A set that takes more
    than `timeout_per_set` seconds (between its "begin" line and its result) is a hang: the
    child is killed."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env, cwd=cwd)
    lines, stderr = queue.Queue(), []
    threading.Thread(target=lambda: [lines.put(x) for x in proc.stdout] + [lines.put(None)],
                     daemon=True).start()
    err_reader = threading.Thread(target=lambda: stderr.append(proc.stderr.read()), daemon=True)
    err_reader.start()
    messages, hung = [], False
    deadline = time.monotonic() + 30.0 + timeout_per_set      # start-up + first set
    while True:
        try:
            line = lines.get(timeout=max(0.0, deadline - time.monotonic()))
        except queue.Empty:
            hung = True
            proc.kill()
            break
        if line is None:
            break
        if line.startswith("{"):
            messages.append(json.loads(line))
            deadline = time.monotonic() + timeout_per_set
    rc = proc.wait()
    err_reader.join(timeout=10)
    return rc, messages, "".join(stderr), hung


def run_batch(unzip_dir, batch, scratch, env, timeout_per_set):
    """Run the sets of `batch` in child processes until all have a result."""
    results, failures = {}, []
    todo = list(batch)
    while todo:
        sets_file = Path(scratch, f"sets-{todo[0]['id']}.json")
        sets_file.write_text(json.dumps(todo))
        cmd = [sys.executable, str(Path(__file__).resolve()), "--child", str(unzip_dir),
               str(sets_file)]
        rc, messages, err, hung = _run_child(cmd, env, scratch, timeout_per_set)
        current = None
        for msg in messages:
            if "begin" in msg:
                current = msg["begin"]
            else:
                results[msg["id"]] = msg
                current = None
        remaining = [s for s in todo if s["id"] not in results]
        if not remaining and rc == 0 and not hung:
            break
        # the child died, failed or hung: blame the set it was running (or the first one
        # left if it died before starting one), continue with the others in a new child
        culprit = current if current is not None else (remaining[0]["id"] if remaining else None)
        failures.append({"rc": rc, "hung": hung, "set": culprit, "stderr": err[-1500:]})
        if culprit is not None:
            results[culprit] = {"id": culprit, "outcome": "hang" if hung else "crash",
                                "rc": rc}
        todo = [s for s in remaining if s["id"] != culprit]
    return results, failures


def build_fmu(dest):
    sys.path.insert(0, str(ROOT))
    from conefmu.build import build
    return build(dest, n_max=20)


def fuzz(n_sets=500, seed=20240601, batch=25, jobs=0, fmu=None, timeout_per_set=120.0):
    """Run the fuzzing campaign; returns the summary dict (see main)."""
    import fmpy

    jobs = jobs or max(1, os.cpu_count() or 1)
    with tempfile.TemporaryDirectory(prefix="conefmu_fuzz_") as scratch:
        fmu = Path(fmu) if fmu else build_fmu(Path(scratch, "fmu"))
        unzip_dir = fmpy.extract(str(fmu), unzipdir=str(Path(scratch, "unzipped")))
        md = fmpy.read_model_description(unzip_dir)
        by_name = {v.name: v for v in md.modelVariables}
        ranges = {name: (float(by_name[name].min), float(by_name[name].max))
                  for name in REAL_PARAMETERS + ("N",)}
        n_max = int(by_name["N"].max)
        sets = make_sets(n_sets, seed, ranges, n_max)
        batches = [sets[i:i + batch] for i in range(0, len(sets), batch)]
        env = _child_env(Path(scratch, "cache"))
        t0 = time.perf_counter()
        with ThreadPoolExecutor(max_workers=jobs) as pool:
            done = list(pool.map(lambda b: run_batch(unzip_dir, b, scratch, env,
                                                     timeout_per_set), batches))
        wall = time.perf_counter() - t0
    results = {}
    failures = []
    for res, fail in done:
        results.update(res)
        failures.extend(fail)
    return summarize(sets, results, failures, wall, jobs, batch, seed)


def summarize(sets, results, failures, wall, jobs, batch, seed):
    by_id = {s["id"]: s for s in sets}
    outcome = collections.Counter(r["outcome"] for r in results.values())
    per_kind = collections.defaultdict(collections.Counter)
    for r in results.values():
        per_kind[by_id[r["id"]]["kind"]][r["outcome"]] += 1
    invalid_accepted = [r["id"] for r in results.values()
                        if by_id[r["id"]]["kind"] == "invalid"
                        and r["outcome"] in ("ok", "discard", "step_error", "nan_ok")]
    # an invalid set whose error message does not name (one of) the corrupted parameter(s)
    unnamed = []
    for r in results.values():
        s = by_id[r["id"]]
        if s["kind"] == "invalid" and r["outcome"] == "init_error":
            names = [w.split("=")[0] for w in s["why"]] if s["why"] != ["h>=R"] else ["h"]
            if not any(f"'{n}'" in r["message"] or f" {n} " in r["message"] for n in names):
                unnamed.append(r["id"])
    times = sorted(((r.get("time", 0.0), r["id"]) for r in results.values()), reverse=True)
    summary = {
        "sets": len(sets), "seed": seed, "batch": batch, "jobs": jobs,
        "kinds": dict(collections.Counter(s["kind"] for s in sets)),
        "missing": sorted(set(by_id) - set(results)),
        "host_crashes": sum(1 for f in failures if f["rc"] is not None and f["rc"] < 0
                            and not f["hung"]),
        "child_failures": sum(1 for f in failures if not f["hung"]
                              and (f["rc"] is None or f["rc"] >= 0)),
        "hangs": sum(1 for f in failures if f["hung"]),
        "nan_under_ok": outcome.get("nan_ok", 0),
        "invalid_accepted": len(invalid_accepted),
        "ok": outcome.get("ok", 0),
        "init_errors": outcome.get("init_error", 0),
        "set_errors": outcome.get("set_error", 0),
        "discards": outcome.get("discard", 0),
        "step_errors": outcome.get("step_error", 0),
        "per_kind": {k: dict(v) for k, v in sorted(per_kind.items())},
        "invalid_message_without_name": unnamed,
        "wall_s": round(wall, 1),
        "slowest": [{"id": i, "time_s": round(t, 2), "kind": by_id[i]["kind"],
                     "why": by_id[i]["why"]} for t, i in times[:5]],
        "failures": failures,
        "examples": {},
    }
    for name in ("nan_ok", "crash", "hang", "step_error", "discard", "init_error"):
        ids = [r["id"] for r in results.values() if r["outcome"] == name][:3]
        summary["examples"][name] = [{"set": by_id[i], "result": results[i]} for i in ids]
    summary["examples"]["invalid_accepted"] = [{"set": by_id[i], "result": results[i]}
                                               for i in invalid_accepted[:3]]
    summary["failed"] = bool(summary["host_crashes"] or summary["child_failures"]
                             or summary["hangs"] or summary["nan_under_ok"]
                             or summary["invalid_accepted"] or summary["missing"])
    return summary


def report(summary, show=2):
    keys = ("sets", "kinds", "host_crashes", "child_failures", "hangs", "nan_under_ok",
            "invalid_accepted", "ok", "init_errors", "set_errors", "discards", "step_errors",
            "wall_s")
    for k in keys:
        print(f"{k:>18}: {summary[k]}")
    print(f"{'per kind':>18}: {json.dumps(summary['per_kind'])}")
    print(f"{'slowest sets':>18}: {json.dumps(summary['slowest'][:3])}")
    if summary["invalid_message_without_name"]:
        print(f"{'unnamed messages':>18}: {summary['invalid_message_without_name']}")
    for name, items in summary["examples"].items():
        for ex in items[:show]:
            print(f"--- {name}: set {ex['set']['id']} ({ex['set']['kind']} {ex['set']['why']}): "
                  f"{ex['result'].get('message', '')[:200]!r}")
    for f in summary["failures"]:
        print(f"!!! host failure: {json.dumps(f)[:2000]}")
    print("FAILED" if summary["failed"] else "PASSED: no crash, no hang, no NaN/inf under OK, "
          "no invalid set accepted")


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:
        return child_main(argv[1], argv[2])
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sets", type=int, default=500)
    parser.add_argument("--seed", type=int, default=20240601)
    parser.add_argument("--batch", type=int, default=25)
    parser.add_argument("--jobs", type=int, default=0, help="parallel children (0: CPUs)")
    parser.add_argument("--fmu", help="an FMU built with conefmu.build (default: build one)")
    parser.add_argument("--timeout", type=float, default=120.0,
                        help="seconds a set may take before its child counts as hung")
    parser.add_argument("--json", help="write the full summary here")
    parser.add_argument("--show", type=int, default=2, help="examples shown per outcome")
    args = parser.parse_args(argv)
    summary = fuzz(args.sets, args.seed, args.batch, args.jobs, args.fmu, args.timeout)
    report(summary, args.show)
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=1))
    print(json.dumps({k: summary[k] for k in ("sets", "host_crashes", "child_failures", "hangs",
                                              "nan_under_ok", "invalid_accepted", "ok",
                                              "init_errors", "discards", "step_errors",
                                              "wall_s", "failed")}))
    return 1 if summary["failed"] else 0


if __name__ == "__main__":
    sys.exit(main())
