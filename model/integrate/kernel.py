"""The compiled Newton iteration of Radau IIA (radau_kernel.c), loaded with ctypes.

The library's file name holds the hash of the C source, the compiler flags and the platform
(`library_name`), and it is looked for in this order:
1. shipped: next to this module, where conefmu's FMU build puts the one it compiled
   (`build_library`), so an FMU instance needs no compiler;
2. the table cache directory (model.core.cache), where an earlier process built it;
3. built now with the machine's C compiler ($CC, else cc, gcc or clang) into the cache.
`origin()` says which runs: "shipped", "compiled" (built on this host, now or before) or
"numpy". Without a compiler, or with CONEFMU_KERNEL=numpy, `lib()` returns None and RadauIIA
runs its numpy code, which does the same iteration (to rounding) at about three times the
cost per step (docs/radau_order.md).

Why not numba: an FMU unpacks its resources to a new folder each time, and numba keys its
on-disk cache by the source path, so every FMU instance would compile again (seconds); it
would also be one more dependency for the hosts. A C file compiled once per machine and
called through ctypes needs neither.
"""

from __future__ import annotations

import ctypes
import hashlib
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import threading
import warnings
from pathlib import Path

import numpy as np

from ..core.cache import cache_dir
from ..dynamics.motion import MotionError

__all__ = ["lib", "available", "OutputKernel", "origin", "describe", "factor", "solve",
           "attempt", "stage_tables",
           "end_point", "stage_rhs", "wagner", "prescribed_speed", "MotionArrays",
           "build_library", "library_name", "SOURCE"]

SOURCE = Path(__file__).with_name("radau_kernel.c")
# -fcx-fortran-rules: complex products without the NaN/Inf recovery of C99 Annex G, which
# would otherwise call a library routine for every product; division keeps its scaling.
_FLAG_SETS = (["-O3", "-fPIC", "-shared", "-fcx-fortran-rules"], ["-O3", "-fPIC", "-shared"])
_lock = threading.Lock()
_state: dict = {}

# Pointers are passed as plain addresses: numpy's ndpointer checks cost ~1 us per argument,
# as much as the arithmetic of a call here. The wrappers below make every array themselves
# (C-contiguous, of the right dtype and shape) or check it before taking its address.
_p, _i, _d = ctypes.c_void_p, ctypes.c_int, ctypes.c_double

_addressof, _from_buffer = ctypes.addressof, ctypes.c_char.from_buffer


def _addr(x):
    """The address of a C-contiguous array's data. numpy's x.ctypes.data builds a Python
    helper object (~1.4 us, a few dozen per Radau step); a writable array's buffer gives
    the same address in ~0.35 us. Read-only or empty arrays take numpy's way."""
    try:
        return _addressof(_from_buffer(x))
    except (TypeError, ValueError, BufferError):
        return x.ctypes.data


def _checked(x, shape):
    if not (isinstance(x, np.ndarray) and x.dtype == np.float64 and x.shape == shape
            and x.flags.c_contiguous):
        raise ValueError(f"Radau kernel: expected a C-contiguous float64 array of shape {shape}")
    return _addr(x)


def _compilers():
    """The paths of $CC, cc, gcc and clang that exist, in that order, each once."""
    names = filter(None, (os.environ.get("CC"), "cc", "gcc", "clang"))
    return list(dict.fromkeys(p for p in map(shutil.which, names) if p))


def _build(target: Path, source: Path = SOURCE) -> Path | None:
    """Compile `source` (this package's SOURCE; bench/bench_kernel.py passes another version)
    into `target` (written under a temporary name, then renamed, so that processes compiling
    at the same time never load a half-written file)."""
    errors = []
    for cc in _compilers():
        for flags in _FLAG_SETS:
            target.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=target.stem, suffix=".tmp")
            os.close(fd)
            cmd = [cc, *flags, "-o", tmp, str(source), "-lm"]
            try:
                done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
            except (OSError, subprocess.SubprocessError) as exc:
                errors.append(f"{cc}: {exc}")
                os.unlink(tmp)
                continue
            if done.returncode == 0:
                os.chmod(tmp, 0o755)                 # whatever the umask: see _trusted
                os.replace(tmp, target)
                return target
            errors.append(f"{' '.join(cmd)}: {done.stderr.strip()[:300]}")
            os.unlink(tmp)
    _state.setdefault("build_errors", []).extend(errors)
    return None


