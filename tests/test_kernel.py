"""The compiled Radau kernel (model/integrate/kernel.py, radau_kernel.c) and its numpy fallback.

Each compiled piece is checked against an independent computation: the reduced N x N solve
with Sherman-Morrison against a dense LU of the full 2N x 2N iteration matrix built from
ImpactSystem.jacobian, the stage tables against HydroTables.at, the end point against the
numpy kinematics, the C Wagner condition against the Python one. Whole runs with and
without the kernel must take the same steps (the same iteration, so the same decisions) and
agree to far below the tolerance. Building: the shared library lands in the table cache and
is reused; without a compiler, or with a broken one, radau13 runs its numpy code with a
warning; CONEFMU_KERNEL selects either."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import model
from model.dynamics.wagner import contact_speed
from model.integrate import kernel
from model.integrate.radau import NumpyBackend

pytestmark = pytest.mark.skipif(not kernel.available(), reason="no C compiler on this machine")


def _mid_run_stepper(rtol=1e-8):
    cone = model.Cone.case2(12.0)
    solver = model.Solver(cone, 20, method="radau13", rtol=rtol)
    solver.advance_to(0.4 * cone.T_sc)
    return solver


def test_the_c_wagner_condition_mirrors_the_python_one():
    """(3.37) is written once in Python (dynamics/wagner.py contact_speed) and once in C (the
    function the stage right-hand sides and the end point call): both on random states,
    including the signs that make the Wagner condition fail."""
    rng = np.random.default_rng(7)
    b, bdot, Q, dQ = (rng.standard_normal((50, 20)) for _ in range(4))
    num_c, den_c = kernel.wagner(b, bdot, Q, dQ)
    num_p, den_p = contact_speed(b, bdot, Q, dQ)
    np.testing.assert_allclose(num_c, num_p, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(den_c, den_p, rtol=1e-13, atol=1e-13)
    assert (num_c < 0).any() and (den_c < 0).any()


def test_reduced_solve_equals_a_dense_solve_of_the_full_iteration_matrix():
    solver = _mid_run_stepper()
    st, system = solver.stepper, solver.system
    a, y = st.a, st.y
    J = system.jacobian(a, y)                        # the full 2N x 2N matrix, numpy path
    parts = system.jacobian_parts(a, y)
    h = 0.02
    k = st.k
    sv = np.concatenate([[k["mu_real"] / h], k["mu_complex"] / h])
    it = kernel.factor(sv, parts, system.K_alpha)
    rng = np.random.default_rng(3)
    r = rng.standard_normal(len(y))
    x = kernel.solve(it, 0, r)
    dense = np.linalg.solve(sv[0].real * np.eye(len(y)) - J, r)
    assert np.abs(x - dense).max() <= 1e-11 * np.abs(dense).max()
    with pytest.raises(ValueError, match="system index"):
        kernel.solve(it, len(sv), r)


def test_the_newton_iteration_matches_the_numpy_code_on_one_step():
    """One attempt of a step (starting guess, Newton, error estimate) by both backends: the
    numpy one factorises s_k I - J as 2N x 2N complex matrices with LAPACK."""
    solver = _mid_run_stepper()
    st = solver.stepper
    assert st.backend.name == "compiled"
    h = st.h
    st.J = st._jacobian(st.a, st.y)
    st._factor(h)
    ok_c, Z_c, _, err_c, norm_c, ZE_c, scale_c, iters_c, _ = st._attempt(h, True)
    st.backend = NumpyBackend(solver.system, st.k)
    st.J = st._jacobian(st.a, st.y)
    st._factor(h)
    ok_n, Z_n, _, err_n, norm_n, ZE_n, scale_n, iters_n, _ = st._attempt(h, True)
    assert ok_c and ok_n and iters_n == iters_c
    assert np.abs(Z_c - Z_n).max() <= 1e-9 * np.abs(Z_n).max()
    np.testing.assert_allclose(scale_c, scale_n, rtol=1e-12)
    assert abs(norm_c - norm_n) <= 1e-6 * norm_n


@pytest.mark.parametrize("N", [20, 7, 1])
def test_stage_tables_equal_the_hydrodynamic_tables(N):
    """N = 7 and 1 (not multiples of 4) run the kernel's edge tiles and the stages left over
    by its four-at-a-time Cholesky factorisations and solves."""
    tables = model.get_tables(N, 0.3)
    hydro, K_alpha = tables.hydro, np.ascontiguousarray(tables.K(0.05) / 0.02)
    a = np.array([0.0, 1e-9, 0.003, 0.2, 0.5, 0.77, 1.0])
    st = kernel.stage_tables(kernel.HydroArrays(hydro, K_alpha), 0.7, a)
    Q, dQ, S, f = hydro.at(a)
    for name, ref in (("Q", Q), ("dQ", dQ), ("S", S), ("f", f)):
        assert np.abs(st.view(name) - ref).max() <= 1e-14 * np.abs(ref).max(), name
    L = st.view("L")
    assert np.all(np.triu(L, 1) == 0)
    M = np.eye(N) + 0.7 * S
    assert np.abs(L @ L.transpose(0, 2, 1) - M).max() <= 1e-14 * np.abs(M).max()


def test_end_point_kinematics_slope_and_jacobian_equal_the_numpy_ones():
    solver = _mid_run_stepper()
    system, st = solver.system, solver.stepper
    backend = st.backend
    backend.stage_tables(st.a + st.h * st.nodes)
    a1 = float(st.a + st.h * st.nodes[-1])
    y = st.y + 1e-3 * np.random.default_rng(1).standard_normal(len(st.y)) * np.abs(st.y).max()
    c, n = backend.end_point(a1, y), system.point(a1, y)
    assert c.parts is not None and n.parts is None            # the C values, the numpy ones
    for name in ("t", "num", "den", "slope"):
        x, ref = np.asarray(getattr(c, name)), np.asarray(getattr(n, name))
        assert np.abs(x - ref).max() <= 1e-12 * max(np.abs(ref).max(), 1e-300), name
    for name, x, ref in zip(("adot", "M0", "u", "g"), c.parts, system.jacobian_parts(a1, y),
                            strict=True):
        x, ref = np.asarray(x), np.asarray(ref)
        assert np.abs(x - ref).max() <= 1e-12 * max(np.abs(ref).max(), 1e-300), name


def _same_steps(monkeypatch, N, method, rtol, n_times):
    """A run of case 2 with the compiled kernel and one with its numpy code: the same steps
    and right-hand sides, F and b to 1e-9."""
    cone = model.Cone.case2(12.0)
    t = np.linspace(0.0, 2.5 * cone.T_sc, n_times)
    runs = {}
    for mode in ("compiled", "numpy"):
        if mode == "numpy":
            monkeypatch.setattr(kernel, "available", lambda: False)
        solver = model.Solver(cone, N, method=method, rtol=rtol)
        assert solver.stepper.backend.name == mode
        snaps = solver.sample(t)
        runs[mode] = (solver.nsteps, solver.nfev, np.array([s.F for s in snaps]),
                      np.array([s.b for s in snaps]))
    (n_c, f_c, F_c, b_c), (n_n, f_n, F_n, b_n) = runs["compiled"], runs["numpy"]
    assert (n_c, f_c) == (n_n, f_n)
    assert np.abs(F_c - F_n).max() <= 1e-9 * np.abs(F_n).max()
    assert np.abs(b_c - b_n).max() <= 1e-9 * np.abs(b_n).max()


@pytest.mark.parametrize("rtol", [1e-6, 1e-9])
def test_compiled_and_numpy_runs_take_the_same_steps(monkeypatch, rtol):
    _same_steps(monkeypatch, 20, "radau13", rtol, 120)


@pytest.mark.parametrize("N, method", [(7, "radau13"), (13, "radau9"), (3, "radau13")])
def test_compiled_and_numpy_runs_take_the_same_steps_at_other_sizes(monkeypatch, N, method):
    """Sizes that are not multiples of the kernel's four-wide blocks (edge tiles of S, the
    Cholesky columns and the matrix-vector products left over) and radau9's three systems
    (its LU solves one by one, radau13's four side by side)."""
    _same_steps(monkeypatch, N, method, 1e-9, 60)


def test_saved_state_repeats_the_compiled_run_to_the_last_bit():
    cone = model.Cone.case2(12.0)
    solver = model.Solver(cone, 20, method="radau13", rtol=1e-8)
    assert solver.stepper.backend.name == "compiled"
    solver.advance_to(0.3 * cone.T_sc)
    state = solver.get_state()
    first = solver.advance_to(0.8 * cone.T_sc)
    solver.set_state(state)
    again = solver.advance_to(0.8 * cone.T_sc)
    assert np.array_equal(first.b, again.b) and first.F == again.F


def test_a_state_saved_with_the_kernel_goes_on_without_it(monkeypatch):
    """get_state where the kernel ran, set_state where it cannot (a new solver on another
    machine, or with CONEFMU_KERNEL=numpy): the run goes on in numpy, within the tolerance of
    the run that kept the kernel; and a numpy state goes on with the kernel."""
    cone = model.Cone.case2(12.0)
    solver = model.Solver(cone, 20, method="radau13", rtol=1e-8)
    solver.advance_to(0.3 * cone.T_sc)
    state = solver.get_state()
    with_kernel = solver.advance_to(0.8 * cone.T_sc)
    monkeypatch.setattr(kernel, "available", lambda: False)
    monkeypatch.setattr(kernel, "lib", lambda: None)          # nothing may call the kernel
    elsewhere = model.Solver(cone, 20, method="radau13", rtol=1e-8)
    elsewhere.set_state(state)
    without = elsewhere.advance_to(0.8 * cone.T_sc)
    assert elsewhere.stepper.backend.name == "numpy"
    assert abs(without.F - with_kernel.F) <= 1e-6 * abs(with_kernel.F)
    assert np.abs(without.b - with_kernel.b).max() <= 1e-6 * np.abs(with_kernel.b).max()
    numpy_state = elsewhere.get_state()
    monkeypatch.undo()
    back = model.Solver(cone, 20, method="radau13", rtol=1e-8)
    back.set_state(numpy_state)
    again = back.advance_to(1.2 * cone.T_sc)
    assert back.stepper.backend.name == "compiled" and back.status == "running"
    assert again.stage == 2 and np.isfinite(again.F)


def _python(code, env):
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                          text=True, env={**os.environ, **env}, timeout=300)


