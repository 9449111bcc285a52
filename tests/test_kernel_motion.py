"""The compiled Radau kernel with an entry motion, y = (b, p, t) (docs/physics.md "Entry
motion", M.7), against the numpy code, which evaluates ImpactSystem in Python.

Each compiled piece is checked against an independent computation, for a free drop and a
prescribed speed: the C stage right-hand sides against ImpactSystem.rhs; the C speed v(t)
against Pieces.values; the reduced N x N solve with the t row (x_t = r_t / s, r_b + w r_t /
(s a'), G^-1 = M_free or M) and Sherman-Morrison on 2N + 1 against a dense solve of s I - J
with J from ImpactSystem.jacobian; the end point (slope, Jacobian parts with w) against
ImpactSystem.point and jacobian_parts. Whole runs with and without the kernel take the same
steps and agree far below the tolerance; a saved state continues across the backends; the
pieces of a prescribed speed that grow during the run (a callable sampled as far as asked,
pieces added from outside) reach the kernel.
"""

from __future__ import annotations

import ctypes
import math

import numpy as np
import pytest

import model
from model import FreeDrop, PrescribedSpeed
from model.dynamics.motion import MotionError
from model.dynamics.wagner import contact_speed
from model.integrate import kernel

pytestmark = pytest.mark.skipif(not kernel.available(), reason="no C compiler on this machine")

CASE1, CASE2 = model.Cone.case1(), model.Cone.case2(12.0)
BACKENDS_AGREE = 10.0       # whole runs of the two backends: within 10 rtol (see below)
T1, V1 = CASE1.T_sc, CASE1.V
SAMPLES = np.linspace(-0.5, 3.5, 200)


def _v(tau):
    return 1.0 - 0.25 * np.sin(1.5 * tau)


MOTIONS = {
    "free-drop-case2-1500kg": (CASE2, lambda: FreeDrop(1500.0)),
    "free-drop-case1-5kg": (CASE1, lambda: FreeDrop(5.0)),
    "prescribed-callable": (CASE1, lambda: PrescribedSpeed(
        lambda t: V1 * _v(t / T1), dVdt=lambda t: -0.375 * V1 / T1 * math.cos(1.5 * t / T1))),
    "prescribed-samples": (CASE1, lambda: PrescribedSpeed(SAMPLES * T1, V1 * _v(SAMPLES))),
}
FREE_AND_PRESCRIBED = ["free-drop-case2-1500kg", "prescribed-samples"]


def _numpy_only(monkeypatch):
    monkeypatch.setattr(kernel, "available", lambda: False)


def _mid_run(name, rtol=1e-8, until=0.4):
    cone, make = MOTIONS[name]
    solver = model.Solver(cone, 20, method="radau13", rtol=rtol, motion=make())
    assert solver.stepper.backend.name == "compiled"
    solver.advance_to(until * cone.T_sc)
    return solver


def _perturbed(y, size, seed):
    """y moved by `size` of each block's largest entry, at random (b, p and t)."""
    rng = np.random.default_rng(seed)
    N = (len(y) - 1) // 2
    scale = np.concatenate([np.full(N, np.abs(y[:N]).max()), np.full(N, np.abs(y[N:2 * N]).max()),
                            [abs(y[-1])]])
    return y + size * scale * rng.standard_normal(len(y))