def _key() -> str:
    h = hashlib.sha256(SOURCE.read_bytes())
    h.update(repr(_FLAG_SETS).encode())
    h.update(f"{sys.platform} {platform.machine()}".encode())
    return h.hexdigest()[:16]


_SIGNATURES = {  # the C functions and their argument types
    "radau_factor": [_i, _i, _i, _p, _d] + [_p] * 9,
    "radau_solve": [_i, _i, _i, _i, _p, _d] + [_p] * 9,
    "radau_attempt": [_i, _i, _i, _d, _d, _p, _p, _d, _p, _p, _p, _p, _d] + [_p] * 7
    + [_d, _d, _d, _d, _d, _i] + [_p] * 11,
    "stage_tables": [_i] * 5 + [_p] * 8 + [_d] + [_p] * 6 + [_d] + [_p] * 3,
    "end_point": [_i] + [_p] * 6 + [_d, _p, _p],
    "end_point_motion": [_i, _p, _d] + [_p] * 8 + [_d, _p, _p],
    "wagner": [_i, _i] + [_p] * 7,
    "prescribed_speed": [_i] + [_p] * 4,
    "stage_rhs_at": [_i, _i, _p, _d] + [_p] * 12,
    "impact_states": [_i, _i, _i] + [_p] * 6 + [_i, _i, _i] + [_p] * 8 + [_d, _d, _p, _p, _p],
}
C_FUNCTIONS = tuple(_SIGNATURES)


def _load(path: Path):
    cdll = ctypes.CDLL(str(path))
    for name, argtypes in _SIGNATURES.items():
        fn = getattr(cdll, name)
        fn.restype, fn.argtypes = _i, argtypes
    return cdll


def library_name() -> str:
    suffix = ".dll" if sys.platform == "win32" else ".so"
    return f"radau_kernel-{_key()}{suffix}"


def build_library(folder) -> Path | None:
    """Compile the kernel into `folder` under `library_name()` (the FMU build ships it);
    None if no compiler could build it (the reasons are in build_errors())."""
    return _build(Path(folder) / library_name())


def build_errors() -> list:
    return list(_state.get("build_errors", []))


def _load_trusted(path: Path):
    if _trusted(path):
        return _load(path)
    _state.setdefault("build_errors", []).append(
        f"{path}: not loaded, since another user could have written it (the file or its "
        "folder is writable by others or owned by another user)")
    return None


def lib():
    """The loaded kernel, or None (no compiler, a failed build, or CONEFMU_KERNEL=numpy)."""
    if os.environ.get("CONEFMU_KERNEL", "").lower() == "numpy":
        return None
    if "lib" in _state:
        return _state["lib"]
    with _lock:
        if "lib" in _state:
            return _state["lib"]
        cdll, origin, path = None, "numpy", None
        name = library_name()
        shipped, shared = Path(__file__).with_name(name), cache_dir() / name
        try:
            if shipped.exists():
                cdll, origin, path = _load_trusted(shipped), "shipped", shipped
            if cdll is None:
                if not shared.exists():
                    _build(shared)
                if shared.exists():
                    cdll, origin, path = _load_trusted(shared), "compiled", shared
        except OSError as exc:
            _state.setdefault("build_errors", []).append(f"{shared}: {exc}")
        if cdll is None and _compilers():
            cdll, origin, path = _load_private(name), "compiled", "a private folder"
        if cdll is None and os.environ.get("CONEFMU_KERNEL", "").lower() == "c":
            raise RuntimeError("CONEFMU_KERNEL=c but the Radau kernel could not be built: "
                               + "; ".join(_state.get("build_errors", ["no C compiler"])))
        if cdll is None and _compilers():
            warnings.warn("conefmu: the compiled Radau kernel could not be built; radau13 "
                          "runs its numpy code (3-5x the CPU per step): "
                          + "; ".join(_state.get("build_errors", []))[:500],
                          RuntimeWarning, stacklevel=2)
        _state["lib"], _state["origin"] = cdll, origin if cdll is not None else "numpy"
        _state["path"] = str(path) if cdll is not None else None
        return cdll


def _cdll():
    """The loaded kernel for the wrappers below, which run only once a backend chose it:
    lib() without its environment lookup, the cost of a small C call."""
    cdll = _state.get("lib")
    return cdll if cdll is not None else lib()


def origin() -> str:
    """Which code radau13 runs: "shipped" (the library an FMU carries), "compiled" (built on
    this host) or "numpy"."""
    return "numpy" if lib() is None else _state["origin"]


