"""Robustness of the model (issue 6, model side): bad input, long runs, cache faults, fuzzing.

* Inputs (item 1): every parameter of Cone, Solver, simulate and Result.w / strains / pressure
  is checked; the message names the parameter, the value and the allowed range. Non-numbers,
  bools included, raise TypeError; numbers outside the range ValueError; numpy scalars are
  numbers. Warnings, not errors, where the Wagner model is outside its comfort zone.
* Long runs (item 5): the penetration stage to 1000 T_sc in small communication steps stays
  bounded and keeps its energy to 1e-10.
* Cache faults (item 6), beyond tests/test_modal_core.py (garbage, truncated and empty files; a
  cache folder that cannot be created): a flipped bit, a foreign file, a well-formed file with
  wrong arrays, a folder in the file's place, a writer killed mid-write; a read-only cache
  folder, for real even as root; two processes building the same tables at once.
* Fuzz: random parameter sets, a third of them invalid, through simulate.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import shutil
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from model import (Cone, Solver, SolverError, WagnerBreakdown, get_tables, simulate)
from model.core.tables import clear_memory_cache
from model.core.cache import cache_dir
from model.core.hydro import HydroTables
from model.core.modes import PlateModes
from model.core.shell import stiffness_T

DEG = math.pi / 180.0
REPO = Path(__file__).resolve().parents[1]
DOCUMENTED = (ValueError, TypeError, WagnerBreakdown, SolverError)


pytestmark = pytest.mark.usefixtures("fresh_table_cache")


def _raises(exc_type, call, *fragments):
    """call() raises exc_type with every fragment in its message; returns the message."""
    with pytest.raises(exc_type) as info:
        call()
    message = str(info.value)
    for fragment in fragments:
        assert fragment in message, f"{fragment!r} not in {message!r}"
    return message


# ============================================================================================
# 1. Inputs
# ============================================================================================
CONE_RANGE = {"h": "> 0 m", "beta": "> 0 rad", "V": "> 0 m/s", "R": "> 0 m", "E": "> 0 Pa",
              "rho_s": "> 0 kg/m^3", "nu": "(0, 0.5)", "rho": "> 0 kg/m^3"}
NOT_NUMBERS = [True, False, np.bool_(True), "0.01", None, 1 + 0j, [0.01], np.array([0.01])]
_CONE_BAD_VALUES = [(name, v) for name in CONE_RANGE
                    for v in (math.nan, math.inf, -math.inf, 0.0, -1.0)] \
    + [("nu", 0.5), ("nu", 0.7), ("beta", 31 * DEG), ("beta", 10.0)]


@pytest.mark.parametrize("name, value", _CONE_BAD_VALUES,
                         ids=[f"{n}={v!r}" for n, v in _CONE_BAD_VALUES])
def test_cone_out_of_range_names_parameter_value_and_range(name, value):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        message = _raises(ValueError, lambda: Cone(**{name: value}), f"{name} must", repr(value))
    if name == "beta" and 0 < value < math.inf:
        assert "(0, 30] deg" in message and "radians" in message
    else:
        assert CONE_RANGE[name] in message, message


@pytest.mark.parametrize("name", list(CONE_RANGE))
@pytest.mark.parametrize("value", NOT_NUMBERS, ids=repr)
def test_cone_rejects_non_numbers_and_bools(name, value):
    _raises(TypeError, lambda: Cone(**{name: value}), f"{name} must be a real number",
            repr(value), CONE_RANGE[name])


def test_cone_h_not_below_R():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        _raises(ValueError, lambda: Cone(h=0.2, R=0.1), "h must be smaller than R = 0.1 m",
                "h = 0.2 m")


@pytest.mark.parametrize("kind", [np.float64, np.float32, np.array, "int"])
def test_cone_accepts_numpy_scalars_as_plain_floats(kind):
    ref = Cone(h=0.0078125, beta=0.125, V=12.0, R=1.0, E=1.5 * 2.0**37, rho_s=7850.0, nu=0.25,
               rho=1000.0)
    conv = (lambda v: np.int64(v) if float(v).is_integer() else np.float64(v)) \
        if kind == "int" else kind
    cone = Cone(**{k: conv(getattr(ref, k)) for k in CONE_RANGE})
    assert cone == ref                                  # binary fractions: exact in float32
    assert all(type(getattr(cone, k)) is float for k in CONE_RANGE)
    assert hash(cone) == hash(ref)


@pytest.mark.parametrize("changes, group", [(dict(V=1e200), "alpha"), (dict(V=1e-200), "alpha"),
                                            (dict(R=1e-100, h=1e-102), "omega_scale")])
def test_cone_rejects_groups_outside_float_range(changes, group):
    _raises(ValueError, lambda: Cone(**changes), f"derived group {group} =", "too far apart")


def test_cone_warns_outside_the_wagner_comfort_zone():
    with pytest.warns(UserWarning, match=r"beta = 25\.0 deg is above 20 deg"):
        Cone(beta=25 * DEG)
    with pytest.warns(UserWarning, match=r"h/R = 0\.06 is above 0\.05"):
        Cone(h=0.06, R=1.0)
    with pytest.warns(UserWarning) as record:
        Cone(beta=30 * DEG, h=0.1)
    assert len(record) == 2
    with warnings.catch_warnings():
        warnings.simplefilter("error")                  # on the bounds and at the presets: none
        Cone(beta=20 * DEG * (1 - 1e-12), h=0.05, R=1.0)
        Cone.case1()
        Cone.case2()


def test_cone_warning_points_at_the_caller():
    with pytest.warns(UserWarning) as record:
        Cone(beta=25 * DEG)
    assert record[0].filename == __file__


# ----------------------------------------------------------------------------------- Solver
_SOLVER_BAD = [
    *[("n_modes", v, ValueError, "1..200") for v in (0, -1, 201, 2.5, math.nan, math.inf)],
    *[("n_modes", v, TypeError, "1..200") for v in (True, "4", None, 4 + 0j)],
    *[("method", v, ValueError, "radau") for v in ("rk4", "RADAU", None, 3, ["radau"])],
    *[("model", v, ValueError, "shell") for v in ("beam", None, ["shell"])],
    *[("rtol", v, ValueError, "[1e-13, 0.1)") for v in (0.0, 1e-14, 0.1, -1e-6, math.nan,
                                                        math.inf)],
    *[("rtol", v, TypeError, "[1e-13, 0.1)") for v in (True, "1e-6", None)],
    *[("atol", v, ValueError, "(0, 0.1)") for v in (0.0, -1.0, 0.1, math.nan, math.inf)],
    *[("atol", v, TypeError, "(0, 0.1)") for v in (True, "1e-9")],
    *[("da", v, ValueError, "[1e-07, 0.1]") for v in (0.0, 1e-8, 0.2, math.nan, -1e-4)],
    *[("da", v, TypeError, "[1e-07, 0.1]") for v in (True, "1e-4", None)],
]


@pytest.mark.parametrize("name, value, exc, allowed", _SOLVER_BAD,
                         ids=[f"{n}={v!r}" for n, v, _, _ in _SOLVER_BAD])
def test_solver_parameters(name, value, exc, allowed):
    """Every option is checked whichever method uses it (da with radau, rtol with paper-rk4)."""
    cone = Cone()
    message = _raises(exc, lambda: Solver(cone, **{"n_modes": 4, name: value}), name, allowed)
    assert repr(value) in message or str(value) in message, message
    if name in ("rtol", "atol", "da"):
        for method in ("radau", "paper-rk4", "RK45"):
            _raises(exc, lambda m=method: Solver(cone, n_modes=4, method=m, **{name: value}),
                    name)


def test_solver_accepts_numpy_numbers():
    cone = Cone()
    s = Solver(cone, n_modes=np.int64(4), rtol=np.float32(1e-6), atol=np.float64(1e-9),
               da=np.float64(1e-3))
    assert s.n_modes == 4 and type(s.n_modes) is int
    assert Solver(cone, n_modes=4.0).n_modes == 4
    assert Solver(cone, n_modes=np.array(4)).n_modes == 4
    _raises(TypeError, lambda: Solver("case2", n_modes=4), "cone must be a model.Cone")


@pytest.mark.parametrize("t, exc", [(math.nan, ValueError), (math.inf, ValueError),
                                    (-1e-3, ValueError), (True, TypeError), ("0.001", TypeError),
                                    (None, TypeError), (np.array([1e-3]), TypeError)],
                         ids=repr)
def test_advance_to_checks_time(t, exc):
    solver = Solver(Cone(), n_modes=4)
    _raises(exc, lambda: solver.advance_to(t), "t must", ">= 0 s")
    assert solver.status == "running"                   # a bad call leaves the solver usable
    assert solver.advance_to(np.int64(0)).a == 0.0
    assert solver.advance_to(np.float32(1e-4)).stage == 1


# --------------------------------------------------------------------------------- simulate
_SIM_BAD = [
    *[(dict(t_end=v), ValueError, ("t_end must", "> 0 s", repr(v)))
      for v in (0.0, -1.0, math.nan, math.inf)],
    *[(dict(t_end=v), TypeError, ("t_end must", repr(v))) for v in (True, "0.01", [0.01])],
    (dict(t_eval=[]), ValueError, ("t_eval must be a non-empty 1-D array", "(0,)")),
    (dict(t_eval=[[0.0, 1e-3]]), ValueError, ("t_eval", "1-D", "(1, 2)")),
    (dict(t_eval=5e-3), ValueError, ("t_eval", "1-D")),
    *[(dict(t_eval=[0.0, v]), ValueError, ("t_eval must hold finite times >= 0 s",
                                           repr(v), "index 1"))
      for v in (math.nan, math.inf, -1e-3)],
    (dict(t_eval=[2e-3, 1e-3]), ValueError, ("sorted", "0.002", "0.001")),
    (dict(t_eval=[0.0, 2e-3], t_end=1e-3), ValueError, ("[0, t_end] = [0, 0.001] s", "0.002")),
    *[(dict(t_eval=v), TypeError, ("t_eval must hold real numbers",))
      for v in ([0.0, True], np.array([True, False]), ["0.001"], [0.0, None], [1e-3 + 0j],
                "0.001")],
    (dict(n_modes=0), ValueError, ("n_modes", "1..200")),
    (dict(n_modes=True), TypeError, ("n_modes", "1..200")),
    (dict(method="nope"), ValueError, ("method", "radau")),
    (dict(model="nope"), ValueError, ("model", "shell")),
    (dict(rtol=math.nan), ValueError, ("rtol", "nan")),
    (dict(atol=-1.0), ValueError, ("atol", "-1.0")),
    (dict(da=True), TypeError, ("da", "True")),
]


@pytest.mark.parametrize("kwargs, exc, fragments", _SIM_BAD, ids=[repr(k) for k, _, _ in _SIM_BAD])
def test_simulate_parameters(kwargs, exc, fragments):
    kwargs = {"n_modes": 4, **kwargs}
    _raises(exc, lambda: simulate(Cone(), **kwargs), *fragments)


def test_simulate_accepts_numpy_times_and_checks_the_cone():
    cone = Cone()
    t = np.linspace(0.0, 2.0 * cone.T_sc, 5)
    ref = simulate(cone, n_modes=4, t_eval=t)
    for t_eval in (list(t), [np.float64(v) for v in t], t.astype(np.longdouble)):
        np.testing.assert_array_equal(simulate(cone, n_modes=4, t_eval=t_eval).a, ref.a)
    assert simulate(cone, n_modes=4, t_end=np.float32(1e-3), t_eval=np.zeros(1)).a[0] == 0.0
    assert simulate(cone, n_modes=4, t_eval=np.array([0, 0], dtype=np.int64)).a[0] == 0.0
    _raises(TypeError, lambda: simulate({"h": 0.01}), "cone must be a model.Cone")


# ----------------------------------------------------------- Result.w, strains, pressure
@pytest.fixture(scope="module")
def small_result():
    cone = Cone()
    return simulate(cone, n_modes=4, t_eval=np.linspace(0.0, 2.0 * cone.T_sc, 7))


_POS_BAD = [(v, ValueError, ("must lie in", repr(v))) for v in (math.nan, math.inf, -1e-3, 1.01)] \
    + [(v, TypeError, ("must hold real numbers",)) for v in (True, "0.5", None, [0.5, True],
                                                            np.array([True]), 0.5 + 0j)] \
    + [([[0.1, 0.2]], ValueError, ("1-D array", "(1, 2)"))]


@pytest.mark.parametrize("x, exc, fragments", _POS_BAD, ids=[repr(x) for x, _, _ in _POS_BAD])
@pytest.mark.parametrize("what", ["w", "strains", "pressure"])
def test_positions_are_checked(small_result, what, x, exc, fragments):
    name = "r" if what == "pressure" else "x"
    call = getattr(small_result, what)
    _raises(exc, lambda: call(x), f"{name} must", *fragments)


def test_positions_ranges_and_numpy_inputs(small_result):
    res, R = small_result, small_result.cone.R
    _raises(ValueError, lambda: res.strains([0.5, 0.0]), "(0, R] = (0, 1.0] m", "0.0 at index 1")
    _raises(ValueError, lambda: res.w(-1e-9), "[0, R] = [0, 1.0] m")
    for x in (np.float32(0.5), np.array(0.5), [np.float64(0.5)], np.array([1], np.int64)):
        assert res.w(x).shape == (7, 1) and res.pressure(x).shape == (7, 1)
        assert res.strains(x)["xx_outer"].shape == (7, 1)
    assert np.all(np.isfinite(res.w(R * (1 + 1e-13))))      # rounding past R is R
    assert res.w(0).shape == (7, 1)
    _raises(ValueError, lambda: res.pressure([0.5], method="exact"), "method", "improved")
    _raises(ValueError, lambda: res.pressure([0.5], method=None), "method")
    for n in (1, 0, 2.5):
        _raises(ValueError, lambda n=n: res.w_max(n), "n_points")
    _raises(TypeError, lambda: res.w_max(True), "n_points")


def test_get_tables_rejects_non_numbers():
    _raises(TypeError, lambda: get_tables(4, "0.3"), "nu must be a real number", "(0, 0.5)")
    _raises(TypeError, lambda: get_tables(4, True), "nu")
    _raises(TypeError, lambda: get_tables("4"), "n_modes")
    assert get_tables(np.int64(4), np.float64(0.3)) is get_tables(4, 0.3)


# ============================================================================================
# 5. Long runs: the penetration stage to 1000 T_sc
# ============================================================================================
@pytest.mark.parametrize("cone", [Cone.case2(), Cone.case2(V=6.0), Cone.case1()],
                         ids=["case2", "case2-V6", "case1"])
def test_penetration_stage_to_1000_T_sc_is_bounded_and_keeps_its_energy(cone):
    """20000 communication steps of 0.05 T_sc, as an FMU master would take them: the state
    stays within the bounds its energy sets and the energy drifts by less than 1e-10."""
    N = 20
    solver = Solver(cone, n_modes=N)
    times = np.arange(1, 20001) * 0.05 * cone.T_sc
    snaps = [solver.advance_to(float(t)) for t in times]
    pen = solver.penetration
    assert pen is not None and snaps[-1].stage == 2
    late = [s for s in snaps if s.stage == 2]
    assert len(late) > 19900
    b = np.array([s.dimless["b"] for s in late])
    bdot = np.array([s.dimless["bdot"] for s in late])
    F = np.array([s.F for s in late])
    a = np.array([s.a for s in late])
    for name, v in (("b", b), ("bdot", bdot), ("F", F)):
        assert np.all(np.isfinite(v)), name
    assert np.all(a == cone.R)
    # energy E = 1/2 b'^T M b' + b^T K b / (2 alpha), with M and K formed here
    tables = solver.tables
    M, K, alpha = tables.M(solver.gamma), tables.K(solver.delta), solver.alpha
    E = 0.5 * np.einsum("ti,ij,tj->t", bdot, M, bdot) + \
        np.einsum("ti,ij,tj->t", b, K, b) / (2 * alpha)
    drift = np.abs(E - E[0]).max() / E[0]
    assert drift < 1e-10, drift
    E_pen = np.array([pen.energy(x, y) for x, y in zip(b[::1000], bdot[::1000], strict=True)])
    np.testing.assert_allclose(E_pen, E[::1000], rtol=1e-12)
    # bounds from the energy: b^T K b <= 2 alpha E, b'^T M b' <= 2 E
    E0 = E[0] * (1 + 1e-9)
    k_min = np.linalg.eigvalsh(K)[0]
    m_min = np.linalg.eigvalsh(M)[0]
    assert np.abs(b).max() <= math.sqrt(2 * alpha * E0 / k_min)
    assert np.abs(bdot).max() <= math.sqrt(2 * E0 / m_min)
    # The force after t* (a = 1, B = 0): F = 2 pi f(1).b'' with M b'' = -K b / alpha (3.22),
    # a linear form c.b formed here from the tables; measured agreement 1e-13 of max |F|
    # (2026-12-22), asserted to 1e-11.
    c = -2 * math.pi * np.linalg.solve(M, K).T @ tables.hydro.f1 / alpha
    F_own = (b @ c) * cone.F_scale
    assert np.abs(F_own - F).max() <= 1e-11 * np.abs(F).max()
    # and its sharpest bound from the energy (Cauchy-Schwarz in the K norm, b^T K b <= 2
    # alpha E): |c.b| <= sqrt(c^T K^-1 c 2 alpha E). The run reaches 0.18 (case 1) to 0.35
    # (case 2) of it (measured 2026-12-22); the test requires at least 0.1 of it: a force
    # lost or halved relative to the shell's energy fails.
    F_bound = math.sqrt(c @ np.linalg.solve(K, c) * 2 * alpha * E0) * cone.F_scale
    assert 0.1 * F_bound <= np.abs(F).max() <= F_bound, np.abs(F).max() / F_bound
    # the last state equals that of a fresh solver sent straight to 1000 T_sc
    direct = Solver(cone, n_modes=N).advance_to(float(times[-1]))
    np.testing.assert_array_equal(direct.b, snaps[-1].b)
    np.testing.assert_array_equal(direct.bdot, snaps[-1].bdot)


# ============================================================================================
# 6. Cache faults
# ============================================================================================
def _reference(n_modes: int, nu: float) -> dict:
    """Tables built directly, bypassing every cache."""
    modes = PlateModes(n_modes)
    hydro = HydroTables(modes)
    return {"lam": modes.lam, "A": modes.A, "S1": hydro.S1, "f1": hydro.f1,
            "Q": hydro.Q(np.array([0.1, 0.5, 0.9])), "T": stiffness_T(modes, nu)}


def _digest(t) -> dict:
    return {"lam": t.modes.lam, "A": t.modes.A, "S1": t.hydro.S1, "f1": t.hydro.f1,
            "Q": t.hydro.Q(np.array([0.1, 0.5, 0.9])), "T": t.T}


def _assert_same(digest: dict, ref: dict):
    for k, v in ref.items():
        np.testing.assert_allclose(np.asarray(digest[k]), v, rtol=1e-13,
                                   atol=1e-13 * np.abs(v).max(), err_msg=k)


def _files(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir()) if folder.exists() else []


@pytest.fixture
def private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CONEFMU_CACHE_DIR", str(tmp_path))
    clear_memory_cache()
    yield tmp_path
    clear_memory_cache()


def _get_quietly(n_modes=8, nu=0.3):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return get_tables(n_modes, nu)


def _damage_flip_bit(path: Path):
    data = bytearray(path.read_bytes())
    data[len(data) // 3] ^= 0x10                          # inside an array: zip CRC fails
    path.write_bytes(bytes(data))


def _damage_foreign(path: Path):
    """Another key's file under this name (e.g. copied by hand): its stored key differs."""
    other = next(p for p in path.parent.glob(path.name.split("-")[0] + "-N6*.npz"))
    shutil.copyfile(other, path)