def test_library_is_built_once_into_the_cache_and_then_loaded(tmp_path):
    code = """
        from model.integrate import kernel
        import model, warnings
        warnings.simplefilter("error")
        assert kernel.available()
        s = model.Solver(model.Cone.case2(12.0), 8, method="radau13")
        assert s.stepper.backend.name == "compiled"
        print(sorted(p.name for p in kernel.cache_dir().iterdir() if p.suffix == ".so"))
    """
    env = {"CONEFMU_CACHE_DIR": str(tmp_path), "CONEFMU_KERNEL": ""}
    first = _python(code, env)
    assert first.returncode == 0, first.stderr
    built = list(tmp_path.rglob("radau_kernel-*.so"))
    assert len(built) == 1 and built[0].name in first.stdout
    mtime = built[0].stat().st_mtime_ns
    second = _python(code, env)
    assert second.returncode == 0, second.stderr
    assert built[0].stat().st_mtime_ns == mtime                     # loaded, not rebuilt


def test_a_library_others_could_have_written_is_not_loaded(tmp_path):
    """A shared library is code: in a folder anyone can write, a file of the right name
    (here a working copy, as a planted one would be) is left alone, and the kernel is built
    in a private folder instead."""
    shared = tmp_path / "shared"
    code = """
        import os, shutil, sys
        from model.integrate import kernel
        from model.core.cache import cache_dir
        name = kernel.library_name()
        planted = cache_dir() / name
        planted.parent.mkdir(parents=True)
        shutil.copy(sys.argv[1], planted)
        os.chmod(planted.parent, 0o777)
        lib = kernel.lib()
        assert lib is not None and lib._name != str(planted), lib._name
        assert any("another user could have written it" in e
                   for e in kernel.build_errors())
        print("ok")
    """
    done = subprocess.run([sys.executable, "-c", textwrap.dedent(code), kernel.lib()._name],
                          capture_output=True, text=True, timeout=300,
                          env={**os.environ, "CONEFMU_CACHE_DIR": str(shared),
                               "CONEFMU_KERNEL": "", "TMPDIR": str(tmp_path)})
    assert done.returncode == 0 and "ok" in done.stdout, done.stderr
    assert not list(tmp_path.glob("conefmu-kernel-*"))       # the private folder is gone


