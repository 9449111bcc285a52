"""The fidelity plan (model.fidelity), simulate(fidelity=...) and model.sweep (issue 5)."""

from __future__ import annotations

import dataclasses
import io
import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import model
from model.analysis import fidelity as fid
from model.analysis.sweep import ProgressBar, Scene, run_scene, sweep

MATERIALS = [dict(E=2.1e11, rho_s=7850.0), dict(E=7.0e10, rho_s=2700.0),
             dict(E=1.2e11, rho_s=2700.0)]


def held_out_scenes(n: int = 10, seed: int = 20240605):
    """Random cones across all three regimes, drawn here (not the calibration's scenes)."""
    rng = np.random.default_rng(seed)
    while True:
        R = float(rng.choice([0.2, 0.6, 1.0, 1.5]))
        hR = float(np.exp(rng.uniform(np.log(3e-3), np.log(3e-2))))
        beta = math.radians(float(rng.uniform(2.0, 18.0)))
        V = float(np.exp(rng.uniform(np.log(0.8), np.log(25.0))))
        cone = model.Cone(h=hR * R, beta=beta, V=V, R=R, **MATERIALS[rng.integers(3)])
        if 0.1 < model.time_ratio(cone) < 15:
            yield cone


def check_scene(cone):
    """Reference (shell, N=20, the order-5 radau at rtol 1e-9) and the planned runs of four
    plans, one of them at a tolerance that needs radau13 (module level: it runs in the
    sweep's worker processes)."""
    ref = run_scene(Scene(cone, dict(n_modes=20, rtol=fid.REFERENCE_RTOL,
                                     method=fid.REFERENCE_METHOD)))
    if ref["status"] != "ok":
        return {"status": ref["status"]}
    out = {"status": "ok", "ratio": model.time_ratio(cone), "plans": []}
    for metric, outputs, tol in (("history", fid.OUTPUTS, 0.05), ("peak", fid.OUTPUTS, 0.05),
                                 ("peak", ("force",), 0.05), ("history", fid.OUTPUTS, 1e-4)):
        p = fid.plan(cone, outputs=outputs, rtol=tol, metric=metric)
        run = run_scene(Scene(cone, p.simulate_options()))
        measured = max(fid.errors(run, ref, outputs, metric).values()) \
            if run["status"] == "ok" else math.inf
        out["plans"].append((metric, outputs, tol, p.model, p.n_modes, p.method,
                             p.solver_rtol, p.predicted_error, measured))
    return out


@pytest.fixture(scope="module")
def held_out():
    scenes, results = [], []
    gen = held_out_scenes()
    while len(results) < 10:                   # breakdowns of the reference are replaced
        batch = [next(gen) for _ in range(10 - len(results))]
        for cone, r in zip(batch, sweep(batch, run=check_scene, progress=False), strict=False):
            if r["status"] == "ok":
                scenes.append(cone)
                results.append(r)
    return scenes, results


def test_plan_never_exceeds_tolerance_on_held_out_scenes(held_out):
    """Ten random scenes (fixed seed), all three regimes: the planned model, actually run,
    is within the tolerance of the full shell for every plan."""
    scenes, results = held_out
    regimes = {model.regime(r["ratio"]) for r in results}
    assert len(regimes) >= 2
    for cone, r in zip(scenes, results, strict=False):
        for metric, outputs, tol, m, n, method, rtol, predicted, measured in r["plans"]:
            assert measured <= tol, (cone, metric, outputs, m, n, method, rtol, predicted,
                                     measured)
    # the tight plans integrate with radau13, the cheaper integrator there
    assert {r["plans"][-1][5] for r in results} == {"radau13"}


def test_plan_uses_cheap_models_where_they_suffice():
    """Strongly quasi-static case 2 (V = 1 m/s): the peak design values need no integration;
    the rigid cone gives the force; histories need the shell (the free vibration after t*)."""
    cone = model.Cone.case2(V=1.0)
    assert fid.plan(cone, metric="peak").model == "quasistatic"
    assert fid.plan(cone, outputs="force", metric="peak").model == "rigid"
    p = fid.plan(cone)
    assert p.model == "shell" and p.method in ("radau", "radau13") and p.solver_rtol is not None
    assert p.meets_tolerance and p.predicted_error <= 0.05
    assert "quasi-static regime" in p.reason and "free vibration" in p.reason
    impulsive = fid.plan(model.Cone.case1(), metric="peak")
    assert impulsive.model == "shell" and impulsive.regime == "impulsive"


