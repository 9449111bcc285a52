"""The exit-time crash of pythonfmu 0.7.0 and its fix: pythonfmu's own finaliser registered
with libc's exit handlers, last (see the comment below; docs/fmi.md)."""

from __future__ import annotations

import ctypes
import os
import sys
import threading
from typing import Any, Dict

__all__ = ["install_exit_workaround", "refresh_exit_hook", "finalize_pythonfmu_libraries",
           "loaded_pythonfmu_libraries"]

#
# pythonfmu's library keeps a static std::shared_ptr<PyState>.  Its C++ destructor is
# registered with __cxa_atexit when the library is loaded (dlopen), and the library is never
# unloaded (it has STB_GNU_UNIQUE symbols; fmpy does not even free an instance after an
# error), so exit() runs it; then _dl_fini runs the ELF destructor onLibraryUnload() ->
# finalizePythonInterpreter() -> `pyState = nullptr` on the destroyed shared_ptr.  Two bugs
# follow, one per kind of host:
#
# * C hosts (no Python in the process; pythonfmu owns the interpreter): ~PyState joins
#   pythonfmu's own thread, which runs Py_Finalize.  exit handlers run in reverse order of
#   registration, so every handler registered *after* the library was loaded has already
#   run: the C++ static destructors of the extension modules imported since (numpy's
#   _multiarray_umath, scipy.special's ufunc tables, the pybind11 internals of scipy.optimize
#   /fft/spatial, thousands of std::string statics of HiGHS...).  Py_Finalize then frees
#   Python objects that point into that freed memory: SIGSEGV or "corrupted double-linked
#   list" (gdb: exit -> ~shared_ptr<PyState> -> join -> Py_FinalizeEx -> gc -> free).  It
#   needs the scipy.optimize/integrate imports of a cold table build to show (15 of 20 runs).
# * Python hosts (the interpreter is the host's; ~PyState does no Python call): the second
#   release of the control block by onLibraryUnload (valgrind: invalid read in
#   finalizePythonInterpreter from _dl_fini) intermittently corrupts the heap.
#
# The fix: register the library's own exported finalizePythonInterpreter *function pointer*
# with libc's __cxa_atexit (no Python code runs at exit, so it is safe after the host has
# finalised Python), and register it again whenever modules were imported since, so that it
# is always registered after every competing handler and therefore runs before all of them
# and before ~shared_ptr: Py_Finalize then runs while every library is intact (a C host
# exits like a Python process), and the later destructor and onLibraryUnload see an empty
# shared_ptr and do nothing.  finalizePythonInterpreter is idempotent while the shared_ptr is
# alive (the second call resets an empty pointer), which all our registrations are, so
# several registrations cannot finalise twice.  The library is pinned (RTLD_NODELETE) so the
# registered pointer stays valid until exit.  When: at every fmi2Instantiate (a new
# extraction of an FMU is a new library with its own state) and at the end of every FMI
# call that imported modules (len(sys.modules) changed: one comparison per call otherwise).
# The libraries are found in /proc/self/maps, not with dl_iterate_phdr: its callback would
# run Python under the loader's lock, and a thread importing an extension module (it holds
# the GIL, then waits for that lock in dlopen) deadlocked a host with one thread per instance
# (gdb).  Limits: handlers registered after the last FMI call that imported something (e.g.
# a lazily initialised C++ function-local static) still run before Py_Finalize (none seen
# with this FMU: gdb shows no __cxa_atexit after the first doStep); a host calling exit()
# from inside an FMI call (holding the GIL) would hang in Py_Finalize, as it did before.

_exit_hook_installed = False  # True once a finalizer has been registered with libc
_exit_hook_lock = threading.Lock()
_exit_hook_modules = -1  # len(sys.modules) at the last registration
_exit_hook_pinned: Dict[str, Any] = {}  # library path -> (CDLL, number of registrations)
_EXIT_HOOK_MAX_REGISTRATIONS = 256  # per library; glibc stores 32 handlers per 1 kB block


class _DlPhdrInfo(ctypes.Structure):
    # Only the leading fields of struct dl_phdr_info are needed.
    _fields_ = [("dlpi_addr", ctypes.c_void_p), ("dlpi_name", ctypes.c_char_p),
                ("dlpi_phdr", ctypes.c_void_p), ("dlpi_phnum", ctypes.c_uint16)]


_DL_ITERATE_CB = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(_DlPhdrInfo), ctypes.c_size_t,
                                  ctypes.c_void_p)


def _loaded_objects() -> list:
    """Names of all loaded ELF objects, exactly as the loader recorded them.

    dl_iterate_phdr rather than /proc/self/maps: the recorded name is what
    dlopen(RTLD_NOLOAD) matches against, even after the host deleted the extracted
    FMU directory (fmpy.simulate_fmu does), where maps would say "(deleted)".
    """
    names = []

    def collect(info, _size, _data):
        name = info.contents.dlpi_name
        if name:
            names.append(os.fsdecode(name))
        return 0

    libc = ctypes.CDLL(None)
    libc.dl_iterate_phdr(_DL_ITERATE_CB(collect), None)
    return names