def _damage_rewrite(path: Path, change):
    """A well-formed file with the right key whose arrays are wrong: no CRC can tell."""
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    change(arrays)
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


_DAMAGES = {
    "flipped-bit": _damage_flip_bit,
    "foreign-key": _damage_foreign,
    "wrong-shape": lambda p: _damage_rewrite(p, lambda d: d.update(
        {k: v[..., :-1] for k, v in d.items() if k != "_key" and v.ndim}) or None),
    "nan-values": lambda p: _damage_rewrite(p, lambda d: d.update(
        {k: np.full_like(v, np.nan) for k, v in d.items() if k != "_key"}) or None),
    "strings": lambda p: _damage_rewrite(p, lambda d: d.update(
        {k: np.array(["x"]) for k in d if k != "_key"}) or None),
}


@pytest.mark.parametrize("damage", list(_DAMAGES))
@pytest.mark.parametrize("which", ["hydro", "shell"])
def test_damaged_cache_file_is_rebuilt(private_cache, damage, which):
    ref = _reference(8, 0.3)
    get_tables(6, 0.3)                                      # a foreign file to copy from
    _assert_same(_digest(get_tables(8, 0.3)), ref)
    folder = cache_dir()
    path = next(folder.glob(f"{which}-N8*.npz"))
    _DAMAGES[damage](path)
    clear_memory_cache()
    with pytest.warns(RuntimeWarning, match="unreadable.*rebuilding"):
        tables = get_tables(8, 0.3)
    _assert_same(_digest(tables), ref)
    clear_memory_cache()
    _assert_same(_digest(_get_quietly()), ref)              # the rewritten file is good


