"""Reusable FMI 2.0 co-simulation plumbing on top of pythonfmu 0.7.0.

A concrete slave subclasses :class:`FmiSlave`, declares its variables with
:meth:`~FmiSlave.parameter` / :meth:`~FmiSlave.input` / :meth:`~FmiSlave.output` (unit,
displayUnit, min, max, nominal, description) and implements hooks (``step``,
``on_exit_initialization``, ``get_full_state``, ...) instead of pythonfmu's entry points,
which guard.py implements once. Why the indirection: pythonfmu's C++ wrapper maps every
exception to fmi2Fatal and loses its text, DECREFs objects twice after a failure, checks no
FMI life cycle, writes no units or InitialUnknowns, saves only registered variables and can
abort the host at exit; docs/fmi.md lists each trap and the module that works around it.
"""

from pythonfmu import DefaultExperiment

from .build import build_fmu
from .exit_hook import (finalize_pythonfmu_libraries, install_exit_workaround,
                        loaded_pythonfmu_libraries)
from .guard import SlaveError, StepDiscard
from .hosts import host_ends_process_on_init_error
from .slave import FmiSlave
from .threads import THREAD_STATES, ThreadStates
from .warn import route_warnings_to_fmi_logger
from .xml import UNITS, UnitDef

__all__ = ["DefaultExperiment", "FmiSlave", "SlaveError", "StepDiscard", "UnitDef", "UNITS",
           "build_fmu", "install_exit_workaround", "finalize_pythonfmu_libraries",
           "loaded_pythonfmu_libraries", "THREAD_STATES", "ThreadStates",
           "host_ends_process_on_init_error", "route_warnings_to_fmi_logger"]