def test_without_a_compiler_radau13_runs_its_numpy_code(tmp_path):
    code = """
        import warnings
        import shutil
        from model.integrate import kernel
        import model
        kernel._compilers = lambda: []
        with warnings.catch_warnings():
            warnings.simplefilter("error")          # no compiler at all: no warning either
            assert kernel.lib() is None
        s = model.Solver(model.Cone.case2(12.0), 8, method="radau13")
        assert s.stepper.backend.name == "numpy"
        snap = s.advance_to(2 * model.Cone.case2(12.0).T_sc)
        assert s.status != "failed" and snap.stage == 2 and snap.F == snap.F, s.status
        print("ok")
    """
    done = _python(code, {"CONEFMU_CACHE_DIR": str(tmp_path), "CONEFMU_KERNEL": ""})
    assert done.returncode == 0 and "ok" in done.stdout, done.stderr


def test_a_broken_compiler_warns_and_falls_back(tmp_path):
    bad = tmp_path / "cc"
    bad.write_text("#!/bin/sh\necho 'cc: broken on purpose' >&2\nexit 1\n")
    bad.chmod(0o755)
    code = """
        import warnings
        from model.integrate import kernel
        kernel._compilers = lambda: [%r]
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            assert kernel.lib() is None
        assert any("numpy code" in str(w.message) and "broken on purpose" in str(w.message)
                   for w in caught), [str(w.message) for w in caught]
        print("ok")
    """ % str(bad)
    env = {"CONEFMU_CACHE_DIR": str(tmp_path / "cache"), "CONEFMU_KERNEL": "",
           "TMPDIR": str(tmp_path / "tmp")}
    (tmp_path / "tmp").mkdir()
    done = _python(code, env)
    assert done.returncode == 0 and "ok" in done.stdout, done.stderr
    assert not list(tmp_path.rglob("*.so")) and not list(tmp_path.rglob("*.tmp"))