def test_folder_in_place_of_the_cache_file(private_cache):
    ref = _reference(8, 0.3)
    get_tables(8, 0.3)
    path = next(cache_dir().glob("shell-N8*.npz"))
    path.unlink()
    path.mkdir()
    clear_memory_cache()
    with pytest.warns(RuntimeWarning) as record:
        tables = get_tables(8, 0.3)
    messages = " | ".join(str(w.message) for w in record)
    assert "unreadable" in messages and "cannot write" in messages, messages
    _assert_same(_digest(tables), ref)
    assert path.is_dir() and not list(cache_dir().glob("*.tmp"))


def test_writer_killed_mid_write_leaves_no_trace(private_cache):
    """A process killed while writing leaves only its temporary file: never read, and the
    next build writes the real file."""
    ref = _reference(8, 0.3)
    code = textwrap.dedent("""
        import os, numpy as np
        import model.core.cache as cache
        real = np.savez
        def savez(fh, **arrays):
            fh.write(b"PK\\x03\\x04 half a zip file")
            fh.flush()
            os._exit(9)
        cache.np.savez = savez
        from model import get_tables
        get_tables(8, 0.3)
    """)
    env = {**os.environ, "CONEFMU_CACHE_DIR": str(private_cache), "PYTHONPATH": str(REPO)}
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, timeout=120)
    assert proc.returncode == 9, proc.stderr.decode()
    names = _files(cache_dir())
    assert names and all(n.endswith(".tmp") for n in names), names
    _assert_same(_digest(_get_quietly()), ref)
    assert len([n for n in _files(cache_dir()) if n.endswith(".npz")]) == 2


