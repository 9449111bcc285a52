"""The exit-time abort of pythonfmu 0.7.0 and its workaround (see the package docstring)."""

from __future__ import annotations

import atexit
import ctypes
import os
import sys
import threading

__all__ = ["install_exit_workaround", "finalize_pythonfmu_libraries",
           "loaded_pythonfmu_libraries"]

#
# pythonfmu's library keeps a static std::shared_ptr<PyState>.  When the process exits
# with the library still loaded (always, in practice: the library contains
# STB_GNU_UNIQUE symbols so dlclose never unloads it; and fmpy does not even free an
# instance after an error), exit() first runs the C++ static destructor of that
# shared_ptr and then the ELF destructor onLibraryUnload() -> finalizePythonInterpreter()
# -> `pyState = nullptr` on the already destroyed shared_ptr, releasing the freed control
# block a second time (valgrind: invalid read in finalizePythonInterpreter from _dl_fini).
# glibc then sometimes aborts with "corrupted double-linked list".  Calling the exported
# finalizePythonInterpreter() from a Python atexit hook releases the state while it is
# still alive; the two later calls then see an empty shared_ptr and do nothing.

_exit_hook_installed = False
_exit_hook_lock = threading.Lock()


class _DlPhdrInfo(ctypes.Structure):
    # Only the leading fields of struct dl_phdr_info are needed.
    _fields_ = [
        ("dlpi_addr", ctypes.c_void_p),
        ("dlpi_name", ctypes.c_char_p),
        ("dlpi_phdr", ctypes.c_void_p),
        ("dlpi_phnum", ctypes.c_uint16),
    ]


_DL_ITERATE_CB = ctypes.CFUNCTYPE(
    ctypes.c_int, ctypes.POINTER(_DlPhdrInfo), ctypes.c_size_t, ctypes.c_void_p
)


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


def loaded_pythonfmu_libraries() -> list:
    """Paths of loaded FMU binaries that are pythonfmu export libraries."""
    if not sys.platform.startswith("linux"):
        return []
    found = []
    marker = os.sep + "binaries" + os.sep
    for name in _loaded_objects():
        if marker not in name or not name.endswith(".so") or name in found:
            continue
        try:
            lib = ctypes.CDLL(name, mode=os.RTLD_NOLOAD | os.RTLD_NOW)
        except OSError:
            continue
        if hasattr(lib, "finalizePythonInterpreter") and hasattr(lib, "fmi2Instantiate"):
            found.append(name)
    return found


def finalize_pythonfmu_libraries() -> list:
    """Call ``finalizePythonInterpreter()`` of every loaded pythonfmu library.

    Only safe at process exit (it drops pythonfmu's interpreter state); it does not
    finalize Python when the host owns the interpreter.  Returns the library paths.
    """
    done = []
    for name in loaded_pythonfmu_libraries():
        lib = ctypes.CDLL(name, mode=os.RTLD_NOLOAD | os.RTLD_NOW)
        fn = lib.finalizePythonInterpreter
        fn.argtypes, fn.restype = [], None
        fn()
        done.append(name)
    return done


def _exit_hook() -> None:
    # In a non-Python host, pythonfmu's own worker thread runs Py_Finalize from inside
    # finalizePythonInterpreter(); re-entering it from there would join the thread from
    # itself.  Py_Finalize of a Python host always runs on the main thread (tid == pid).
    if threading.get_native_id() != os.getpid():
        return
    try:
        finalize_pythonfmu_libraries()
    except Exception:  # never turn a clean exit into a failing one
        pass


def install_exit_workaround() -> bool:
    """Register the atexit hook once per process; returns True if it is active.

    Set ``CONEFMU_NO_EXIT_WORKAROUND=1`` to disable it (used to measure the crash).
    """
    global _exit_hook_installed
    if os.environ.get("CONEFMU_NO_EXIT_WORKAROUND", "") not in ("", "0"):
        return False
    if not sys.platform.startswith("linux"):
        return False
    with _exit_hook_lock:
        if not _exit_hook_installed:
            atexit.register(_exit_hook)
            _exit_hook_installed = True
    return True