def describe() -> str:
    """origin() with the library's path, or why the numpy code runs."""
    if lib() is None:
        if os.environ.get("CONEFMU_KERNEL", "").lower() == "numpy":
            return "numpy (CONEFMU_KERNEL=numpy)"
        errors = "; ".join(build_errors())[:300] or "no C compiler found"
        return f"numpy (no compiled kernel: {errors})"
    return f"{_state['origin']} ({_state['path']})"


def _trusted(path: Path) -> bool:
    """A shared library is code: load one only if this user (or root) owns it and its folder,
    the file is writable by its owner only and the folder by no one but its owner and group."""
    if not hasattr(os, "getuid"):             # Windows: the cache is in the user's profile
        return True
    uid = os.getuid()
    f, d = path.stat(), path.parent.stat()
    return (f.st_uid in (uid, 0) and d.st_uid in (uid, 0) and not f.st_mode & 0o022
            and not d.st_mode & 0o002)


def _load_private(name: str):
    """Build into a new private folder (mode 0700) and load from there: the fallback when the
    cache cannot be written or its library is not trusted; costs a compilation per process."""
    folder = Path(tempfile.mkdtemp(prefix="conefmu-kernel-"))
    try:
        path = _build(folder / name)
        return None if path is None else _load(path)
    except OSError as exc:
        _state.setdefault("build_errors", []).append(f"{folder}: {exc}")
        return None
    finally:
        if sys.platform != "win32":           # a loaded library may be unlinked on POSIX
            shutil.rmtree(folder, ignore_errors=True)


def available() -> bool:
    return lib() is not None