# ------------------------------------------------------------------- read-only cache folder
_CAPS = "-dac_override,-dac_read_search,-fowner"


def _read_only_mechanism(probe_dir: Path):
    """How to make a 0o555 folder really unwritable for a child process: as a normal user
    chmod suffices; root ignores modes unless it drops CAP_DAC_OVERRIDE (util-linux setpriv);
    failing that the child's writes into the folder are refused by a patch (simulated)."""
    if not hasattr(os, "geteuid") or os.geteuid() != 0:
        return "chmod", []
    setpriv = shutil.which("setpriv")
    if setpriv:
        prefix = [setpriv, f"--inh-caps={_CAPS}", f"--bounding-set={_CAPS}", "--"]
        target = probe_dir / "probe"
        probe_dir.chmod(0o555)
        try:
            proc = subprocess.run(prefix + [sys.executable, "-c",
                                            f"open({str(target)!r}, 'w')"],
                                  capture_output=True, timeout=60)
        except OSError:
            proc = None
        finally:
            probe_dir.chmod(0o755)
        if proc is not None and proc.returncode != 0 and b"PermissionError" in proc.stderr \
                and not target.exists():
            return "setpriv", prefix
    return "simulated", []


_CHILD = textwrap.dedent("""
    import errno, json, os, sys, tempfile, types, warnings
    import numpy as np
    import model.core.cache
    read_only, simulate_ro, forbid_build = sys.argv[1], sys.argv[2] == "1", sys.argv[3] == "1"
    if simulate_ro:
        real_mkstemp = tempfile.mkstemp
        def mkstemp(*args, dir=None, **kw):
            if dir is not None and os.path.realpath(dir).startswith(os.path.realpath(read_only)):
                raise PermissionError(errno.EACCES, "Permission denied (simulated)", dir)
            return real_mkstemp(*args, dir=dir, **kw)
        model.core.cache.tempfile = types.SimpleNamespace(mkstemp=mkstemp)
    from model import get_tables
    from model.core import tables as tm
    from model.core.hydro import HydroTables
    from model.core.modes import PlateModes
    from model.core.shell import stiffness_T
    modes = PlateModes(8)
    hydro = HydroTables(modes)
    ref = {"lam": modes.lam, "S1": hydro.S1, "f1": hydro.f1, "T": stiffness_T(modes, 0.3)}
    if forbid_build:                       # prove that the tables come from the files
        def no_build(*a, **k):
            raise AssertionError("rebuilt a table that is on disk")
        tm.stiffness_T = no_build
        tm.PlateModes = lambda n, lam=None, amplitude=None: (
            no_build() if lam is None else PlateModes(n, lam=lam, amplitude=amplitude))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        t = get_tables(8, 0.3)
    got = {"lam": t.modes.lam, "S1": t.hydro.S1, "f1": t.hydro.f1, "T": t.T}
    err = {k: float(np.abs(got[k] - v).max() / np.abs(v).max()) for k, v in ref.items()}
    print(json.dumps({"warnings": [str(w.message) for w in caught], "err": err}))
""")