def _pythonfmu_libraries(names) -> list:
    found = []
    marker = os.sep + "binaries" + os.sep
    for name in names:
        if marker not in name or not name.endswith(".so") or name in found:
            continue
        try:
            lib = ctypes.CDLL(name, mode=os.RTLD_NOLOAD | os.RTLD_NOW)
        except OSError:
            continue
        if hasattr(lib, "finalizePythonInterpreter") and hasattr(lib, "fmi2Instantiate"):
            found.append(name)
    return found


def loaded_pythonfmu_libraries() -> list:
    """Paths of loaded FMU binaries that are pythonfmu export libraries.

    Also finds libraries whose folder the host has deleted.  Runs a Python callback under
    the dynamic loader's lock: a thread importing an extension module meanwhile (it holds
    the GIL and waits for that lock) deadlocks the process, so never call this while
    other threads may run Python (the exit hook uses :func:`_mapped_pythonfmu_libraries`).
    """
    if not sys.platform.startswith("linux"):
        return []
    return _pythonfmu_libraries(_loaded_objects())


def _mapped_pythonfmu_libraries() -> list:
    """Like :func:`loaded_pythonfmu_libraries`, from /proc/self/maps: no loader lock held
    while Python runs, but a library whose file was deleted is not found (dlopen with
    RTLD_NOLOAD matches a loaded object by path, else by device and inode of the file)."""
    names = []
    try:
        with open("/proc/self/maps") as maps:
            for line in maps:
                fields = line.rstrip("\n").split(maxsplit=5)
                if len(fields) == 6 and fields[5].endswith(".so") and fields[5] not in names:
                    names.append(fields[5])
    except OSError:
        return []
    return _pythonfmu_libraries(names)


def finalize_pythonfmu_libraries() -> list:
    """Call ``finalizePythonInterpreter()`` of every loaded pythonfmu library now.

    For a host about to exit (in a C host this finalises Python: no FMU call may follow);
    the exit hook does the same by itself.  Returns the library paths.
    """
    done = []
    for name in loaded_pythonfmu_libraries():
        lib = ctypes.CDLL(name, mode=os.RTLD_NOLOAD | os.RTLD_NOW)
        fn = lib.finalizePythonInterpreter
        fn.argtypes, fn.restype = [], None
        fn()
        done.append(name)
    return done


def _register_finalizers(all_libraries: bool) -> int:
    """Register finalizePythonInterpreter of the loaded pythonfmu libraries with libc: all
    of them, or (all_libraries False) those not registered yet."""
    libc = ctypes.CDLL(None)
    cxa_atexit = libc.__cxa_atexit  # atexit() itself is not exported by glibc
    cxa_atexit.argtypes, cxa_atexit.restype = [ctypes.c_void_p] * 3, ctypes.c_int
    registered = 0
    for name in _mapped_pythonfmu_libraries():
        lib, count = _exit_hook_pinned.get(name, (None, 0))
        if lib is None:
            # Pinned: dlclose can never unload it, so the pointer is valid at exit.
            lib = ctypes.CDLL(name, mode=os.RTLD_NOLOAD | os.RTLD_NOW | os.RTLD_NODELETE)
        elif not all_libraries or count >= _EXIT_HOOK_MAX_REGISTRATIONS:
            continue
        address = ctypes.cast(lib.finalizePythonInterpreter, ctypes.c_void_p).value
        # void (*)(void) called as void (*)(void *): the argument is ignored on every ABI
        # glibc supports.  dso_handle NULL: run at exit only.
        if cxa_atexit(address, None, None) == 0:
            _exit_hook_pinned[name] = (lib, count + 1)
            registered += 1
    return registered


def install_exit_workaround(new_library: bool = False) -> bool:
    """Register the exit hook: again for every library if modules were imported since the
    last time, and for libraries loaded since if ``new_library`` (fmi2Instantiate).

    Cheap when there is nothing to do (one len()); :class:`FmiSlave` calls it at the end of
    every FMI call.  Returns True if a finalizer is registered.  Set
    ``CONEFMU_NO_EXIT_WORKAROUND=1`` to disable it (used to measure the crash).
    """
    global _exit_hook_installed, _exit_hook_modules
    if len(sys.modules) == _exit_hook_modules and not new_library:
        return _exit_hook_installed
    if os.environ.get("CONEFMU_NO_EXIT_WORKAROUND", "") not in ("", "0") or \
            not sys.platform.startswith("linux"):
        _exit_hook_modules = len(sys.modules)
        return False
    with _exit_hook_lock:
        modules = len(sys.modules)
        try:
            if _register_finalizers(all_libraries=modules != _exit_hook_modules):
                _exit_hook_installed = True
        except (OSError, AttributeError, ValueError):  # never fail an FMI call for it
            pass
        # Set only now: an import by another thread meanwhile triggers one more round.
        _exit_hook_modules = modules
    return _exit_hook_installed


def refresh_exit_hook() -> None:
    """The check at the end of every FMI call: register again if modules were imported."""
    if len(sys.modules) != _exit_hook_modules:
        install_exit_workaround()
