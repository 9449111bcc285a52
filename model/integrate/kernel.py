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

__all__ = ["lib", "available", "origin", "describe", "factor", "solve", "attempt", "stage_tables",
           "end_point", "wagner", "build_library", "library_name", "SOURCE"]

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


def _addr(x):
    return x.ctypes.data


def _checked(x, shape):
    if not (isinstance(x, np.ndarray) and x.dtype == np.float64 and x.shape == shape
            and x.flags.c_contiguous):
        raise ValueError(f"Radau kernel: expected a C-contiguous float64 array of shape {shape}")
    return x.ctypes.data


def _compilers():
    env = os.environ.get("CC")
    names = [env] if env else []
    names += ["cc", "gcc", "clang"]
    seen = []
    for name in names:
        path = shutil.which(name)
        if path and path not in seen:
            seen.append(path)
    return seen


def _build(target: Path) -> Path | None:
    """Compile SOURCE into `target` (written under a temporary name, then renamed, so that
    processes compiling at the same time never load a half-written file)."""
    errors = []
    for cc in _compilers():
        for flags in _FLAG_SETS:
            target.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=target.stem, suffix=".tmp")
            os.close(fd)
            cmd = [cc, *flags, "-o", tmp, str(SOURCE), "-lm"]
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


def _load(path: Path):
    cdll = ctypes.CDLL(str(path))
    signatures = {
        "radau_factor": [_i, _i, _p, _d] + [_p] * 8,
        "radau_solve": [_i, _i, _i, _p, _d] + [_p] * 8,
        "radau_attempt": [_i, _i, _i, _d, _d, _p, _p, _d, _p, _p, _p, _p, _d] + [_p] * 6
        + [_d, _d, _d, _d, _i] + [_p] * 7,
        "stage_tables": [_i] * 5 + [_p] * 8 + [_d] + [_p] * 5,
        "end_point": [_i] + [_p] * 6 + [_d, _p, _p],
        "wagner": [_i, _i] + [_p] * 6,
    }
    for name, argtypes in signatures.items():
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
                          "runs its numpy code (about 3x the CPU per step): "
                          + "; ".join(_state.get("build_errors", []))[:500],
                          RuntimeWarning, stacklevel=2)
        _state["lib"], _state["origin"] = cdll, origin if cdll is not None else "numpy"
        _state["path"] = str(path) if cdll is not None else None
        return cdll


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
    address (numpy's .ctypes.data costs ~1 us) and a deep copy is one array copy; no address
    is ever stored in it, so a copied or unpickled one is as good as the original."""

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
        base, offsets = self.buf.ctypes.data, self.offsets
        return tuple(base + offsets[name][0] for name in names)


class IterationMatrices(_Packed):
    """The factorised s_k I - J of one step size (radau_kernel.c): K = 1 + number of complex
    pairs systems, k = 0 the real one."""

    NAMES = ("sv", "M0", "g", "LU", "piv", "w", "den")

    def __init__(self, N, K, adot):
        super().__init__([("sv", np.complex128, (K,)), ("M0", float, (N, N)),
                          ("g", float, (2 * N,)), ("LU", np.complex128, (K, N, N)),
                          ("piv", np.int32, (K, N)), ("w", np.complex128, (K, 2 * N)),
                          ("den", np.complex128, (K,))])
        self.N, self.K, self.adot = N, K, float(adot)

    def args(self):
        """(sv, adot, M0, g, LU, piv, w, den): the order of the C functions' arguments."""
        sv, M0, g, LU, piv, w, den = self.addresses(self.NAMES)
        return sv, self.adot, M0, g, LU, piv, w, den


def factor(sv, adot, M0, u, g, Kalpha) -> IterationMatrices:
    """Factorise s_k I - J for every s_k in sv, with J = [[0, M0^-1], [-K/alpha, 0]] / a'
    - u g^T (ImpactSystem.jacobian_parts)."""
    N = M0.shape[0]
    it = IterationMatrices(N, len(sv), adot)
    if M0.shape != (N, N) or Kalpha.shape != (N, N) or np.shape(u) != (2 * N,) \
            or np.shape(g) != (2 * N,):
        raise ValueError("Radau kernel: inconsistent shapes of the Jacobian parts")
    it.view("sv")[:] = sv
    it.view("M0")[:] = M0
    it.view("g")[:] = g
    u = np.ascontiguousarray(u, dtype=float)
    sv_a, adot_, M0_a, g_a, LU, piv, w, den = it.args()
    info = lib().radau_factor(N, it.K, sv_a, adot_, M0_a, _checked(Kalpha, (N, N)), _addr(u),
                              g_a, LU, piv, w, den)
    if info:
        raise ArithmeticError("singular iteration matrix in Radau step")
    return it


def solve(it: IterationMatrices, k: int, r) -> np.ndarray:
    """Re (s_k I - J)^-1 r for a real r of length 2N."""
    if not 0 <= k < it.K:
        raise ValueError(f"Radau kernel: system index {k} not in [0, {it.K})")
    r = np.ascontiguousarray(r, dtype=float)
    x = np.empty(2 * it.N)
    lib().radau_solve(it.N, it.K, k, *it.args(), _checked(r, x.shape), _addr(x))
    return x


class StageTables(_Packed):
    """Q, Q', f, L (Cholesky factor of M = I + gamma S) and S at the stages of one step."""

    NAMES = ("Q", "dQ", "f", "S", "L")          # the order stage_tables writes them in

    def __init__(self, s, N):
        super().__init__([("Q", float, (s, N)), ("dQ", float, (s, N)), ("f", float, (s, N)),
                          ("L", float, (s, N, N)), ("S", float, (s, N, N))])
        self.s, self.N = s, N


class HydroArrays:
    """The addresses of the arrays of a HydroTables and of K / alpha, taken once per stepper
    (whose backend holds this object and, through it, the arrays themselves)."""

    def __init__(self, hydro, Kalpha):
        coef, coef_QdQ = hydro.coef_Q, hydro.coef_QdQ
        breaks, S_breaks, f_breaks = hydro.interp.breaks, hydro.S_breaks, hydro.f_breaks
        gs, gw = hydro.gauss
        self.N = N = hydro.n_modes
        self.P, nb = coef.shape[0], coef.shape[1]
        self.order, self.G = nb - 1, len(gs)
        P = self.P
        self.arrays = (breaks, coef_QdQ, coef, S_breaks, f_breaks, gs, gw, Kalpha)
        shapes = ((P + 1,), (P, nb, 2 * N), (P, nb, N), (P + 1, N, N), (P + 1, N), (self.G,),
                  (self.G,), (N, N))
        addr = [_checked(x, shape) for x, shape in zip(self.arrays, shapes, strict=True)]
        self.tables, self.Kalpha = tuple(addr[:7]), addr[7]


def stage_tables(hydro: HydroArrays, gamma: float, a) -> StageTables:
    """Q, Q', f, L and S at the points a, in C: the values of HydroTables.at, and L where
    ImpactSystem.tables_at gives M^-1."""
    a = np.ascontiguousarray(a, dtype=float)
    st = StageTables(len(a), hydro.N)
    info = lib().stage_tables(st.s, hydro.N, hydro.P, hydro.order, hydro.G, _addr(a),
                              *hydro.tables, float(gamma),
                              *st.addresses(st.NAMES))
    if info:
        raise ArithmeticError("added-mass matrix I + gamma S is not positive definite")
    return st


class MethodArrays:
    """The addresses of a Radau IIA method's constants (radau_iia_coefficients), in the order
    radau_attempt reads them, as one array of pointers; the arrays are held here."""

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
        self.pointers = np.array([x.ctypes.data for x in self.arrays], dtype=np.uintp)
        self.address = self.pointers.ctypes.data


def attempt(method: MethodArrays, it: IterationMatrices, st: StageTables, hydro: HydroArrays,
            gamma, h, y, f0, Z_prev, h_prev, rtol, atol_blocks, tol, maxiter):
    """RadauIIA._attempt in C: the starting guess (Z_prev extrapolated, or 0 if Z_prev is
    None), the Newton iteration and the error estimate. Returns (status, Z, n_iter, rate,
    nfev, err, err_norm, ZE, scale) with status 1 converged, 0 not converged, -1 a stage
    where a' <= 0 or a value not finite; err, err_norm, ZE and scale only with status 1."""
    s, N, n = method.s, hydro.N, 2 * hydro.N
    if not (it.N == st.N == N and st.s == s and it.K == method.m + 1):
        raise ValueError("Radau kernel: inconsistent shapes")
    Z = np.empty((s, n))
    vec = np.empty((3, n))
    out = np.empty(4)
    zp = None if Z_prev is None else _checked(Z_prev, (s, n))
    status = lib().radau_attempt(
        s, N, method.m, float(h), float(h_prev), method.address, hydro.Kalpha, float(gamma),
        _checked(y, (n,)), _checked(f0, (n,)), zp, *it.args(), float(rtol),
        float(atol_blocks[0]), float(atol_blocks[1]), float(tol), int(maxiter),
        *st.addresses(("Q", "dQ", "f", "L")), _addr(Z), _addr(vec), _addr(out))
    if status == -2:
        raise MemoryError("Radau kernel: out of memory")
    rate = None if not np.isfinite(out[1]) else float(out[1])
    if status != 1:
        return status, Z, int(out[0]), rate, int(out[2]), None, None, None, None
    return status, Z, int(out[0]), rate, int(out[2]), vec[0], float(out[3]), vec[1], vec[2]


def end_point(st: StageTables, hydro: HydroArrays, gamma, y) -> np.ndarray:
    """At the last stage of st (a step's end, c = 1), one array: db/dt (N), M^-1 Q (N), num,
    den, the slope dy/da (2N), u (2N), g (2N) and M (N x N, flat) of radau_kernel.c's
    end_point: ImpactSystem.kinematics, rhs and jacobian_parts there."""
    N, s = st.N, st.s
    out = np.empty(8 * N + 2 + N * N)
    Q, dQ, f, S, L = st.addresses(st.NAMES)
    row, mat = 8 * N * (s - 1), 8 * N * N * (s - 1)           # bytes to the last stage
    lib().end_point(N, L + mat, Q + row, dQ + row, f + row, S + mat, hydro.Kalpha,
                    float(gamma), _checked(y, (2 * N,)), _addr(out))
    return out


def wagner(b, bdot, Q, dQ):
    """The numerator and denominator of (3.37) at K points, in C (radau_kernel.c `wagner`,
    the function the stage right-hand sides and the end point call): the mirror of
    dynamics.wagner.contact_speed, compared with it by tests/test_kernel.py."""
    arrays = [np.ascontiguousarray(x, dtype=float) for x in (b, bdot, Q, dQ)]
    K, N = arrays[0].shape
    num, den = np.empty(K), np.empty(K)
    lib().wagner(K, N, *(_checked(x, (K, N)) for x in arrays), _addr(num), _addr(den))
    return num, den