@pytest.mark.parametrize("content", ["empty", "valid-files", "corrupt-file"])
def test_read_only_cache_folder(tmp_path, content):
    """A read-only cache folder, for real even as root (where chmod alone does nothing):
    empty, it gives a 'cannot write' warning and correct tables; holding valid files, they are
    used without any warning (a shared, pre-built cache); holding a corrupt one, the table is
    rebuilt in memory with both warnings and the file is left alone."""
    mechanism, prefix = _read_only_mechanism(tmp_path)
    base = tmp_path / "cache"
    env = {**os.environ, "CONEFMU_CACHE_DIR": str(base), "PYTHONPATH": str(REPO)}
    env.pop("CONEFMU_NO_DISK_CACHE", None)
    folder = base / cache_dir().name                         # <cache dir>/<version>
    folder.mkdir(parents=True)
    if content != "empty":
        build = subprocess.run([sys.executable, "-c", _CHILD, str(folder), "0", "0"], env=env,
                               capture_output=True, text=True, timeout=300)
        assert build.returncode == 0, build.stderr
        assert len(_files(folder)) == 2
    if content == "corrupt-file":
        victim = next(folder.glob("hydro-*.npz"))
        victim.write_bytes(victim.read_bytes()[:1000])
    before = {name: (folder / name).read_bytes() for name in _files(folder)}
    folder.chmod(0o555)
    try:
        proc = subprocess.run(prefix + [sys.executable, "-c", _CHILD, str(folder),
                                        "1" if mechanism == "simulated" else "0",
                                        "1" if content == "valid-files" else "0"],
                              env=env, capture_output=True, text=True, timeout=300)
    finally:
        folder.chmod(0o755)
    assert proc.returncode == 0, f"[{mechanism}] {proc.stderr}"
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert max(out["err"].values()) < 1e-13, out["err"]
    text = " | ".join(out["warnings"])
    if content == "valid-files":
        assert out["warnings"] == [], text
    else:
        assert "cannot write" in text and "set CONEFMU_CACHE_DIR" in text, f"[{mechanism}] {text}"
        assert ("unreadable" in text) == (content == "corrupt-file"), text
    after = {name: (folder / name).read_bytes() for name in _files(folder)}
    assert after == before, f"[{mechanism}] the read-only folder was written to"


