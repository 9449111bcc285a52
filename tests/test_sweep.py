"""Design sweeps (issue 14): `conefmu sweep` and model.analysis.sweep.design_sweep.

Each test checks against something the sweep does not compute itself: a second engine (a
real Dask LocalCluster against the local pool), an uninterrupted run (against a run killed
with SIGTERM and resumed), the workers' own log and the table caches' own counters (how often
a scene ran, how many tables a worker made), a direct model.simulate of the scene. Scenes are
cheap (N <= 8, 61 output times) except in the comparison with simulate.
"""

from __future__ import annotations

import dataclasses
import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

import model
from conefmu.cli import SUBCOMMANDS, main
from conefmu.cli.sweep import parse_values
from model.analysis import fidelity as fid
from model.analysis.sweep import (
    COLUMN_NAMES,
    COLUMNS,
    MACHINE_COLUMNS,
    STRAIN_POINTS,
    STRAIN_X_MIN,
    STRAINS,
    W_POINTS,
    DesignScene,
    Journal,
    design_row,
    design_sweep,
)

ROOT = Path(__file__).resolve().parents[1]
# 5 x 4 x 2 = 40 cheap scenes: steel, N <= 8, 61 output times
GRID = ["--V", "4:16:5", "--h", "5e-3,1e-2,1.5e-2,2e-2", "--beta-deg", "6,10",
        "--n-modes", "8", "--n-times", "61"]
N_GRID = 40
TABLES_PER_WORKER = 3        # N = 4, 6 (the plan's ladder below 8) and 8, for nu = 0.3


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return tmp_path_factory.getbasetemp() / "cli-cache"


@pytest.fixture(autouse=True)
def _private_cache(cache_dir, monkeypatch):
    monkeypatch.setenv("CONEFMU_CACHE_DIR", str(cache_dir))


def _table(path):
    """The rows of a CSV table as dicts of text, without the machine columns (CPU, worker)."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return [{k: v for k, v in r.items() if k.split(" [")[0] not in MACHINE_COLUMNS}
            for r in rows]


def _log(path):
    with open(path) as fh:
        return [json.loads(line) for line in fh]


def _once_per_worker(entries):
    """Each worker's table count at its warm-up and at the end of each of its scenes."""
    warm = {e["pid"]: e["tables"] for e in entries if e["event"] == "warmup"}
    ends = [e for e in entries if e["event"] == "end"]
    for e in ends:
        assert e["tables"] == warm[e["pid"]], e       # no scene made a table
    assert set(warm.values()) == {TABLES_PER_WORKER}
    return Counter(e["pid"] for e in ends)


@pytest.fixture(scope="module")
def local_run(tmp_path_factory, cache_dir):
    """The 40-scene grid through the local process pool (2 workers), uninterrupted."""
    tmp = tmp_path_factory.mktemp("local")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("CONEFMU_CACHE_DIR", str(cache_dir))
        assert main(["sweep", *GRID, "--workers", "2", "--out", str(tmp / "sweep.csv"),
                     "--log", str(tmp / "log.jsonl"), "--no-progress"]) == 0
    return tmp


def test_registered():
    assert "sweep" in SUBCOMMANDS


def test_local_pool_and_dask_cluster_give_identical_rows(local_run, tmp_path):
    """The same 40 scenes on a real dask.distributed.LocalCluster(n_workers=2, 3 per task,
    processes=True) give the same rows, to the last digit, as on the local pool; on both,
    each worker process made its tables once, at its warm-up, and no scene made one (the
    workers' log carries the tables' own lru_cache miss counts)."""
    pytest.importorskip("dask.distributed")
    out = tmp_path / "dask.csv"
    assert main(["sweep", *GRID, "--dask-local", "2", "--batch", "3", "--out", str(out),
                 "--log", str(tmp_path / "log.jsonl"), "--no-progress"]) == 0
    local, dask = _table(local_run / "sweep.csv"), _table(out)
    assert len(local) == N_GRID and [r["status"] for r in local] == ["ok"] * N_GRID
    assert dask == local
    for log in (local_run / "log.jsonl", tmp_path / "log.jsonl"):
        per_worker = _once_per_worker(_log(log))
        assert sum(per_worker.values()) == N_GRID and len(per_worker) <= 2