# -------------------------------------------------------------------------- pieces
def test_the_c_prescribed_speed_is_the_python_one():
    """v(t) and v'(t) of the cubic pieces in C (bisection for the piece) against
    Pieces.values: inside pieces, on the breaks, before the first one and on the last one
    (both clipped to the end pieces, as numpy's searchsorted and clip do)."""
    solver = model.Solver(CASE1, 8, motion=MOTIONS["prescribed-samples"][1]())
    pieces = solver.motion.pieces
    motion = kernel.MotionArrays(solver.system.compiled_inputs()[3], CASE1.gamma)
    b = np.asarray(pieces.breaks)
    t = np.concatenate([b, 0.5 * (b[1:] + b[:-1]), b[:-1] + 1e-13, [b[0] - 0.1, b[-1]],
                        np.random.default_rng(5).uniform(b[0], b[-1], 300)])
    v_c, vd_c = kernel.prescribed_speed(motion, t)
    v_p, vd_p = pieces.values(t)[:2]
    np.testing.assert_allclose(v_c, v_p, rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(vd_c, vd_p, rtol=1e-14, atol=1e-14)


def test_the_c_wagner_condition_with_a_speed_mirrors_the_python_one():
    """(M9): num = v - Q.b' with the body's speed v, in C and in Python (dynamics/wagner.py
    contact_speed), on random states including the signs that make it fail."""
    rng = np.random.default_rng(8)
    b, bdot, Q, dQ = (rng.standard_normal((50, 20)) for _ in range(4))
    v = rng.uniform(-0.5, 2.0, 50)
    num_c, den_c = kernel.wagner(b, bdot, Q, dQ, v)
    num_p, den_p = contact_speed(b, bdot, Q, dQ, v)
    np.testing.assert_allclose(num_c, num_p, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(den_c, den_p, rtol=1e-13, atol=1e-13)
    assert (num_c < 0).any() and (num_c > 0).any()


# -------------------------------------------------------------- the pieces of a step
@pytest.mark.parametrize("name", list(MOTIONS))
def test_stage_right_hand_sides_equal_the_impact_system_rhs(name):
    """The seven stage right-hand sides the C Newton iteration evaluates, (M21)-(M22) with
    the stage tables (e, u = M^-1 e, m_eff), against ImpactSystem.rhs at the same points;
    and a stage where (M9) fails (a' <= 0) is rejected by both."""
    solver = _mid_run(name)
    st, system = solver.stepper, solver.system
    backend = st.backend
    a = st.a + 0.03 * st.nodes
    tables = backend.stage_tables(a)
    Z = _perturbed(st.y, 1e-3, 2)[None] - st.y + np.zeros((len(a), 1))
    Z *= np.linspace(0.2, 1.0, len(a))[:, None]
    F_c = kernel.stage_rhs(tables, backend.hydro, backend.gamma, st.y, Z, backend.motion)
    F_p = system.rhs(a, st.y + Z)
    assert F_c is not None and np.all(np.isfinite(F_p))
    assert np.abs(F_c - F_p).max() <= 1e-13 * np.abs(F_p).max()
    N = system.N
    Z_bad = Z.copy()
    Z_bad[3, N:2 * N] += 50.0 * system.P               # b' far past v: num = v - Q.b' < 0
    assert np.isnan(system.rhs(a, st.y + Z_bad)).any()
    assert kernel.stage_rhs(tables, backend.hydro, backend.gamma, st.y, Z_bad,
                            backend.motion) is None


@pytest.mark.parametrize("name", FREE_AND_PRESCRIBED)
def test_reduced_solve_with_the_t_row_equals_a_dense_solve(name):
    """(s_k I - J)^-1 r by the kernel's N x N elimination with the t row and
    Sherman-Morrison on 2N + 1 entries, against a dense complex solve of s_k I - J with J
    from ImpactSystem.jacobian (numpy), for the real and each complex s_k."""
    solver = _mid_run(name)
    st, system = solver.stepper, solver.system
    a, y = st.a, st.y
    J = system.jacobian(a, y)
    parts = system.jacobian_parts(a, y)
    assert len(parts) == 5 and np.abs(parts[4]).max() > 0    # the t column w is not zero
    h = 0.02
    sv = np.concatenate([[st.k["mu_real"] / h], st.k["mu_complex"] / h])
    it = kernel.factor(sv, parts, system.K_alpha)
    r = np.random.default_rng(3).standard_normal(len(y))
    for k, s in enumerate(sv):
        x = kernel.solve(it, k, r)
        dense = np.linalg.solve(s * np.eye(len(y)) - J, r.astype(complex)).real
        assert np.abs(x - dense).max() <= 1e-11 * np.abs(dense).max(), k


@pytest.mark.parametrize("name", list(MOTIONS))
def test_end_point_slope_and_jacobian_parts_equal_the_numpy_ones(name):
    """At a step's end (the last stage, c = 1) the C gives t, (M9)'s terms, the slope and the
    Jacobian parts (a', G^-1, u, g, w) (M23): against ImpactSystem.point and jacobian_parts
    (G^-1 there is the inverse of M^-1 + (2 pi/gamma) u u^T / m_eff, here M_free directly)."""
    solver = _mid_run(name)
    system, st = solver.system, solver.stepper
    backend = st.backend
    backend.stage_tables(st.a + st.h * st.nodes)
    a1 = float(st.a + st.h * st.nodes[-1])
    y = _perturbed(st.y, 1e-3, 1)
    c, n = backend.end_point(a1, y), system.point(a1, y)
    assert c.parts is not None and n.parts is None
    for label in ("t", "num", "den", "slope"):
        x, ref = np.asarray(getattr(c, label)), np.asarray(getattr(n, label))
        assert np.abs(x - ref).max() <= 1e-12 * max(np.abs(ref).max(), 1e-300), label
    ref_parts = system.jacobian_parts(a1, y)
    for label, x, ref in zip(("adot", "G^-1", "u", "g", "w"), c.parts, ref_parts, strict=True):
        x, ref = np.asarray(x), np.asarray(ref)
        assert np.abs(x - ref).max() <= 1e-11 * max(np.abs(ref).max(), 1e-300), label


@pytest.mark.parametrize("name", list(MOTIONS))
def test_a_point_anywhere_in_c_equals_the_numpy_one(name):
    """CompiledBackend.point, the Point where an input's interval cuts a step short
    (Solver._truncate through RadauIIA.restart): the kernel's tables at that a alone, then
    the end point's C; against ImpactSystem.point and jacobian_parts at a mid-step a."""
    solver = _mid_run(name)
    system, st = solver.system, solver.stepper
    a = float(st.a + 0.37 * st.h)
    y = _perturbed(st.y, 1e-3, 2)
    c, n = st.backend.point(a, y), system.point(a, y)
    for label in ("t", "num", "den", "slope"):
        x, ref = np.asarray(getattr(c, label)), np.asarray(getattr(n, label))
        assert np.abs(x - ref).max() <= 1e-12 * max(np.abs(ref).max(), 1e-300), label
    for label, x, ref in zip(("adot", "G^-1", "u", "g", "w"), c.parts,
                             system.jacobian_parts(a, y), strict=True):
        x, ref = np.asarray(x), np.asarray(ref)
        assert np.abs(x - ref).max() <= 1e-11 * max(np.abs(ref).max(), 1e-300), label


# ----------------------------------------------------------------------- whole runs
def _run(name, rtol, t_frac=2.5):
    cone, make = MOTIONS[name]
    t = np.linspace(0.0, t_frac * cone.T_sc, 120)
    solver = model.Solver(cone, 20, method="radau13", rtol=rtol, motion=make())
    snaps = solver.sample(t)
    return solver, {k: np.array([getattr(s, k) for s in snaps]) for k in ("F", "b", "V", "z")}


@pytest.mark.parametrize("rtol", [1e-7, 1e-8])
@pytest.mark.parametrize("name", list(MOTIONS))
def test_compiled_and_numpy_motion_runs_take_the_same_steps(monkeypatch, name, rtol):
    """The same nsteps, nfev within 2 %, F, b, V and z within 10 rtol of their largest values
    (BACKENDS_AGREE). Measured with the shell at rest at contact under a frame that does not
    accelerate (gs = 0): 4e-10. Where the frame accelerates at contact (gs != 0: the free
    drops, the prescribed speeds here) the first step's error estimate is a cancellation at
    rounding level (f0 + Z^T e / h, f0 holding gs P / a'), the two backends' roundings
    differ, and the step-size control carries it into steps that differ by 1e-4 of their
    size: the runs then differ by their integration error, 2.6e-8 of the peak force at rtol
    1e-8. The per-evaluation agreement (1e-13) is the tests above."""
    solver_c, c = _run(name, rtol)
    _numpy_only(monkeypatch)
    solver_n, n = _run(name, rtol)
    assert solver_c.stepper.backend.name == "compiled"
    assert solver_n.stepper.backend.name == "numpy"
    # The steps alike; their Newton iterations may stop one iteration apart where a
    # convergence test sits at rounding level: nfev 1163 against 1170 (0.6 %) for the 1500 kg
    # drop at rtol 1e-7 on one machine, equal on another (CI)
    assert solver_c.nsteps == solver_n.nsteps
    assert abs(solver_c.nfev - solver_n.nfev) <= 0.02 * solver_n.nfev
    for key in ("F", "b", "V", "z"):
        assert np.abs(c[key] - n[key]).max() <= BACKENDS_AGREE * rtol * np.abs(n[key]).max(), \
            key


@pytest.mark.parametrize("name", FREE_AND_PRESCRIBED)
def test_saved_state_repeats_the_compiled_motion_run_to_the_last_bit(name):
    solver = _mid_run(name, until=0.3)
    cone = solver.cone
    state = solver.get_state()
    first = solver.advance_to(0.8 * cone.T_sc)
    solver.set_state(state)
    again = solver.advance_to(0.8 * cone.T_sc)
    assert np.array_equal(first.b, again.b) and first.F == again.F and first.V == again.V


@pytest.mark.parametrize("name", FREE_AND_PRESCRIBED)
def test_a_motion_state_goes_on_across_backends(monkeypatch, name):
    """get_state where the kernel ran, set_state where it cannot: the run goes on in numpy
    within the tolerance of the run that kept the kernel; and a numpy state goes on with the
    kernel through t*."""
    cone, make = MOTIONS[name]
    solver = _mid_run(name, until=0.3)
    state = solver.get_state()
    with_kernel = solver.advance_to(0.8 * cone.T_sc)
    monkeypatch.setattr(kernel, "available", lambda: False)
    monkeypatch.setattr(kernel, "lib", lambda: None)          # nothing may call the kernel
    elsewhere = model.Solver(cone, 20, method="radau13", rtol=1e-8, motion=make())
    elsewhere.set_state(state)
    without = elsewhere.advance_to(0.8 * cone.T_sc)
    assert elsewhere.stepper.backend.name == "numpy"
    for key in ("F", "V", "z"):
        x, ref = getattr(without, key), getattr(with_kernel, key)
        assert abs(x - ref) <= 1e-6 * abs(ref), key
    assert np.abs(without.b - with_kernel.b).max() <= 1e-6 * np.abs(with_kernel.b).max()
    numpy_state = elsewhere.get_state()
    monkeypatch.undo()
    back = model.Solver(cone, 20, method="radau13", rtol=1e-8, motion=make())
    back.set_state(numpy_state)
    again = back.advance_to(1.5 * cone.T_sc)
    assert back.stepper.backend.name == "compiled" and back.status == "running"
    assert again.stage == 2 and np.isfinite(again.F) and np.isfinite(again.V)


def test_a_callable_speed_grows_its_pieces_from_the_kernel(monkeypatch):
    """A callable V(t) is sampled in cubic pieces as far as the run asks: when a stage of the
    C iteration lies past the last piece, the pieces are added (Pieces.ensure) and the
    attempt made again, so the kernel's run asks for the same pieces as numpy's."""
    solver_c, c = _run("prescribed-callable", 1e-8)
    pieces_c = list(solver_c.motion.pieces.breaks)
    assert len(pieces_c) > 100                                # it did grow, step by step
    _numpy_only(monkeypatch)
    solver_n, n = _run("prescribed-callable", 1e-8)
    assert pieces_c == list(solver_n.motion.pieces.breaks)
    assert np.abs(c["F"] - n["F"]).max() <= BACKENDS_AGREE * 1e-8 * np.abs(n["F"]).max()


def test_pieces_added_from_outside_reach_the_kernel(monkeypatch):
    """Pieces appended between two advances (as an input-driven motion adds each
    communication interval) are read by the kernel: the run equals numpy's; past the last
    piece the kernel's run stops with numpy's MotionError."""
    tau = np.linspace(-0.5, 0.6, 60)
    runs = {}
    for mode in ("compiled", "numpy"):
        if mode == "numpy":
            _numpy_only(monkeypatch)
        solver = model.Solver(CASE1, 20, rtol=1e-8,
                              motion=PrescribedSpeed(tau * T1, V1 * _v(tau)))
        assert solver.stepper.backend.name == mode
        first = solver.advance_to(0.3 * T1)
        pieces = solver.motion.pieces
        while pieces.end < 3.0:                    # continue with cubic Hermite pieces
            t0, h = pieces.end, 0.05
            t1 = t0 + h
            y0, y1 = _v(t0), _v(t1)
            d0, d1 = -0.375 * math.cos(1.5 * t0), -0.375 * math.cos(1.5 * t1)
            pieces.append(t1, [y0, d0, (3 * (y1 - y0) / h - 2 * d0 - d1) / h,
                               (d0 + d1 - 2 * (y1 - y0) / h) / h**2])
        later = solver.advance_to(1.2 * T1)
        with pytest.raises(MotionError, match="past the prescribed speed.s last sample"):
            model.Solver(CASE1, 20, rtol=1e-8,
                         motion=PrescribedSpeed(tau * T1, V1 * _v(tau))).advance_to(T1)
        runs[mode] = (solver.nsteps, first.F, later.F, later.V, later.b)
    c, n = runs["compiled"], runs["numpy"]
    assert c[0] == n[0]
    tol = BACKENDS_AGREE * 1e-8
    assert abs(c[1] - n[1]) <= tol * abs(n[1]) and abs(c[2] - n[2]) <= tol * abs(n[2])
    assert abs(c[3] - n[3]) <= 1e-12 * n[3]
    assert np.abs(c[4] - n[4]).max() <= tol * np.abs(n[4]).max()


def test_constant_speed_from_a_height_runs_on_the_kernel(monkeypatch):
    """ConstantSpeed with z0 > 0: the impact stage starts at t_c = z0 / (R sin beta); the
    kernel's end point adds it to t(a) (3.20) as ImpactSystem.point does (before, the kernel's
    run stopped with 'time decreased' at the first step)."""
    t = np.linspace(0.0, 3 * T1, 60)
    res_c = model.simulate(CASE1, 12, t_eval=t, z0=0.01, rtol=1e-8)
    _numpy_only(monkeypatch)
    res_n = model.simulate(CASE1, 12, t_eval=t, z0=0.01, rtol=1e-8)
    assert abs(res_c.t_star - res_n.t_star) <= 1e-12 * res_n.t_star
    assert np.abs(res_c.F - res_n.F).max() <= 1e-9 * np.abs(res_n.F).max()
    assert np.all(res_c.F[t < 0.01 / CASE1.V] == 0)


def test_an_input_speed_runs_alike_on_the_kernel_and_numpy(monkeypatch):
    """An input speed (the FMU's motion = input) given one interval at a time, its last
    piece extrapolated by the stages and the steps cut at its end: the kernel follows numpy
    to 1e-9. A state saved mid-impact, restored into the running solver and continued with
    another input gives, to the last bit, the run of a fresh solver driven with that input
    (the pieces are replaced in place: the kernel's copy must follow them)."""
    h = 0.05 * T1
    times = np.arange(1, 25) * h

    def drive(solver, ts, scale=1.0):
        out = []
        for t in ts:
            solver.motion.extend(t - h, t, scale * V1 * _v((t - h) / T1))
            out.append(solver.advance_to(t).F)
        return out

    def new():
        return model.Solver(CASE1, 12, rtol=1e-8, motion=model.dynamics.motion.InputSpeed())
    runs = {}
    for mode in ("compiled", "numpy"):
        if mode == "numpy":
            _numpy_only(monkeypatch)
        solver = new()
        F = drive(solver, times[:11])
        saved = solver.get_state()
        F += drive(solver, times[11:])
        assert solver.stepper.backend.name == mode
        solver.set_state(saved)
        other = drive(solver, times[11:], 0.98)
        fresh = new()
        drive(fresh, times[:11])
        assert drive(fresh, times[11:], 0.98) == other, mode
        assert other != F[11:]
        runs[mode] = np.array(F)
    c, n = runs["compiled"], runs["numpy"]
    assert np.abs(c - n).max() <= 1e-9 * np.abs(n).max()


def test_the_kernel_reads_the_pieces_where_they_are_now():
    """The C reads an input's pieces in motion.Pieces' own buffers (no copy per
    communication step): after pieces added past a doubling of the buffers (which moves
    them) and after a restore to fewer of them, the Motion the kernel is given has
    the count, the addresses and the values of the pieces as they are then."""
    solver = model.Solver(CASE1, 8, motion=model.dynamics.motion.InputSpeed())
    pieces = solver.motion.pieces
    h = 0.01 * T1
    compiled = None

    def check():
        c = ctypes.cast(compiled.address(), ctypes.POINTER(kernel._Motion)).contents
        n = len(pieces.coef)
        assert c.np == n and c.extrapolate == 1
        breaks = np.ctypeslib.as_array(ctypes.cast(c.breaks, ctypes.POINTER(ctypes.c_double)),
                                       (n + 1,))
        coef = np.ctypeslib.as_array(ctypes.cast(c.coef, ctypes.POINTER(ctypes.c_double)),
                                     (n, 4))
        assert (breaks == pieces.break_array).all() and (coef == pieces.coef).all()
        assert c.coef == pieces.coef.ctypes.data              # read in place, not a copy

    seen = set()
    for k in range(40):
        solver.motion.extend(k * h, (k + 1) * h, V1 * (1.0 - 0.01 * k))
        solver.advance_to((k + 1) * h)
        if solver.stepper is None:                             # not in the water yet
            continue
        compiled = compiled or solver.stepper.backend.motion
        check()
        seen.add(pieces.coef.ctypes.data)
        if k == 20:
            state = solver.get_state_data()
    assert len(seen) > 1                                        # the buffers did move
    gP = np.ctypeslib.as_array(ctypes.cast(
        ctypes.cast(compiled.address(), ctypes.POINTER(kernel._Motion)).contents.gP,
        ctypes.POINTER(ctypes.c_double)), (8,))
    assert (gP == solver.motion.gs * compiled.P).all()
    solver.set_state_data(state)                                # back to fewer pieces
    check()
    assert len(pieces.coef) == 21


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
def test_a_copied_input_run_goes_on_with_its_own_pieces(how):
    """A solver with an input, deep-copied or pickled mid-run (the kernel's Motion holds
    addresses, which a copy must not keep: it builds its own), continues as the original
    would have to the last bit, after the original went on with another input and was
    dropped."""
    import copy
    import gc
    import pickle
    h = 0.02 * T1

    def drive(solver, ks, scale=1.0):
        out = []
        for k in ks:
            solver.motion.extend(k * h, (k + 1) * h, scale * V1 * _v(k * h / T1))
            out.append(solver.advance_to((k + 1) * h).F)
        return out

    solver = model.Solver(CASE1, 12, rtol=1e-8, motion=model.dynamics.motion.InputSpeed())
    drive(solver, range(30))
    other = copy.deepcopy(solver) if how == "deepcopy" else pickle.loads(pickle.dumps(solver))
    drive(solver, range(30, 60), 0.9)                             # moves its buffers
    del solver
    gc.collect()
    fresh = model.Solver(CASE1, 12, rtol=1e-8, motion=model.dynamics.motion.InputSpeed())
    drive(fresh, range(30))
    assert drive(other, range(30, 60)) == drive(fresh, range(30, 60))