# ---------------------------------------------------------------- concurrent table builds
_RACE_KEYS = [(14, 0.3), (17, 0.27), (11, 0.41)]
_BUILDERS = 3


class _SlowWritingNumpy:
    """numpy for model.core.cache, but np.savez writes in 4 kB pieces 2 ms apart: a file being
    written stays half-written long enough for another process to find it."""

    def __getattr__(self, name):
        return getattr(np, name)

    @staticmethod
    def savez(fh, **arrays):
        import io
        buffer = io.BytesIO()
        np.savez(buffer, **arrays)
        data = buffer.getvalue()
        for i in range(0, len(data), 4096):
            fh.write(data[i:i + 4096])
            fh.flush()
            time.sleep(0.002)


def _race_worker(cache: str, barrier, queue, keys, role):
    """role "builder": build each key at the barrier's signal; "reader": after the signal,
    wait for the key's first file to appear and load the tables at once."""
    os.environ["CONEFMU_CACHE_DIR"] = cache
    os.environ.pop("CONEFMU_NO_DISK_CACHE", None)
    import model.core.cache
    model.core.cache.np = _SlowWritingNumpy()
    out = []
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            for n_modes, nu in keys:
                barrier.wait(timeout=120)
                if role == "reader":
                    deadline = time.monotonic() + 120
                    while not list(cache_dir().glob(f"hydro-N{n_modes}-*.npz")):
                        assert time.monotonic() < deadline, "no file appeared"
                        time.sleep(2e-4)
                start = time.perf_counter()
                tables = get_tables(n_modes, nu)
                end = time.perf_counter()
                out.append({"window": [start, end], **{
                    k: np.asarray(v).tolist() for k, v in _digest(tables).items()}})
        queue.put((role, out, [str(w.message) for w in caught]))
    except BaseException as exc:                          # report, never hang the parent
        queue.put(("error", repr(exc), []))