def test_plan_fields_and_options():
    cone = model.Cone.case2(V=12.0)
    p = fid.plan(cone, outputs=("deflection",), rtol=0.1, n_modes_max=16)
    assert p.n_modes <= 16 and p.tolerance == 0.1 and p.outputs == ("deflection",)
    assert p.time_ratio == pytest.approx(model.time_ratio(cone, 16), rel=1e-9)
    assert p.regime == "dynamic" and p.predicted_cost > 0
    assert dict(p.predicted_errors)["deflection"] == p.predicted_error
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.model = "rigid"
    opts = p.simulate_options()
    assert opts["model"] == p.model and opts["n_modes"] == p.n_modes
    tight = fid.plan(cone, rtol=1e-6)           # beyond what N <= 20 can promise
    assert not tight.meets_tolerance and tight.model == "shell" and tight.n_modes == 20
    assert "no model is predicted" in tight.reason


@pytest.mark.parametrize("kwargs, exc, word", [
    (dict(outputs=("force", "pressure")), ValueError, "outputs"),
    (dict(outputs=()), ValueError, "outputs"),
    (dict(rtol=0.0), ValueError, "rtol"),
    (dict(rtol=1.0), ValueError, "rtol"),
    (dict(rtol=-0.1), ValueError, "rtol"),
    (dict(rtol=float("nan")), ValueError, "rtol"),
    (dict(rtol="5%"), TypeError, "rtol"),
    (dict(metric="mean"), ValueError, "metric"),
    (dict(n_modes_max=1), ValueError, "n_modes_max"),
    (dict(n_modes_max=500), ValueError, "n_modes_max"),
    (dict(models=("rigid", "membrane")), ValueError, "models"),
])
def test_plan_validation(kwargs, exc, word):
    with pytest.raises(exc, match=word):
        fid.plan(model.Cone.case2(), **kwargs)


def test_plan_rejects_non_cone():
    with pytest.raises(TypeError, match="Cone"):
        fid.plan({"V": 12})


@pytest.mark.parametrize("kwargs, word", [
    (dict(fidelity="exact"), "fidelity"),
    (dict(fidelity="auto", tolerance=0.0), "tolerance"),
    (dict(fidelity="auto", tolerance=1.5), "tolerance"),
    (dict(fidelity="shell", tolerance=-1), "tolerance"),
    (dict(fidelity="rigid", model="plate"), "model"),
    (dict(fidelity="auto", method="RK45"), "method"),
    (dict(fidelity="auto", rtol=1e-6), "rtol"),
])
def test_simulate_fidelity_validation(kwargs, word):
    with pytest.raises(ValueError, match=word):
        model.simulate(model.Cone.case2(), **kwargs)


def test_simulate_fidelity_names_the_model():
    cone = model.Cone.case2(V=6.0)
    t = np.linspace(0.0, 2 * cone.T_sc, 41)
    for name in ("rigid", "quasistatic", "plate", "shell"):
        res = model.simulate(cone, t_eval=t, fidelity=name)
        assert res.solver.model == name and res.plan is None
    direct = model.simulate(cone, t_eval=t, model="quasistatic")
    np.testing.assert_allclose(model.simulate(cone, t_eval=t, fidelity="quasistatic").b,
                               direct.b)


def test_simulate_fidelity_auto_runs_the_plan():
    cone = model.Cone.case2(V=2.0)
    res = model.simulate(cone, fidelity="auto", tolerance=0.05)
    p = res.plan
    assert isinstance(p, fid.Plan)
    assert (res.solver.model, res.n_modes) == (p.model, p.n_modes)
    assert res.solver.method == p.method
    assert p == fid.plan(cone, rtol=0.05)
    peak = fid.plan(cone, metric="peak")
    res2 = model.simulate(cone, fidelity=peak)
    assert res2.plan is peak and res2.solver.model == peak.model
    res3 = fid.simulate(cone, fidelity="auto", metric="peak")        # the module's wrapper
    assert res3.plan == peak