def test_conefmu_kernel_selects_the_code(tmp_path):
    numpy_only = _python("""
        from model.integrate import kernel
        import model
        assert kernel.lib() is None
        s = model.Solver(model.Cone.case2(12.0), 8, method="radau13")
        assert s.stepper.backend.name == "numpy"
        print("ok")
    """, {"CONEFMU_KERNEL": "numpy"})
    assert numpy_only.returncode == 0 and "ok" in numpy_only.stdout, numpy_only.stderr
    must_build = _python("""
        from model.integrate import kernel
        kernel._compilers = lambda: []
        kernel.lib()
    """, {"CONEFMU_KERNEL": "c", "CONEFMU_CACHE_DIR": str(tmp_path)})
    assert must_build.returncode != 0
    assert "CONEFMU_KERNEL=c" in must_build.stderr and "could not be built" in must_build.stderr


def test_order_5_radau_is_not_affected():
    """Only radau9 and radau13 use the kernel; radau keeps LAPACK's 2N x 2N LU (its cost is
    calibrated on it, model.analysis.fidelity)."""
    solver = model.Solver(model.Cone.case2(12.0), 8, method="radau")
    assert solver.stepper.backend.name == "numpy" and solver.stepper.stages == 3


@pytest.mark.parametrize("motion", ["constant", "free", "prescribed"])
def test_output_states_in_c_equal_a_root_and_kinematics_in_numpy(motion):
    """The impact stage at output times (radau_kernel.c impact_states, what Solver.states
    and advance_to call with the kernel): inside the solver's last step, at its two ends and
    between, against scipy's brentq on t(a) = tau (3.20) with the step's dense output, then
    ImpactSystem.kinematics with the accelerations and B (3.40): every field to rounding."""
    from scipy.optimize import brentq

    from model.dynamics import loads
    cone = model.Cone.case2(12.0)
    motions = {"constant": None, "free": model.FreeDrop(300.0),
               "prescribed": model.PrescribedSpeed(lambda t: 12.0 - 900.0 * t)}
    solver = model.Solver(cone, 20, motion=motions[motion])
    solver.advance_to(0.5 * cone.T_sc)
    system, step = solver.system, solver.step
    t0, t1 = solver.t_step_start, solver.t_step_end
    taus = np.concatenate([[t0, t1], t0 + (t1 - t0) * np.linspace(0.01, 0.99, 9)])
    out = kernel.OutputKernel(system).states(taus, [step], [(step.a0, step.a1, t0, t1)],
                                             np.zeros(len(taus), dtype=np.intc))

    def t_of(a):
        return float(system.time(np.array([a]), step.y_many([a]))[0])
    a = np.array([brentq(lambda x, tau=tau: t_of(x) - tau, step.a0, step.a1, xtol=1e-15,
                         rtol=1e-15) if t0 < tau < t1 else (step.a0 if tau <= t0 else step.a1)
                  for tau in taus])
    k = system.kinematics(a, step.y_many(a), accel=True)
    ref = {"a": a, "adot": k.adot, "num": k.num, "z": k.z, "b": k.b, "bdot": k.bdot,
           "bddot": k.bddot, "f": k.f, "K_alpha_b": k.K_alpha_b,
           "v": np.broadcast_to(k.v, a.shape), "vdot": np.broadcast_to(k.vdot, a.shape),
           "B": loads.singular_coefficient(a, k.adot, k.num), "eu": (k.e * k.u).sum(axis=1)}
    for name, x in ref.items():
        scale = max(np.abs(x).max(), 1e-300)
        assert np.abs(out[name] - x).max() <= 1e-12 * scale, name
    assert abs(out["a"][0] - step.a0) == 0 and abs(out["a"][1] - step.a1) == 0
    if motion != "constant":
        assert np.ptp(ref["v"]) > 0 and np.abs(ref["vdot"]).min() > 0