def test_processes_building_the_same_tables_at_once(tmp_path):
    """Three processes build the same tables at the same instant into a fresh cache folder
    (for three keys in turn) while a fourth loads each file the moment it appears, with writes
    slowed so that files stay half-written for a while: all get correct tables, no reader ever
    meets a half-written file, nothing is left over, and the files load afterwards without a
    warning. (A plain open-and-write in place of write-then-rename fails this test.)"""
    ctx = multiprocessing.get_context("spawn")
    roles = ["builder"] * _BUILDERS + ["reader"]
    barrier, queue = ctx.Barrier(len(roles)), ctx.Queue()
    procs = [ctx.Process(target=_race_worker,
                         args=(str(tmp_path), barrier, queue, _RACE_KEYS, role))
             for role in roles]
    for p in procs:
        p.start()
    try:
        results = [queue.get(timeout=300) for _ in procs]
    finally:
        for p in procs:
            p.join(timeout=60)
            if p.is_alive():
                p.kill()
    assert all(p.exitcode == 0 for p in procs), [p.exitcode for p in procs]
    refs = [_reference(n, nu) for n, nu in _RACE_KEYS]
    for role, out, caught in results:
        assert role != "error", out
        assert not [w for w in caught if "unreadable" in w], (role, caught)
        for digest, ref in zip(out, refs, strict=True):
            _assert_same(digest, ref)
    # the builds did overlap (perf_counter is system-wide on Linux; on a loaded machine one
    # key may be serialised, not all three)
    builders = [r for r in results if r[0] == "builder"]
    overlapping = [max(r[1][k]["window"][0] for r in builders)
                   < min(r[1][k]["window"][1] for r in builders)
                   for k in range(len(_RACE_KEYS))]
    if sys.platform.startswith("linux"):
        assert any(overlapping), overlapping
    folder = tmp_path / cache_dir().name
    names = _files(folder)
    assert not [n for n in names if not n.endswith(".npz")], names     # no .tmp left over
    assert len(names) == 2 * len(_RACE_KEYS), names
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("CONEFMU_CACHE_DIR", str(tmp_path))
        clear_memory_cache()
        try:
            for (n, nu), ref in zip(_RACE_KEYS, refs, strict=True):
                _assert_same(_digest(_get_quietly(n, nu)), ref)
        finally:
            clear_memory_cache()