def test_resume_after_sigterm_recomputes_nothing(local_run, tmp_path):
    """A sweep killed (SIGTERM) after some scenes, then resumed, gives the table of the
    uninterrupted run; no scene finished before the kill is started again, and the resumed
    run starts each remaining scene once (counted in the workers' log)."""
    out, log = tmp_path / "sweep.csv", tmp_path / "log.jsonl"
    journal = Path(str(out) + ".journal.jsonl")
    cmd = [sys.executable, "-c", "import sys; from conefmu.cli import main; sys.exit(main())",
           "sweep", *GRID, "--out", str(out),
           "--log", str(log), "--no-progress"]
    # one worker for the killed run (a wider window for the kill), two for the resumed one
    proc = subprocess.Popen(cmd + ["--workers", "1"], cwd=ROOT, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if journal.exists() and journal.read_text().count("\n") >= 10:
            break
        time.sleep(0.005)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "interrupted" in err and "--resume" in err
    for _ in range(200):                       # the workers go too (their pipe closes)
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.05)
    else:
        pytest.fail("the sweep's workers outlived it")
    finished = set(Journal(journal).read())
    assert 10 <= len(finished) < N_GRID
    partial = _table(out)                      # the table of what was finished
    assert len(partial) == len(finished)
    before = _log(log)
    started_before = Counter(e["scene_id"] for e in before if e["event"] == "start")
    assert max(started_before.values()) == 1

    done = subprocess.run(cmd + ["--resume", "--workers", "2"], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert f"{N_GRID - len(finished)} computed, {len(finished)} from the journal" in done.stdout
    assert _table(out) == _table(local_run / "sweep.csv")
    after = _log(log)[len(before):]
    started_after = Counter(e["scene_id"] for e in after if e["event"] == "start")
    assert not set(started_after) & finished
    assert set(started_after) == set(Journal(journal).read()) - finished
    assert set(started_after.values()) == {1}


def test_breakdown_and_bad_scene_are_failed_rows_and_the_sweep_goes_on(tmp_path):
    """From a CSV of scenes: a thin aluminium plate at 15 m/s breaks the Wagner condition,
    beta = 0 is not a cone; each is one row with its cause, the scenes around them run."""
    scenes = tmp_path / "scenes.csv"
    scenes.write_text(
        "V [m/s],h [m],beta_deg [deg],R,material,fidelity\n"
        "8,0.01,10,1,,\n"
        "15,0.5e-3,6,0.128,aluminium-case1,plate\n"
        "8,0.01,0,1,,\n"
        "12,0.01,10,1,steel,\n")
    out = tmp_path / "rows.csv"
    assert main(["sweep", "--scenes", str(scenes), "--n-modes", "8", "--n-times", "61",
                 "--out", str(out), "--no-progress"]) == 0
    rows = _table(out)
    assert [r["status"] for r in rows] == ["ok", "breakdown", "failed", "ok"]
    ok, broke, bad, last = rows
    assert broke["model"] == "plate" and "Wagner condition" in broke["message"]
    a, t = float(broke["breakdown_a [m]"]), float(broke["breakdown_t [s]"])
    assert 0 < a < 0.128 and t > 0
    assert broke["F_max [N]"] == "" and broke["time_ratio [1]"] != ""
    assert "beta" in bad["message"] and bad["beta_deg [deg]"] == "0.0"
    assert bad["F_max [N]"] == "" and bad["model"] == ""
    assert ok["F_max [N]"] and last["F_max [N]"] and last["material"] == "steel"
    assert ok["breakdown_a [m]"] == "" and [r["index"] for r in rows] == ["0", "1", "2", "3"]


@pytest.mark.parametrize("engine", ["local", "dask", "dask-batches"])
def test_a_dying_worker_loses_only_its_scene(engine, tmp_path):
    """A scene that kills its worker process (SIGKILL) is one failed row naming the cause;
    the worker is replaced (the pool's own, Dask's nanny) and the other scenes are computed.
    (Dask retries such a scene on other workers allowed-failures times, 3 by default; 0 here
    to keep the test short, with no task queued beyond a worker's thread, which would count
    a failure too: by default Dask retries those elsewhere.) In batches of 3 scenes per Dask
    task, the killer's batch-mates are run again one per task and succeed."""
    sys.path.insert(0, str(ROOT / "tests"))
    from support.sweep_runs import KILLER_V, row_or_die
    scenes = [DesignScene(V=v, n_modes_max=6, n_times=41) for v in (4.0, 8.0, KILLER_V,
                                                                     10.0, 12.0, 14.0)]
    journal = tmp_path / "j.jsonl"
    if engine == "local":
        rows = design_sweep(scenes, workers=2, run=row_or_die, journal=journal)
        cause = ("WorkerDied", "SIGKILL")
    else:
        dask = pytest.importorskip("dask")
        from dask.distributed import Client

        from model.analysis.cluster import dask_executor, local_cluster
        with dask.config.set({"distributed.scheduler.allowed-failures": 0,
                              "distributed.scheduler.worker-saturation": 1.0}), \
                local_cluster(2) as cluster, Client(cluster) as client:
            batch = 3 if engine == "dask-batches" else 1
            rows = design_sweep(scenes, executor=dask_executor(client, scenes, batch=batch),
                                run=row_or_die, journal=journal)
        cause = ("KilledWorker", "died")
    assert [r["V"] for r in rows] == [s.V for s in scenes]
    status = {r["V"]: r["status"] for r in rows}
    assert status.pop(KILLER_V) == "failed" and set(status.values()) == {"ok"}
    assert all(word in rows[2]["message"] for word in cause), rows[2]["message"]
    assert len(Journal(journal).read()) == len(scenes)


@pytest.mark.parametrize("scene, model_, covered", [
    (DesignScene(V=12.0), "shell", STRAINS),                     # dynamic regime
    (DesignScene(h=1.5e-3, beta_deg=6.0, V=8.28, R=0.128, E=1.2e11, rho_s=2700.0), "shell",
     STRAINS),                                                   # case 1, impulsive
    (DesignScene(V=1.5, metric="peak"), "quasistatic", ("xx_outer",)),
], ids=["case2-V12", "case1", "case2-V1.5-peak"])
def test_row_peaks_equal_a_direct_simulate(scene, model_, covered):
    """The row's peaks are those of model.simulate of the scene (the same plan; peaks taken
    here over the same points), and within the tolerance of the full shell (N = 20, order-5
    radau at rtol 1e-9, the plan's reference): the force, max |w| and the strains the chosen
    model covers (all four for the shell; xx_outer for the quasi-static model, which misses
    the tension of the free vibration after t*, as its reason says)."""
    row = design_row(scene)
    assert row["model"] == model_
    assert row["status"] == "ok", row["message"]
    cone = scene.cone()
    t = np.linspace(0.0, 3 * cone.T_sc, scene.n_times)
    x_w = np.linspace(0.0, cone.R, W_POINTS)
    x_e = np.linspace(STRAIN_X_MIN, 1.0, STRAIN_POINTS) * cone.R

    def peaks(res):
        w = np.abs(res.w(x_w))
        s = res.strains(x_e)
        i, j = np.unravel_index(np.argmax(w), w.shape)
        out = {"F_max": res.F.max(), "t_F_max": t[np.argmax(res.F)], "w_max": w.max(),
               "x_w_max": x_w[j], "t_w_max": t[i], "t_star": res.t_star}
        for name in STRAINS:
            i, j = np.unravel_index(np.argmax(s[name]), s[name].shape)
            out.update({f"eps_{name}": s[name].max(), f"x_eps_{name}": x_e[j],
                        f"t_eps_{name}": t[i]})
        return out

    direct = model.simulate(cone, t_eval=t, fidelity="auto", tolerance=scene.tolerance,
                            metric=scene.metric)
    assert (row["model"], row["n_modes"]) == (direct.plan.model, direct.plan.n_modes)
    assert row["reason"].startswith(direct.plan.reason)
    assert ("does not cover" in row["reason"]) == (model_ != "shell")
    for key, value in peaks(direct).items():
        assert row[key] == pytest.approx(value, rel=1e-12, abs=0.0), key
    ref = peaks(model.simulate(cone, n_modes=20, t_eval=t, method=fid.REFERENCE_METHOD,
                               rtol=fid.REFERENCE_RTOL))
    tol = scene.tolerance
    assert abs(row["F_max"] - ref["F_max"]) <= tol * ref["F_max"]
    assert abs(row["w_max"] - ref["w_max"]) <= tol * ref["w_max"]
    for name in covered:
        assert abs(row[f"eps_{name}"] - ref[f"eps_{name}"]) <= tol * ref[f"eps_{name}"], name
    if model_ == "quasistatic":                 # what the caveat is about
        assert row["eps_tt_inner"] < 0.5 * ref["eps_tt_inner"]
    assert row["time_ratio"] == pytest.approx(model.time_ratio(cone), rel=1e-12)
    assert row["regime"] == model.regime(row["time_ratio"])


# ------------------------------------------------------------- the table and the options
def test_parquet_table_and_maps(tmp_path):
    """--out FILE.parquet writes the same rows as the CSV, with each column's unit in its
    metadata; the CSV read back with --scenes gives the same rows; --plot draws one envelope
    map per value of the third swept input."""
    pq = pytest.importorskip("pyarrow.parquet")
    args = ["sweep", "--V", "6,12", "--h", "5e-3,1e-2", "--beta-deg", "6,10", "--n-modes",
            "6", "--n-times", "41", "--no-progress"]
    assert main(args + ["--out", str(tmp_path / "t.csv")]) == 0
    assert main(args + ["--out", str(tmp_path / "t.parquet"), "--plot", str(tmp_path / "maps"),
                        "--allowable-strain", "3e-3"]) == 0
    table = pq.read_table(tmp_path / "t.parquet")
    assert table.column_names == list(COLUMN_NAMES)
    units = {n: u for n, _, u, _ in COLUMNS}
    assert table.schema.field("F_max").metadata[b"unit"] == b"N"
    assert table.schema.metadata[b"conefmu_version"] == model.__version__.encode()
    csv_rows = _table(tmp_path / "t.csv")
    got = table.to_pylist()
    assert len(got) == len(csv_rows) == 8
    for a, b in zip(got, csv_rows, strict=True):
        for name in ("scene_id", "V", "h", "model", "F_max", "eps_max", "t_eps_tt_outer"):
            key = f"{name} [{units[name]}]" if units[name] else name
            text = b[key]
            assert (repr(a[name]) if isinstance(a[name], float) else str(a[name])) == text
    # the table reads back as scenes: the same rows
    assert main(["sweep", "--scenes", str(tmp_path / "t.csv"), "--out", str(tmp_path / "u.csv"),
                 "--no-progress"]) == 0
    assert _table(tmp_path / "u.csv") == csv_rows
    maps = sorted(p.name for p in (tmp_path / "maps").iterdir())
    assert maps == ["envelope_beta_deg=10.png", "envelope_beta_deg=6.png"]
    assert all((tmp_path / "maps" / m).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for m in maps)


def test_values_scene_ids_and_journal(tmp_path):
    assert parse_values("4:16:13", "--V")[:3] == [4.0, 5.0, 6.0]
    assert parse_values("6,8,10", "--beta-deg") == [6.0, 8.0, 10.0]
    assert parse_values("1e-3:1e-1:3:log", "--h") == [1e-3, 1e-2, 1e-1]
    # ids: 12 and 12.0 are one scene; the id of the defaults is pinned, so journals written
    # by this version stay readable by the next one (optional inputs left None do not count)
    assert DesignScene(V=12).scene_id == DesignScene(V=12.0).scene_id
    assert DesignScene().scene_id == "d309bc17e1cfc092"
    assert DesignScene(V=12.5).scene_id != DesignScene().scene_id
    # a journal line cut short by a kill is dropped, and appending goes on after it
    book = Journal(tmp_path / "j.jsonl")
    book.append({"scene_id": "a", "status": "ok"})
    book.close()
    with open(tmp_path / "j.jsonl", "a") as fh:
        fh.write('{"scene_id": "b", "sta')
    assert list(Journal(tmp_path / "j.jsonl").read()) == ["a"]
    book.append({"scene_id": "c", "status": "ok"})
    book.close()
    assert list(Journal(tmp_path / "j.jsonl").read()) == ["a", "c"]


@pytest.mark.parametrize("argv, words", [
    (["--V", "4:16"], "--V"),
    (["--V", "a,b"], "--V"),
    (["--material", "wood"], "wood"),
    (["--material", "steel", "--E", "7e10"], "--material"),
    (["--tolerance", "1.5"], "--tolerance"),
    (["--n-modes", "1"], "--n-modes"),
    (["--dask-local", "2", "--scheduler", "tcp://127.0.0.1:1"], "not allowed"),
    (["--retry-failed"], "--resume"),
])
def test_usage_errors(argv, words, capsys, tmp_path):
    with pytest.raises(SystemExit) as info:
        main(["sweep", *argv, "--out", str(tmp_path / "x.csv"), "--no-progress"])
    assert info.value.code == 2
    assert words in capsys.readouterr().err


def test_an_earlier_journal_needs_resume(tmp_path, capsys):
    out = tmp_path / "x.csv"
    args = ["sweep", "--V", "6", "--n-modes", "4", "--n-times", "21", "--out", str(out),
            "--no-progress"]
    assert main(args) == 0
    with pytest.raises(SystemExit) as info:
        main(args)
    assert info.value.code == 2 and "--resume" in capsys.readouterr().err
    assert main(args + ["--resume"]) == 0
    assert "0 computed, 1 from the journal" in capsys.readouterr().out
    assert math.isfinite(float(_table(out)[0]["F_max [N]"]))


def test_a_drop_mass_runs_the_free_drop_and_keeps_the_old_scene_ids():
    """drop_mass (issue 13's FreeDrop): the row's peaks, final speed and peak deceleration are
    those of the free drop run directly, and the body's momentum says the water took what it
    lost (M (V - V_end) + M g t_end = impulse of F, to the shell's elastic momentum, 2 % of
    M V here); scenes without a drop mass keep the ids they had before the input existed
    (d309bc17e1cfc092 is DesignScene()'s id of issue 14's first sweeps)."""
    assert DesignScene().scene_id == "d309bc17e1cfc092"
    assert DesignScene(drop_mass=5.0).scene_id != DesignScene().scene_id
    M = 5.0
    scene = DesignScene(h=1.5e-3, beta_deg=6.0, V=8.28, R=0.128, E=1.2e11, rho_s=2700.0,
                        drop_mass=M)
    row = design_row(scene)
    assert row["status"] == "ok", row["message"]
    assert "planned at the constant speed" in row["reason"]
    cone = scene.cone()
    t = np.linspace(0.0, 3 * cone.T_sc, scene.n_times)
    direct = model.simulate(cone, t_eval=t, fidelity="auto", tolerance=scene.tolerance,
                            motion=model.FreeDrop(M))
    assert row["F_max"] == pytest.approx(direct.F.max(), rel=1e-12)
    assert row["V_end"] == pytest.approx(direct.V[-1], rel=1e-12)
    assert row["acc_min"] == pytest.approx(direct.acc.min(), rel=1e-12)
    impulse = np.trapezoid(direct.F, t)
    assert abs(M * (cone.V - row["V_end"]) + M * 9.81 * t[-1] - impulse) < 0.03 * M * cone.V
    assert row["V_end"] < 0.8 * cone.V and row["acc_min"] < -100 * 9.81
    plain = design_row(dataclasses.replace(scene, drop_mass=None))
    assert plain["V_end"] == cone.V and plain["acc_min"] == 0.0
    assert plain["F_max"] > row["F_max"]              # the decelerated body is hit less hard


def test_local_cluster_workers_run_with_light_housekeeping():
    """local_cluster's workers get LOCAL_CLUSTER_CONFIG: no statistical profiler, the slower
    event-loop tick and monitors, and no MALLOC_TRIM_THRESHOLD_ (checked in the workers)."""
    pytest.importorskip("dask")
    import os

    import dask
    from dask.distributed import Client

    from model.analysis.cluster import local_cluster

    def seen():
        return (dask.config.get("distributed.worker.profile.enabled"),
                dask.config.get("distributed.admin.tick.interval"),
                os.environ.get("MALLOC_TRIM_THRESHOLD_"))
    with local_cluster(2) as cluster, Client(cluster) as client:
        got = client.run(seen)
    assert len(got) == 2
    assert all(v == (False, "500ms", None) for v in got.values()), got
