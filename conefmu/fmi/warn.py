"""Warnings raised during an FMI call go to the FMI logger of the instance making the call.

In an FMU, warnings.warn (the kernel build that failed, a cache that cannot be written, a
numpy RuntimeWarning) would print to the host's stderr, which a master rarely shows and
never attributes to an instance. While an FMI call of a slave runs on a thread (guard.py
marks it with `calling`), the warnings module's showwarning() sends what passes the warnings
filters to that slave's log with status warning instead; outside FMI calls (and for explicit
file= targets) it calls the previous showwarning. A hook rather than catch_warnings() in
every call: catch_warnings swaps module-global state (not thread-safe) and costs
microseconds.
"""

from __future__ import annotations

import os
import threading
import warnings
from typing import Callable, Optional

from pythonfmu.enums import Fmi2Status

__all__ = ["calling", "route_warnings_to_fmi_logger"]

calling = threading.local()  # .slave: the FmiSlave whose FMI call runs on this thread
_previous_showwarning: Optional[Callable] = None


def _show_warning(message, category, filename, lineno, file=None, line=None):
    slave = getattr(calling, "slave", None)
    if slave is not None and file is None:
        try:
            where = f"{os.path.basename(str(filename))}:{lineno}"
            slave.log(f"{category.__name__}: {message} [{where}]", Fmi2Status.warning)
            return
        except Exception:
            pass
    previous = _previous_showwarning
    if previous is None or getattr(previous, "__qualname__", None) == "_show_warning":
        previous = warnings._showwarning_orig  # (a reloaded copy of this module: no loop)
    previous(message, category, filename, lineno, file, line)


def route_warnings_to_fmi_logger() -> None:
    """Install the showwarning hook (idempotent; FmiSlave does it at fmi2Instantiate)."""
    global _previous_showwarning
    if warnings.showwarning is not _show_warning:
        _previous_showwarning = warnings.showwarning
        warnings.showwarning = _show_warning