class _Packed:
    """Arrays packed into one byte buffer at fixed offsets, so that a C call needs one
    address and a deep copy is one array copy. The addresses are kept once taken (a step
    asks for the same ones several times) but never copied or pickled (__getstate__), so a
    copied or unpickled one is as good as the original."""

    _layouts: dict = {}

    def __init__(self, fields):
        key = tuple(fields)
        layout = _Packed._layouts.get(key)
        if layout is None:
            offsets, off = {}, 0
            for name, dtype, shape in fields:
                dtype = np.dtype(dtype)
                nbytes = dtype.itemsize * math.prod(shape)
                offsets[name] = (off, nbytes, dtype, shape)
                off += -(-nbytes // 64) * 64
            layout = _Packed._layouts[key] = (offsets, off)
        self.offsets, nbytes = layout
        self.buf = np.empty(nbytes, dtype=np.uint8)    # numpy aligns it to at least 16 bytes

    def view(self, name):
        off, nbytes, dtype, shape = self.offsets[name]
        return self.buf[off:off + nbytes].view(dtype).reshape(shape)

    def addresses(self, names):
        known = self.__dict__.setdefault("_addresses", {})
        out = known.get(names)
        if out is None:
            base, offsets = _addr(self.buf), self.offsets
            out = known[names] = tuple(base + offsets[name][0] for name in names)
        return out

    def __getstate__(self):
        state = dict(self.__dict__)
        state.pop("_addresses", None)
        return state


class IterationMatrices(_Packed):
    """The factorised s_k I - J of one step size (radau_kernel.c): K = 1 + number of complex
    pairs systems, k = 0 the real one; n = 2N + extra unknowns (extra = 1 with motion, whose
    linear part has the t column wt)."""

    NAMES = ("sv", "M0", "g", "LU", "piv", "w", "den", "wt")

    def __init__(self, N, K, adot, extra=0):
        n = 2 * N + extra
        super().__init__([("sv", np.complex128, (K,)), ("M0", float, (N, N)),
                          ("g", float, (n,)), ("LU", np.complex128, (K, N, N)),
                          ("piv", np.int32, (K, N)), ("w", np.complex128, (K, n)),
                          ("den", np.complex128, (K,)), ("wt", float, (N * extra,))])
        self.N, self.K, self.adot, self.extra, self.n = N, K, float(adot), extra, n

    def args(self):
        """(sv, adot, M0, g, LU, piv, w, den, wt): the order of the C functions' arguments."""
        sv, M0, g, LU, piv, w, den, wt = self.addresses(self.NAMES)
        return sv, self.adot, M0, g, LU, piv, w, den, wt


def factor(sv, parts, Kalpha) -> IterationMatrices:
    """Factorise s_k I - J for every s_k in sv, with the Jacobian in parts (ImpactSystem
    .jacobian_parts): (a', M0, u, g), J = [[0, M0^-1], [-K/alpha, 0]] / a' - u g^T, or with
    motion (a', G^-1, u, g, wt), J = [[0, G, wt], [-K/alpha, 0, 0], [0, 0, 0]] / a' - u g^T."""
    adot, M0, u, g = parts[:4]
    extra = len(parts) - 4
    N = M0.shape[0]
    n = 2 * N + extra
    it = IterationMatrices(N, len(sv), adot, extra)
    if extra not in (0, 1) or M0.shape != (N, N) or Kalpha.shape != (N, N) \
            or np.shape(u) != (n,) or np.shape(g) != (n,) \
            or (extra and np.shape(parts[4]) != (N,)):
        raise ValueError("Radau kernel: inconsistent shapes of the Jacobian parts")
    it.view("sv")[:] = sv
    it.view("M0")[:] = M0
    it.view("g")[:] = g
    if extra:
        it.view("wt")[:] = parts[4]
    u = np.ascontiguousarray(u, dtype=float)
    sv_a, adot_, M0_a, g_a, LU, piv, w, den, wt = it.args()
    info = _cdll().radau_factor(N, it.K, extra, sv_a, adot_, M0_a, _checked(Kalpha, (N, N)),
                                _addr(u), g_a, wt, LU, piv, w, den)
    if info:
        raise ArithmeticError("singular iteration matrix in Radau step")
    return it


def solve(it: IterationMatrices, k: int, r) -> np.ndarray:
    """Re (s_k I - J)^-1 r for a real r of length n = 2N (+ 1 with motion)."""
    if not 0 <= k < it.K:
        raise ValueError(f"Radau kernel: system index {k} not in [0, {it.K})")
    r = np.ascontiguousarray(r, dtype=float)
    x = np.empty(it.n)
    sv, adot, M0, g, LU, piv, w, den, wt = it.args()
    _cdll().radau_solve(it.N, it.K, it.extra, k, sv, adot, M0, g, LU, piv, w, den, wt,
                        _checked(r, x.shape), _addr(x))
    return x


class StageTables(_Packed):
    """Q, Q', f, L (Cholesky factor of M = I + gamma S) and S at the stages of one step, and
    with motion e = P - gamma f, u = M^-1 e and (free drop) m_eff (ImpactSystem._velocities);
    `a` the stages' abscissae."""

    NAMES = ("Q", "dQ", "f", "S", "L")          # the order stage_tables writes them in
    MOTION = ("e", "u", "meff")

    def __init__(self, a, N, motion=False):
        s = len(a)
        fields = [("Q", float, (s, N)), ("dQ", float, (s, N)), ("f", float, (s, N)),
                  ("L", float, (s, N, N)), ("S", float, (s, N, N))]
        if motion:
            fields += [("e", float, (s, N)), ("u", float, (s, N)), ("meff", float, (s,))]
        super().__init__(fields)
        self.s, self.N, self.motion, self.a = s, N, motion, a


class _Addressed:
    """Arrays held with the addresses the C is given of them. The addresses are never copied
    or pickled, since a copy's arrays lie elsewhere (a deep-copied solver whose original was
    dropped read freed memory): __getstate__ leaves out the attributes named in _ADDRESSES
    and __setstate__ takes them again from the copy's own arrays (`_take`)."""

    _ADDRESSES: tuple = ()

    def __getstate__(self):
        return {k: v for k, v in self.__dict__.items() if k not in self._ADDRESSES}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._take()


class HydroArrays(_Addressed):
    """The addresses of the arrays of a HydroTables and of K / alpha, taken once per stepper
    (whose backend holds this object and, through it, the arrays themselves)."""

    _ADDRESSES = ("tables", "Kalpha")

    def __init__(self, hydro, Kalpha):
        coef, coef_QdQ = hydro.coef_Q, hydro.coef_QdQ
        breaks, S_breaks, f_breaks = hydro.interp.breaks, hydro.S_breaks, hydro.f_breaks
        gs, gw = hydro.gauss
        self.N = N = hydro.n_modes
        self.P, nb = coef.shape[0], coef.shape[1]
        self.order, self.G = nb - 1, len(gs)
        P = self.P
        self.arrays = (breaks, coef_QdQ, coef, S_breaks, f_breaks, gs, gw, Kalpha)
        self.shapes = ((P + 1,), (P, nb, 2 * N), (P, nb, N), (P + 1, N, N), (P + 1, N),
                       (self.G,), (self.G,), (N, N))
        self._take()

    def _take(self):
        addr = [_checked(x, shape) for x, shape in zip(self.arrays, self.shapes, strict=True)]
        self.tables, self.Kalpha = tuple(addr[:7]), addr[7]


def stage_tables(hydro: HydroArrays, gamma: float, a, motion=None) -> StageTables:
    """Q, Q', f, L and S at the points a, in C: the values of HydroTables.at, and L where
    ImpactSystem.tables_at gives M^-1; with a motion (MotionArrays) also e, u and m_eff."""
    a = np.array(a, dtype=float)
    st = StageTables(a, hydro.N, motion is not None)
    P_mu = (None, 0.0) if motion is None else (motion.P_address, motion.mu)
    info = _cdll().stage_tables(st.s, hydro.N, hydro.P, hydro.order, hydro.G, _addr(a),
                                *hydro.tables, float(gamma), *st.addresses(st.NAMES), *P_mu,
                                *_motion_tables(st, motion))
    if info:
        raise ArithmeticError("added-mass matrix I + gamma S is not positive definite")
    return st


class MethodArrays(_Addressed):
    """The addresses of a Radau IIA method's constants (radau_iia_coefficients), in the order
    radau_attempt reads them, as one array of pointers; the arrays are held here."""

    _ADDRESSES = ("pointers", "address")

    def __init__(self, coef: dict):
        self.arrays = tuple(np.ascontiguousarray(coef[k]) for k in (
            "nodes", "VI_real", "V_real", "VI_complex", "V_complex", "error_weights",
            "dense_matrix"))
        self.s, self.m = len(self.arrays[0]), len(coef["mu_complex"])
        shapes = ((self.s,), (self.s,), (self.s,), (self.m, self.s), (self.s, self.m),
                  (self.s,), (self.s, self.s))
        for x, shape in zip(self.arrays, shapes, strict=True):
            if x.shape != shape:
                raise ValueError("Radau kernel: inconsistent method constants")
        self._take()

    def _take(self):
        self.pointers = np.array([x.ctypes.data for x in self.arrays], dtype=np.uintp)
        self.address = self.pointers.ctypes.data


def _motion_tables(st: StageTables, motion):
    """The addresses of e, u and m_eff (None but for a free drop), or three None at constant
    speed: the last arguments of the C calls that evaluate the stages."""
    if motion is None:
        return None, None, None
    e, u, meff = st.addresses(st.MOTION)
    return e, u, meff if motion.free else None


def attempt(method: MethodArrays, it: IterationMatrices, st: StageTables, hydro: HydroArrays,
            gamma, h, y, f0, Z_prev, h_prev, rtol, atol_blocks, tol, maxiter, motion=None):
    """RadauIIA._attempt in C: the starting guess (Z_prev extrapolated, or 0 if Z_prev is
    None), the Newton iteration and the error estimate. Returns (status, Z, n_iter, rate,
    nfev, err, err_norm, ZE, scale) with status 1 converged, 0 not converged, -1 a stage
    where a' <= 0 or a value not finite; err, err_norm, ZE and scale only with status 1.
    With a motion (MotionArrays, y = (b, p, t)): where a prescribed speed is not known as far
    as a stage's time, its pieces are added (Pieces.ensure, as the Python right-hand side
    does) and the attempt is made again from its start."""
    extra = 0 if motion is None else 1
    s, N, n = method.s, hydro.N, 2 * hydro.N + extra
    if not (it.N == st.N == N and st.s == s and it.K == method.m + 1 and it.extra == extra
            and st.motion == bool(extra)):
        raise ValueError("Radau kernel: inconsistent shapes")
    Z = np.empty((s, n))
    vec = np.empty((3, n))
    out = np.empty(5)
    zp = None if Z_prev is None else _checked(Z_prev, (s, n))
    atol_t = float(atol_blocks[2]) if extra else 0.0
    tabs = _motion_tables(st, motion)
    while True:
        status = _cdll().radau_attempt(
            s, N, method.m, float(h), float(h_prev), method.address, hydro.Kalpha,
            float(gamma), _checked(y, (n,)), _checked(f0, (n,)), zp, *it.args(), float(rtol),
            float(atol_blocks[0]), float(atol_blocks[1]), atol_t, float(tol), int(maxiter),
            *st.addresses(("Q", "dQ", "f", "L")), None if motion is None else motion.address(),
            *tabs, _addr(Z), _addr(vec), _addr(out))
        if status != -3:
            break
        motion.grow(float(out[4]))
    if status == -2:
        raise MemoryError("Radau kernel: out of memory")
    rate = None if not np.isfinite(out[1]) else float(out[1])
    if status != 1:
        return status, Z, int(out[0]), rate, int(out[2]), None, None, None, None
    return status, Z, int(out[0]), rate, int(out[2]), vec[0], float(out[3]), vec[1], vec[2]


def end_point(st: StageTables, hydro: HydroArrays, gamma, y, motion=None):
    """At the last stage of st (a step's end, c = 1): ImpactSystem.kinematics, rhs and
    jacobian_parts there, as (num, den, slope, parts), parts = (a', M, u, g) at constant
    speed (radau_kernel.c end_point), (a', G^-1, u, g, wt) with a motion (end_point_motion;
    a prescribed speed is first extended to t as Pieces.ensure does)."""
    N, s = st.N, st.s
    Q, dQ, f, S, L = st.addresses(st.NAMES)
    row, mat = 8 * N * (s - 1), 8 * N * N * (s - 1)           # bytes to the last stage
    if motion is None:
        out = np.empty(8 * N + 2 + N * N)
        _cdll().end_point(N, L + mat, Q + row, dQ + row, f + row, S + mat, hydro.Kalpha,
                          float(gamma), _checked(y, (2 * N,)), _addr(out))
        num, den = float(out[2 * N]), float(out[2 * N + 1])
        return num, den, out[2 * N + 2:4 * N + 2], (num / den, out[8 * N + 2:].reshape(N, N),
                                                     out[4 * N + 2:6 * N + 2],
                                                     out[6 * N + 2:8 * N + 2])
    n = 2 * N + 1
    if not motion.free:
        motion.ensure(float(y[-1]))
    out = np.empty(3 * N + 4 + 3 * n + N * N)
    e, u, meff = st.addresses(st.MOTION)
    _cdll().end_point_motion(N, motion.address(), float(st.a[-1]), L + mat, Q + row, dQ + row,
                             S + mat, e + row, u + row, meff + 8 * (s - 1), hydro.Kalpha,
                             float(gamma), _checked(y, (n,)), _addr(out))
    num, den = float(out[2 * N]), float(out[2 * N + 1])
    o = 2 * N + 4
    slope, uu, g = out[o:o + n], out[o + n:o + 2 * n], out[o + 2 * n:o + 3 * n]
    wt = out[o + 3 * n:o + 3 * n + N]
    return num, den, slope, (num / den, out[o + 3 * n + N:].reshape(N, N), uu, g, wt)


def stage_rhs(st: StageTables, hydro: HydroArrays, gamma, y, Z, motion=None):
    """dy/da at the stages y + Z_i of st in C (radau_kernel.c stage_rhs or stage_rhs_motion,
    what the Newton iteration evaluates), for the test against ImpactSystem.rhs: (s, n), or
    None where a stage has a' <= 0 or a value that is not finite (ImpactSystem.rhs gives
    NaN rows there). A prescribed speed is extended as far as the stages' times first."""
    extra = 0 if motion is None else 1
    s, N = st.s, st.N
    n = 2 * N + extra
    y = np.ascontiguousarray(y, dtype=float)
    Z = np.ascontiguousarray(Z, dtype=float)
    F, t_need = np.empty((s, n)), np.empty(1)
    tabs = _motion_tables(st, motion)
    while True:
        status = _cdll().stage_rhs_at(s, N, hydro.Kalpha, float(gamma), _checked(y, (n,)),
                                      _checked(Z, (s, n)), *st.addresses(("Q", "dQ", "f", "L")),
                                      None if motion is None else motion.address(), *tabs,
                                      _addr(F), _addr(t_need))
        if status != -3:
            break
        motion.grow(float(t_need[0]))
    return F if status == 0 else None


def wagner(b, bdot, Q, dQ, v=None):
    """The numerator and denominator of (3.37), (M9) at K points (v the K speeds, 1 if
    None), in C (radau_kernel.c `wagner`, the function the stage right-hand sides and the
    end point call): the mirror of dynamics.wagner.contact_speed, compared with it by
    tests/test_kernel.py."""
    arrays = [np.ascontiguousarray(x, dtype=float) for x in (b, bdot, Q, dQ)]
    K, N = arrays[0].shape
    num, den = np.empty(K), np.empty(K)
    va = None if v is None else _checked(np.ascontiguousarray(v, dtype=float), (K,))
    _cdll().wagner(K, N, *(_checked(x, (K, N)) for x in arrays), va, _addr(num), _addr(den))
    return num, den


class _Motion(ctypes.Structure):
    """radau_kernel.c's Motion, field for field."""

    _fields_ = [("kind", _i), ("np", _i), ("extrapolate", _i), ("mu", _d), ("G", _d),
                ("v_c", _d), ("t_c", _d), ("c2pg", _d), ("breaks", _p), ("coef", _p),
                ("gP", _p)]


class MotionArrays(_Addressed):
    """An entry motion as the kernel reads it (radau_kernel.c Motion): kind (1 free drop,
    2 prescribed speed), the number of pieces, whether the last piece goes on past its end
    (Pieces.extrapolate), mu, G, v_c, t_c, 2 pi / gamma, and the addresses of the breaks and
    the n_p x 4 coefficients of a prescribed speed (motion.Pieces' own buffers, not a copy)
    and of the N values gs P (gs the frame's acceleration at contact, with which the shell
    is in equilibrium then: motion.BoundMotion); built from ImpactSystem.compiled_inputs'
    motion. A prescribed speed's pieces may grow (a callable sampled as far as asked, an
    input extended step by step) and an input's gs is known only at contact: the count and
    the addresses are read again whenever either changed (the buffers move when they
    double)."""

    KINDS = {"free": 1, "prescribed": 2}
    _ADDRESSES = ("P_address", "_c", "_address", "_kept", "_count", "_gs")
    # no pieces (a free drop): a break and a row of zeros, so that no read is out of bounds
    _NO_PIECES = (np.zeros(1), np.zeros((1, 4)))

    def __init__(self, motion: dict, gamma: float):
        self.kind = motion["kind"]
        self.free = self.kind == "free"
        self.P = np.ascontiguousarray(motion["P"], dtype=float)
        self.mu = float(motion.get("mu", math.inf)) if self.free else 0.0
        self.pieces = motion.get("pieces")
        self.bound = motion["bound"]             # the BoundMotion: gs, read when refreshed
        self._fields = (self.KINDS[self.kind], 0, 0, self.mu, motion.get("G", 0.0),
                        motion.get("v_contact", 1.0), motion.get("t_contact", 0.0),
                        2 * math.pi / gamma)
        self._take()

    def _take(self):
        self.P_address = _addr(self.P)
        self._c = _Motion(*self._fields)
        self._address = _addressof(self._c)
        self._count = self._gs = None
        self._refresh()

    def _refresh(self):
        p, c = self.pieces, self._c
        if p is None:
            breaks, coef = self._NO_PIECES
        else:
            breaks, coef = p.break_array, p.coef
            c.extrapolate = int(p.extrapolate)
            self._count = p.version
        if self.bound.gs != self._gs:
            self._gs = self.bound.gs
            self._gP = self._gs * self.P
            c.gP = _addr(self._gP)
        # the C reads these arrays where they are: kept referenced until the next refresh
        self._kept = (np.ascontiguousarray(breaks), np.ascontiguousarray(coef))
        c.np = len(breaks) - 1
        c.breaks, c.coef = _addr(self._kept[0]), _addr(self._kept[1])

    def address(self) -> int:
        """The Motion's address, its count and addresses read again first if the pieces
        changed."""
        if (self.pieces is not None and self.pieces.version != self._count) or \
                self.bound.gs != self._gs:
            self._refresh()
        return self._address

    def grow(self, t: float) -> None:
        """ensure(t) where the C asked for more pieces (status -3): an error, not another
        attempt, if none came (an extrapolated speed is known everywhere to the C)."""
        version = self.pieces.version
        self.ensure(t)
        if self.pieces.version == version:
            raise RuntimeError(f"Radau kernel: asked for the speed at t = {t!r} (units of "
                               "T_sc), where no piece can be added")

    def ensure(self, t: float) -> None:
        """Extend a prescribed speed to t (Pieces.ensure: MotionError past a fixed end)."""
        p = self.pieces
        p.ensure(t)
        if len(p.coef) == 0:
            raise MotionError(f"the prescribed speed has no pieces yet, asked for t = {t!r} "
                              "(in units of T_sc)")
        self.address()


def prescribed_speed(motion: MotionArrays, t):
    """v(t) and v'(t) of a prescribed speed in C (radau_kernel.c speed_at, the function the
    stage right-hand sides and the end point call), for the test against Pieces.values."""
    t = np.ascontiguousarray(t, dtype=float)
    v, vd = np.empty(len(t)), np.empty(len(t))
    if _cdll().prescribed_speed(len(t), motion.address(), _addr(t), _addr(v), _addr(vd)):
        raise ValueError("Radau kernel: not a prescribed speed with pieces")
    return v, vd


class OutputKernel:
    """The impact stage's states at output times in C (radau_kernel.c impact_states): the
    root of (3.20) in the step that covers each time (Solver._wetted_radius), then
    ImpactSystem.kinematics with the accelerations and B (3.40) there, in one call however
    many times; the mirror of Solver._impact_states' numpy path, compared with it by
    tests/test_kernel.py. Made by `for_system`; the steps must have polynomial dense output
    (Step.coef) of one shape. Also e.M^-1 e ("eu", e = P - gamma f), for the interface mass
    (M41)."""

    COLUMNS = ("a", "adot", "num", "z", "v", "vdot", "B", "eu")

    def __init__(self, system):
        hydro, K_alpha, self.gamma, motion = system.compiled_inputs()
        self.hydro = HydroArrays(hydro, K_alpha)
        self.motion = None if motion is None else MotionArrays(motion, self.gamma)
        self.P = np.ascontiguousarray(system.P, dtype=float)       # int psi r dr (M20)
        # first contact, for t(a) at constant speed (with motion time is an unknown, and an
        # input's contact is known only when it comes)
        self.t0 = float(system.t0) if motion is None else 0.0
        self.N, self.n = system.N, system.size

    @classmethod
    def for_system(cls, system):
        """An OutputKernel for `system`, or None where the kernel is not loaded
        (CONEFMU_KERNEL=numpy, no compiler) or the system is not one it evaluates."""
        if not available() or getattr(system, "compiled_inputs", lambda: None)() is None:
            return None
        return cls(system)

    def states(self, tau, steps, ends, step_of) -> dict:
        """The states at the times tau (K,): time k in steps[step_of[k]], whose row of ends
        is (a0, a1, t(a0), t(a1)). Returns the dict of Solver._impact_states."""
        N, n = self.N, self.n
        tau = np.ascontiguousarray(tau, dtype=float)
        K = len(tau)
        coefs = [np.ascontiguousarray(st.coef, dtype=float) for st in steps]
        m = coefs[0].shape[0]
        ys = [(np.ascontiguousarray(st.y0, dtype=float), np.ascontiguousarray(st.y1, dtype=float))
              for st in steps]
        for c, (y0, y1) in zip(coefs, ys, strict=True):
            if c.shape != (m, n) or y0.shape != (n,) or y1.shape != (n,):
                raise ValueError("impact_states: steps of different shapes")
        pointers = np.array([[_addr(c) for c in coefs], [_addr(y[0]) for y in ys],
                             [_addr(y[1]) for y in ys]], dtype=np.uintp)
        ends = np.ascontiguousarray(ends, dtype=float)
        step_of = np.ascontiguousarray(step_of, dtype=np.intc)
        if ends.shape != (len(steps), 4) or step_of.shape != (K,):
            raise ValueError("impact_states: inconsistent shapes")
        if self.motion is not None and not self.motion.free and K:
            self.motion.ensure(float(tau.max()))
        width = len(self.COLUMNS) + n + 4 * N
        out = np.empty((K, width))
        hy = self.hydro
        row, size = _addr(pointers), pointers.itemsize * len(steps)
        info = _cdll().impact_states(
            K, N, m, _addr(tau), _addr(step_of), row, row + size, row + 2 * size, _addr(ends),
            hy.P, hy.order, hy.G, *hy.tables, hy.Kalpha,
            self.gamma, self.t0, None if self.motion is None else self.motion.address(),
            _addr(self.P), _addr(out))
        if info == -2:
            raise MemoryError("impact_states: out of memory")
        if info:
            raise ArithmeticError("added-mass matrix I + gamma S is not positive definite")
        d = {name: out[:, i] for i, name in enumerate(self.COLUMNS)}
        o = len(self.COLUMNS)
        Y = out[:, o:o + n]
        d["b"] = Y[:, :N]
        d["y"] = Y
        for i, name in enumerate(("bdot", "bddot", "f", "K_alpha_b")):
            d[name] = out[:, o + n + i * N:o + n + (i + 1) * N]
        return d