# ============================================================================================
# Fuzz: random parameter sets through simulate
# ============================================================================================
_INVALID = [math.nan, math.inf, -math.inf, 0.0, -1.0, -1e-3, True, False, "1.0", "nan", None,
            1 + 0j, [1.0], np.nan, np.float64(-2.0)]
_SIM_INVALID = {"n_modes": [0, -4, 2.5, True, "4", math.nan, 201, None],
                "t_end": [0.0, -1.0, math.nan, math.inf, True, "0.1"],
                "rtol": [0.0, -1e-6, 0.5, math.nan, True, "1e-6"]}


def _valid_parameters(rng) -> dict:
    def lu(lo, hi):
        return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
    R = lu(0.05, 5.0)
    p = dict(h=R * lu(3e-4, 0.08), beta=rng.uniform(1.0, 30.0) * DEG, V=lu(0.1, 50.0), R=R,
             E=lu(5e8, 4e11), rho_s=lu(500.0, 2e4), nu=rng.uniform(0.05, 0.49),
             rho=rng.uniform(700.0, 1300.0))
    kind = rng.integers(4)                    # numpy scalars are numbers too
    if kind == 1:
        p = {k: np.float64(v) for k, v in p.items()}
    elif kind == 2:
        p = {k: np.float32(v) if k not in ("h", "R") else v for k, v in p.items()}
    return p


def test_fuzz_simulate(capsys):
    """~100 random parameter sets with a fixed seed, a third invalid (NaN, inf, negative,
    zero, bool, string, None, complex, list, out of range): an invalid set must raise
    ValueError or TypeError naming the parameter; a valid one must give finite a, adot, b,
    bdot, F, w, strains and pressure, or a WagnerBreakdown / SolverError. Anything else --
    another exception, a NaN, an invalid set accepted -- fails."""
    rng = np.random.default_rng(20261214)
    counts = {"finite": 0, "WagnerBreakdown": 0, "SolverError": 0, "rejected": 0}
    n_sets, generated_invalid = 102, 0
    for i in range(n_sets):
        params = _valid_parameters(rng)
        sim = {"n_modes": 4}
        bad_name = None
        if i % 3 == 0:
            generated_invalid += 1                  # counted from the inputs, not the answer
            if rng.random() < 0.75:
                bad_name = str(rng.choice(list(CONE_RANGE) + ["beta", "nu"]))
                choices = _INVALID + {"beta": [0.7, 10.0], "nu": [0.5, 0.9]}.get(bad_name, [])
                params[bad_name] = choices[rng.integers(len(choices))]
                if bad_name == "h" and rng.random() < 0.2:
                    params["h"] = params["R"] * 1.5          # h >= R
            else:
                bad_name = str(rng.choice(list(_SIM_INVALID)))
                choices = _SIM_INVALID[bad_name]
                sim[bad_name] = choices[rng.integers(len(choices))]
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                cone = Cone(**params)
            t_eval = None if "t_end" in sim else np.linspace(0.0, 3.0 * cone.T_sc, 13)
            res = simulate(cone, t_eval=t_eval, **sim)
        except (ValueError, TypeError) as exc:
            assert bad_name is not None, f"valid set {params} rejected: {exc!r}"
            assert bad_name in str(exc), f"message does not name {bad_name}: {exc}"
            counts["rejected"] += 1
            continue
        except (WagnerBreakdown, SolverError) as exc:
            assert bad_name is None, f"invalid {bad_name} = {params.get(bad_name)!r} accepted"
            assert str(exc)
            counts[type(exc).__name__] += 1
            continue
        assert bad_name is None, \
            f"invalid {bad_name} = {params.get(bad_name, sim.get(bad_name))!r} accepted"
        R = cone.R
        x = np.array([0.0, 0.3, 0.95, 1.0]) * R
        outputs = {"a": res.a, "adot": res.adot, "b": res.b, "bdot": res.bdot, "F": res.F,
                   "w": res.w(x), "p": res.pressure(x), **res.strains(x[1:])}
        bad = [k for k, v in outputs.items() if not np.all(np.isfinite(v))]
        assert not bad, f"non-finite {bad} for {cone}"
        counts["finite"] += 1
    with capsys.disabled():
        print(f"\nfuzz simulate: {counts}")
    # every third set is invalid (i % 3 == 0 for i < 102: 34 sets), and each must be rejected
    assert generated_invalid == len(range(0, n_sets, 3))
    assert counts["rejected"] == generated_invalid
    # the valid sets are checked only when they run: require most of them to (measured 55
    # finite and 13 WagnerBreakdown of 68 on this seed, 2026-12-22)
    n_valid = n_sets - generated_invalid
    assert counts["finite"] + counts["WagnerBreakdown"] + counts["SolverError"] == n_valid
    assert counts["finite"] >= 0.6 * n_valid, counts
