"""Python thread states of the host's own threads, kept between FMI calls.

pythonfmu's C++ side wraps every FMI call in PyGILState_Ensure() ... PyGILState_Release().
On a thread Python does not know -- libcosim's worker threads, the threads of any C host --
Ensure creates a PyThreadState and Release deletes it again at the end of the same call. So
every fmi2DoStep, fmi2GetReal, ... pays for a new thread state, whose first Python frame maps
a fresh 16 KiB frame stack (mmap + page faults) that the deletion unmaps again. Measured in
libcosim (0.1 ms steps, a last-value observer, a 2-core machine; bench/fmu_step_split.py,
CPU per step): a falling mass (doStep + getReal) 27 us without keeping the states, 9 us
with; ConeFMU (doStep, getReal, getInteger, getString) spends 72 us outside Python without,
20 with: 8-13 us per FMI call. perf: mmap, munmap and page faults under
_PyThreadState_BumpFramePointerSlow, PyThreadState_New, tstate_delete_common.

ThreadStates.keep() takes one more PyGILState_Ensure the first time a foreign thread calls
in: Release then never drops the count to zero and the state lives on between calls. A
thread state of a thread that has ended would stay in the interpreter for good (libcosim
starts new workers for every execution), so whenever a new thread is kept, the states of
kept threads that have ended are deleted (PyThreadState_Clear + PyThreadState_Delete, what
the interpreter itself does at exit with the states of threads that are gone).

Only on CPython 3.10 and 3.11: there PyThreadState_Delete of another thread's state leaves
the calling thread's PyGILState binding alone (tstate_delete_common clears it only if it is
the deleted state). From 3.12 on, deleting a state bound by PyGILState from another thread
unbinds the *calling* thread (unbind_gilstate_tstate), so the reclaim would break the host;
there the states are not kept (CONEFMU_KEEP_THREAD_STATE=1 forces keeping without reclaim, a
leak of one thread state per thread that ever called in). CONEFMU_KEEP_THREAD_STATE=0 turns
it off everywhere (for measurements).
"""

from __future__ import annotations

import ctypes
import os
import sys
import threading
from typing import Dict

__all__ = ["ThreadStates", "THREAD_STATES", "keep_thread_state"]


class ThreadStates:
    """Keeps a Python thread state alive on each foreign thread that calls the FMU."""

    def __init__(self):
        self._local = threading.local()
        self._kept: Dict[int, tuple] = {}     # address -> (PyThreadState_GetID, native tid)
        self._lock = threading.Lock()
        setting = os.environ.get("CONEFMU_KEEP_THREAD_STATE", "")
        supported = sys.platform.startswith("linux") and sys.implementation.name == "cpython" \
            and sys.version_info[:2] in ((3, 10), (3, 11))
        self.enabled = setting not in ("0", "false") and (supported or setting == "1")
        self.reclaim = supported
        self.kept_total = 0
        self.reclaimed_total = 0
        if not self.enabled:
            return
        api = ctypes.pythonapi

        def fn(name, restype, *argtypes):
            f = getattr(api, name)
            f.restype, f.argtypes = restype, list(argtypes)
            return f

        vp = ctypes.c_void_p
        self._ensure = fn("PyGILState_Ensure", ctypes.c_int)
        self._this = fn("PyGILState_GetThisThreadState", vp)
        self._get_id = fn("PyThreadState_GetID", ctypes.c_uint64, vp)
        self._interp = fn("PyInterpreterState_Get", vp)
        self._head = fn("PyInterpreterState_ThreadHead", vp, vp)
        self._next = fn("PyThreadState_Next", vp, vp)
        self._clear = fn("PyThreadState_Clear", None, vp)
        self._delete = fn("PyThreadState_Delete", None, vp)

    def keep(self) -> None:
        """Call at the start of every FMI entry point (cheap after the first call)."""
        if not self.enabled or "kept" in self._local.__dict__:
            return
        self._local.kept = True          # this thread state is new (or Python's own thread)
        if threading.get_ident() in getattr(threading, "_active", ()):
            return                       # the main thread or a Python thread: Python owns it
        with self._lock:
            if self.reclaim:
                self._reclaim_ended()
            self._ensure()               # the extra count: the state outlives this call
            address = self._this()
            self._kept[address] = (self._get_id(address), threading.get_native_id())
            self.kept_total += 1

    def _reclaim_ended(self) -> None:
        """Delete the kept states of threads that have ended (GIL held)."""
        if not self._kept:
            return
        alive = set()
        address = self._head(self._interp())
        while address:
            alive.add(address)
            address = self._next(address)
        for address, (state_id, native_id) in list(self._kept.items()):
            if address not in alive or self._get_id(address) != state_id:
                del self._kept[address]       # deleted by someone else (fork, finalisation)
            elif not os.path.exists(f"/proc/self/task/{native_id}"):
                del self._kept[address]
                self._clear(address)
                self._delete(address)
                self.reclaimed_total += 1

    def kept_states(self) -> int:
        return len(self._kept)


THREAD_STATES = ThreadStates()
keep_thread_state = THREAD_STATES.keep
