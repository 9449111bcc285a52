"""FmiSlave: the pythonfmu slave base class of conefmu's FMUs, assembled from the plumbing of
this package (guard.py, variables.py, xml.py, exit_hook.py)."""

from __future__ import annotations

import functools
import math
import sys
import traceback
from abc import abstractmethod
from typing import Any, Dict, Optional

from pythonfmu import Fmi2Slave

from .exit_hook import install_exit_workaround
from .guard import ENTRY_POINTS, INSTANTIATED, GuardMixin, SlaveError, StepDiscard
from .variables import VariablesMixin
from .warn import route_warnings_to_fmi_logger
from .xml import XmlMixin

__all__ = ["FmiSlave"]


class FmiSlave(GuardMixin, VariablesMixin, XmlMixin, Fmi2Slave):
    """pythonfmu slave with units/ranges in the XML, safe error mapping and full state.

    Class attributes a subclass may set:

    ``default_experiment``   pythonfmu ``DefaultExperiment(start_time, stop_time, step_size)``
    ``extra_units``          ``{name: UnitDef}`` added to :data:`UNITS`
    ``discard_exceptions``   exception types from :meth:`step` mapped to fmi2Discard
    ``check_finite_outputs`` treat non-finite Real outputs after a step as a discard
    ``init_error_policy``    "fatal" (default): a failed initialization returns fmi2Fatal.
                             "defer": log it (status error), return fmi2OK, and discard
                             every step, logging the cause again (status error) -- for
                             masters that cannot survive a failed initialization
                             (libcosim calls std::terminate, killing the host process).
                             "auto": "defer" where hosts.host_ends_process_on_init_error
                             says so (libcosim), else "fatal".

    Hooks: :meth:`on_setup_experiment`, :meth:`on_enter_initialization`,
    :meth:`validate_parameters`, :meth:`on_exit_initialization`, :meth:`step`,
    :meth:`on_terminate`, :meth:`get_full_state`, :meth:`set_full_state`.
    """

    discard_exceptions: tuple = (StepDiscard, ArithmeticError)
    check_finite_outputs: bool = True
    init_error_policy: str = "fatal"

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        # Overriding an entry point would silently bypass the error guard.
        clash = sorted(ENTRY_POINTS.intersection(vars(cls)))
        if clash:
            raise TypeError(f"{cls.__name__} overrides pythonfmu entry point(s) {clash}; "
                            "implement the FmiSlave hooks (step, on_exit_initialization, ...) "
                            "instead")
        # An exception in __init__ (i.e. in fmi2Instantiate) happens before the C++ side
        # holds the log queue, so the host only gets "unknown error": stderr is the one
        # channel left.  Keep __init__ to variable declarations; build models later.
        init = vars(cls).get("__init__")
        if init is not None:

            @functools.wraps(init)
            def __init__(self, *args, **kwargs):
                try:
                    init(self, *args, **kwargs)
                except BaseException as exc:
                    if not getattr(exc, "_conefmu_reported", False):
                        print(f"{cls.__qualname__}.__init__ failed:", file=sys.stderr)
                        traceback.print_exc(file=sys.stderr)
                        try:
                            exc._conefmu_reported = True
                        except Exception:
                            pass
                    raise

            cls.__init__ = __init__

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        # Fmi2Slave.__init__ sets the instance attribute default_experiment = None, which
        # hides a class attribute from the slave's own code (pythonfmu's to_xml looks at
        # the class first, so the XML is right either way).
        if getattr(type(self), "default_experiment", None) is not None:
            self.default_experiment = type(self).default_experiment
        self._fmi_meta: Dict[str, Dict[str, Any]] = {}
        self._init_error: Optional[str] = None  # set by the "defer" init_error_policy
        self._fmi_phase = INSTANTIATED  # FMI 2.0 co-simulation state, see _require_phase
        self.experiment_start = 0.0  # [s], from fmi2SetupExperiment (before its hook)
        # Real outputs declared with slot=k read output_values[k]; the slave sets them all
        # at once with publish(). One list for the instance's life: the getters hold it.
        self.output_values: list = []
        self._fmi_derived: Optional[tuple] = None  # (number of variables, {key: value})
        # fmi2Instantiate: a newly loaded library (a new extraction of an FMU has its own
        # interpreter state) gets its exit hook.  The instance also exists at build time
        # (pythonfmu instantiates it to write the XML), where no library is loaded.
        install_exit_workaround(new_library=True)
        route_warnings_to_fmi_logger()

    # ---- hooks -----------------------------------------------------------------------

    def on_setup_experiment(self, start_time, stop_time, tolerance) -> None:
        """Called from fmi2SetupExperiment."""

    def on_enter_initialization(self) -> None:
        """Called from fmi2EnterInitializationMode."""

    def on_exit_initialization(self) -> None:
        """Called from fmi2ExitInitializationMode after :meth:`validate_parameters`."""

    @abstractmethod
    def step(self, current_time: float, step_size: float) -> Optional[bool]:
        """Advance one communication step.

        Return None/True for success.  Raise StepDiscard (or one of
        ``discard_exceptions``) or return False to reject it (fmi2Discard); pythonfmu
        then reports lastSuccessfulTime = current_time, so leave the state as it was if
        you can.  Any other exception -> fmi2Fatal.
        """

    def on_terminate(self) -> None:
        """Called from fmi2Terminate."""

    # ---- helpers ---------------------------------------------------------------------

    def check_step(self, ready: bool, current_time: float, step_size: float,
                   t_comm: float) -> None:
        """The checks a step makes before it moves anything: the instance is initialised
        (`ready`), the step size is positive and finite, and the step starts at the last
        communication point t_comm [s]; SlaveError (fmi2Fatal) naming what is wrong."""
        if not ready:
            raise SlaveError("doStep called before the FMU was initialised")
        if not (step_size > 0 and math.isfinite(step_size)):
            raise SlaveError(f"communication step size must be > 0, got {step_size}")
        if abs(current_time - t_comm) > 1e-9 * max(1.0, abs(current_time)):
            raise SlaveError(f"doStep starts at t = {current_time} s but the last "
                             f"communication point is t = {t_comm} s")