def test_array_addresses_are_numpys_and_never_outlive_a_copy():
    """The kernel's fast address (the buffer protocol) is numpy's ctypes.data for writable,
    read-only, empty and non-contiguous arrays, and a packed buffer's kept addresses are
    not carried into a deep copy or a pickle (whose buffers lie elsewhere)."""
    import copy
    import pickle
    x = np.arange(12.0)
    ro = np.arange(3.0)
    ro.flags.writeable = False
    for a in (x, ro, np.empty(0), x[::2], x.reshape(3, 4)[:, 1:], np.zeros((2, 3), order="F")):
        assert kernel._addr(a) == a.ctypes.data
    it = kernel.IterationMatrices(4, 2, 1.0)
    first = it.args()
    assert it.args() == first and first[0] == it.buf.ctypes.data
    for other in (copy.deepcopy(it), pickle.loads(pickle.dumps(it)), copy.copy(it)):
        assert other.args()[0] == other.buf.ctypes.data
        assert other.args()[2:] == tuple(a - first[0] + other.buf.ctypes.data
                                         for a in first[2:])


def test_the_addresses_a_backend_holds_are_its_own_after_a_copy():
    """A compiled backend's hydrodynamic tables, method constants and motion are given to the
    C as addresses: a deep copy or a pickle of a running solver takes them again from its
    own arrays (a deep-copied solver whose original was dropped read freed memory and could
    crash the process)."""
    import copy
    import pickle
    solver = model.Solver(model.Cone.case1(), 8, motion=model.FreeDrop(5.0))
    solver.advance_to(0.3 * model.Cone.case1().T_sc)
    for other in (copy.deepcopy(solver), pickle.loads(pickle.dumps(solver))):
        backend = other.stepper.backend
        assert backend.name == "compiled"
        hy, meth, mo = backend.hydro, backend.method, backend.motion
        assert hy.tables + (hy.Kalpha,) == tuple(a.ctypes.data for a in hy.arrays)
        assert tuple(meth.pointers) == tuple(a.ctypes.data for a in meth.arrays)
        assert meth.address == meth.pointers.ctypes.data
        assert mo.P_address == mo.P.ctypes.data
        assert mo.address() != solver.stepper.backend.motion.address()


def test_bench_kernel_compares_two_kernels_and_their_runs(tmp_path):
    """bench/bench_kernel.py loads another kernel source beside this one and checks the two
    give the same run to the last bit: the same source passes, one with a sum taken in
    another order (the added mass's Gauss sum from the last point down) is caught."""
    script = Path(__file__).resolve().parents[1] / "bench" / "bench_kernel.py"
    src = kernel.SOURCE.read_text()
    old = "for (int gq = 0; gq < G; gq++) acc += wt[gq] * Qg[(size_t)gq * N + r];"
    assert src.count(old) == 1
    other = tmp_path / "reordered.c"
    other.write_text(src.replace(old, "for (int gq = G - 1; gq >= 0; gq--) "
                                      "acc += wt[gq] * Qg[(size_t)gq * N + r];"))
    same = tmp_path / "same.c"
    same.write_text(src)
    outcomes = {}
    for f in (same, other):
        proc = subprocess.run([sys.executable, str(script), "--source", str(f), "--rounds", "1",
                               "--runs", "1", "--N", "8"], capture_output=True, text=True,
                              timeout=300)
        summary = json.loads(proc.stdout.strip().splitlines()[-1].removeprefix("SUMMARY "))
        outcomes[f.name] = (proc.returncode, summary["same_run"])
    assert outcomes == {"same.c": (0, True), "reordered.c": (1, False)}
