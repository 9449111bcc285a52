"""Which master runs the FMU, as far as it changes what an FMI call should return.

libcosim (libcosimpy, a program linking libcosimc, cosim-cli) runs setup and initialisation
on its worker threads without a catch: when any of those calls fails it calls
std::terminate and the process ends (SIGABRT), even with a valid instance beside the failed
one, while a failed doStep (Discard or Fatal) only stops the execution. FmiSlave's
init_error_policy "auto" asks `host_ends_process_on_init_error` whether to defer an
initialisation error to the first doStep (guard.py).
"""

from __future__ import annotations

import os
from typing import Optional

__all__ = ["host_ends_process_on_init_error"]

_HOST_ENDS_ON_INIT_ERROR: Optional[bool] = None


def host_ends_process_on_init_error() -> bool:
    """True if this process is a master known to end the process when an FMU's
    initialisation fails: libcosim (see the module docstring).

    ``CONEFMU_INIT_ERRORS=defer`` (or ``fatal``) overrides the detection, e.g. for another
    master with the same behaviour.  Detected from /proc/self/maps (a library named
    libcosim*) and the executable's name (cosim-cli links libcosim statically); cached.
    """
    global _HOST_ENDS_ON_INIT_ERROR
    forced = os.environ.get("CONEFMU_INIT_ERRORS", "").strip().lower()
    if forced in ("defer", "fatal"):
        return forced == "defer"
    if _HOST_ENDS_ON_INIT_ERROR is None:
        found = False
        try:
            found = os.path.basename(os.readlink("/proc/self/exe")) in ("cosim", "cosim.exe")
            with open("/proc/self/maps") as maps:
                for line in maps:
                    name = line.rstrip("\n").rsplit("/", 1)[-1]
                    if name.startswith("libcosim") and ".so" in name:
                        found = True
                        break
        except OSError:
            pass
        _HOST_ENDS_ON_INIT_ERROR = found
    return _HOST_ENDS_ON_INIT_ERROR