def test_errors_definition():
    cone = model.Cone.case2(V=6.0)
    a = model.simulate(cone, rtol=1e-8)
    assert fid.errors(a, a) == {"force": 0.0, "deflection": 0.0, "strain": 0.0}
    rigid = model.simulate(cone, model="rigid")
    e = fid.errors(rigid, a)
    assert e["deflection"] == pytest.approx(1.0) and e["strain"] == pytest.approx(1.0)
    # the force error leaves out the samples between the two t* and counts the shift
    shift = abs(math.pi / 4 * cone.T_sc - a.t_star) / a.t_star
    assert e["force"] >= shift
    p = fid.errors(rigid, a, outputs=("force",), metric="peak")
    assert set(p) == {"force"} and p["force"] < e["force"]
    with pytest.raises(ValueError, match="same times"):
        fid.errors(model.simulate(cone, t_eval=[0.0, 1e-3], model="rigid"), a)


def test_estimate_is_cheap_and_consistent():
    """The DLD estimate: its first wet frequency gives the paper's time ratio; its
    quasi-static part is the static solution of model.reference."""
    cone = model.Cone.case2(V=12.0)
    est = fid.estimate(cone, 20)
    assert est["omega"][0] / 8 == pytest.approx(model.time_ratio(cone), rel=1e-10)
    tables = model.get_tables(20)
    a = est["t"][:est["n_impact"]] / (math.pi / 4)
    b_qs = model.dynamics.loads.quasi_static_b(tables, cone.alpha, cone.gamma, cone.delta, a)
    w = np.abs(b_qs @ tables.modes.psi(np.linspace(0, 1, 101))).max(axis=1)
    np.testing.assert_allclose(est["w_qs"][:est["n_impact"]], w, rtol=1e-8, atol=1e-12)


# ------------------------------------------------------------------------------ sweep
def _square(x):
    return x * x


def _fail_on_three(x):
    if x == 3:
        raise RuntimeError("three")
    return x


def test_sweep_thread_pool_in_order():
    scenes = [Scene(model.Cone.case2(V=v), {"model": "rigid", "n_times": 11}, tag=v)
              for v in (2.0, 4.0, 8.0)]
    with ThreadPoolExecutor(max_workers=3) as ex:
        out = sweep(scenes, executor=ex, progress=False)
    assert [r["tag"] for r in out] == [2.0, 4.0, 8.0]
    assert all(r["status"] == "ok" and r["model"] == "rigid" for r in out)
    F = [r["F_peak"] for r in out]
    assert F[1] / F[0] == pytest.approx(4.0, rel=1e-9)          # F ~ V^2
    with ThreadPoolExecutor(max_workers=2) as ex:
        assert sweep(range(6), run=_square, executor=ex, progress=False) == \
            [0, 1, 4, 9, 16, 25]


def test_sweep_default_process_pool_and_progress():
    stream = io.StringIO()
    cones = [model.Cone.case2(V=v) for v in (3.0, 6.0)]
    out = sweep(cones + [Scene(cones[0], {"fidelity": "auto"})], stream=stream)
    assert [r["status"] for r in out] == ["ok"] * 3
    assert out[0]["n_modes"] == 20 and out[0]["strain"].shape == (601,)
    assert isinstance(out[2]["plan"], fid.Plan)
    text = stream.getvalue()
    assert "3/3" in text and "[" in text and text.endswith("\n")


def test_sweep_errors_and_breakdown():
    with ThreadPoolExecutor(max_workers=2) as ex:
        with pytest.raises(RuntimeError, match="three"):
            sweep([1, 2, 3], run=_fail_on_three, executor=ex, progress=False)
        out = sweep([1, 3], run=_fail_on_three, executor=ex, progress=False, errors="return")
    assert out[0] == 1 and isinstance(out[1], RuntimeError)
    # a physical failure is a result, not an exception: a thin aluminium plate at 15 m/s
    thin = model.Cone.case1(h=4e-4, V=15.0)
    r = run_scene(Scene(thin, {"model": "plate", "n_times": 21}))
    assert r["status"] == "breakdown" and "Wagner" in r["message"]
    with pytest.raises(ValueError, match="errors"):
        sweep([1], run=_square, errors="ignore")
    with pytest.raises(ValueError, match="max_workers"):
        sweep([1], run=_square, max_workers=0)


def test_progress_bar_disabled_writes_nothing():
    stream = io.StringIO()
    bar = ProgressBar(4, stream=stream, enabled=False)
    bar.update(4)
    bar.close()
    assert stream.getvalue() == ""
