"""The guard around pythonfmu's entry points: status mapping, the FMI 2.0 life cycle, logging.

Every pythonfmu entry point is implemented here once; a slave implements the hooks of
FmiSlave instead (see the package docstring for the traps this works around).
"""

from __future__ import annotations

import ctypes
import functools
import math
import traceback
from typing import Callable, Optional

from pythonfmu.enums import Fmi2Causality, Fmi2Status, Fmi2Variability
from pythonfmu.variables import Boolean, Integer, Real, String

from . import exit_hook
from . import state as _state
from .hosts import host_ends_process_on_init_error
from .threads import keep_thread_state as _keep_thread_state
from .warn import calling as _calling

__all__ = ["SlaveError", "StepDiscard", "GuardMixin", "ENTRY_POINTS", "INSTANTIATED",
           "INITIALIZATION_MODE", "STEP_COMPLETE", "TERMINATED"]


class SlaveError(Exception):
    """An expected, user-facing failure (bad parameter, inconsistent input...).

    Logged without a traceback; the host sees fmi2Fatal (pythonfmu has no fmi2Error).
    """


class StepDiscard(Exception):
    """Raise from :meth:`FmiSlave.step` to reject the step: the host sees fmi2Discard."""


# FMI 2.0 co-simulation states tracked by FmiSlave (fig. 4.2 of the standard, without the
# error/fatal states: after fmi2Fatal the standard allows no call but fmi2FreeInstance).
INSTANTIATED = "instantiated"
INITIALIZATION_MODE = "initializationMode"
STEP_COMPLETE = "stepComplete"
TERMINATED = "terminated"
_PHASES = (INSTANTIATED, INITIALIZATION_MODE, STEP_COMPLETE, TERMINATED)

# pythonfmu entry points called by the C++ wrapper.  They are implemented (and guarded)
# here once; subclasses implement the hooks instead.
ENTRY_POINTS = frozenset((
    "setup_experiment", "enter_initialization_mode", "exit_initialization_mode", "do_step",
    "terminate", "get_integer", "get_real", "get_boolean", "get_string", "set_integer",
    "set_real", "set_boolean", "set_string", "_get_fmu_state", "_set_fmu_state",
    "_fmu_state_to_bytes", "_fmu_state_from_bytes", "_get_log_queue"))

_py_incref = ctypes.pythonapi.Py_IncRef
_py_incref.argtypes, _py_incref.restype = [ctypes.py_object], None


class GuardMixin:
    """pythonfmu's entry points, each run under `_guard` and the FMI 2.0 state machine."""

    def log(self, msg: str, status: Fmi2Status = Fmi2Status.ok,
            category: Optional[str] = None, debug=None):
        """pythonfmu's log with ``%`` escaped (the text is used as a printf format)."""
        super().log(str(msg).replace("%", "%%"), status, category)

    # ---- the guard -------------------------------------------------------------------

    def _fail(self, phase: str, exc: BaseException) -> None:
        """Log an exception that is about to escape to the C++ wrapper (-> fmi2Fatal)."""
        if isinstance(exc, SlaveError):
            text = f"{phase} failed: {exc}"
        else:
            tb = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
            text = f"{phase} failed: {type(exc).__name__}: {exc}\n{tb.rstrip()}"
        try:
            self.log(text, Fmi2Status.error)
        except Exception:
            pass
        # Pre-pay the extra DECREF of class, instance and log queue done by
        # handle_py_exception (see module docstring); fmi2FreeInstance does the last one.
        for obj in (type(self), self, self.log_queue):
            _py_incref(obj)

    def _guard(self, phase: str, fn: Callable, *args):
        outer = getattr(_calling, "slave", None)  # a guarded call from inside an FMI call
        _calling.slave = self  # warnings raised meanwhile go to this slave's log (warn.py)
        try:
            return fn(*args)
        except BaseException as exc:
            self._fail(phase, exc)
            raise
        finally:
            _calling.slave = outer
            exit_hook.refresh_exit_hook()               # if this call imported modules

    # ---- the FMI 2.0 state machine (pythonfmu's C++ side has none) --------------------

    def _require_phase(self, call: str, *allowed: str) -> None:
        """Raise SlaveError unless the instance is in one of the ``allowed`` states."""
        phase = self._fmi_phase
        if phase in allowed:
            return
        if phase == TERMINATED:
            hint = "only fmi2FreeInstance, fmi2Reset and getters are allowed after fmi2Terminate"
        elif phase == INSTANTIATED and STEP_COMPLETE in allowed:
            hint = "initialise it first: fmi2EnterInitializationMode, fmi2ExitInitializationMode"
        elif phase == INITIALIZATION_MODE and STEP_COMPLETE in allowed:
            hint = "initialisation is not complete (fmi2ExitInitializationMode missing or failed)"
        else:
            hint = f"allowed in state {' or '.join(allowed)}"
        raise SlaveError(f"{call} called in state {phase}: {hint}")

    def _check_settable(self, call: str, vrs) -> None:
        """FMI 2.0 sec. 4.2.4: which variables may be set in which state."""
        phase = self._fmi_phase
        for vr in vrs:
            var = self.vars.get(vr)
            if var is None:
                raise SlaveError(f"{call}: no variable has value reference {vr}")
            causality, variability = var.causality, var.variability
            what = f"{causality.name} '{var.name}'"
            if causality not in (Fmi2Causality.parameter, Fmi2Causality.input) \
                    or variability is Fmi2Variability.constant or var.setter is None:
                raise SlaveError(f"{call}: {what} cannot be set (not a parameter or input)")
            if phase == TERMINATED:
                raise SlaveError(f"{call}: {what} cannot be set after fmi2Terminate")
            fixed = variability in (None, Fmi2Variability.fixed)
            if phase == STEP_COMPLETE and causality is Fmi2Causality.parameter and fixed:
                raise SlaveError(f"{call}: {what} has variability fixed and cannot be set after "
                                 "initialisation (FMI 2.0: only before "
                                 "fmi2ExitInitializationMode); use fmi2Reset to start over "
                                 "with new parameters")

    # ---- pythonfmu entry points (do not override) ------------------------------------

    # Every entry point first keeps the calling thread's Python thread state (threads.py).

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        _keep_thread_state()

        def setup():
            self._require_phase("fmi2SetupExperiment", INSTANTIATED)
            self.experiment_start = float(start_time or 0.0)
            self.on_setup_experiment(start_time, stop_time, tolerance)

        self._guard("setup_experiment", setup)

    def enter_initialization_mode(self):
        _keep_thread_state()

        def enter():
            self._require_phase("fmi2EnterInitializationMode", INSTANTIATED)
            self.on_enter_initialization()
            self._fmi_phase = INITIALIZATION_MODE

        self._guard("enter_initialization_mode", enter)

    def exit_initialization_mode(self):
        _keep_thread_state()
        self._guard("exit_initialization_mode", self._require_phase,
                    "fmi2ExitInitializationMode", INITIALIZATION_MODE)
        outer = getattr(_calling, "slave", None)
        _calling.slave = self
        try:
            self.validate_parameters()
            self.on_exit_initialization()
        except BaseException as exc:
            policy = self.init_error_policy
            if policy == "auto":
                policy = "defer" if host_ends_process_on_init_error() else "fatal"
            if policy != "defer" or not isinstance(exc, Exception):
                self._fail("exit_initialization_mode", exc)
                raise
            self._init_error = f"initialization failed: {exc}"
            self.log(f"exit_initialization_mode failed (deferred to do_step: this host would "
                     f"end the process): {exc}", Fmi2Status.error)
        finally:
            _calling.slave = outer
            exit_hook.refresh_exit_hook()  # the table build imports scipy.optimize/integrate
        self._fmi_phase = STEP_COMPLETE

    def do_step(self, current_time: float, step_size: float) -> bool:
        # pythonfmu maps the return value: truthy -> fmi2OK, falsy -> fmi2Discard.
        _keep_thread_state()
        if self._fmi_phase != STEP_COMPLETE:
            self._guard(f"do_step(t={current_time!r}, dt={step_size!r})", self._require_phase,
                        "fmi2DoStep", STEP_COMPLETE)
        if self._init_error is not None:
            # Status error, not discard: libcosim shows discard messages at debug level only.
            self.log(f"do_step(t={current_time!r}, dt={step_size!r}) discarded: "
                     f"{self._init_error}", Fmi2Status.error)
            return False
        outer = getattr(_calling, "slave", None)
        _calling.slave = self
        try:
            ok = self.step(current_time, step_size)
            if ok is not None and not ok:
                raise StepDiscard("step() returned False")
            if self.check_finite_outputs:
                self._check_outputs_finite()
            return True
        except (StepDiscard, *self.discard_exceptions) as exc:
            # Status warning (libcosim prints discard-status messages at debug level only,
            # warnings at its default level); the category still says what it is.
            self.log(f"do_step(t={current_time!r}, dt={step_size!r}) discarded: "
                     f"{type(exc).__name__}: {exc}", Fmi2Status.warning, "logStatusDiscard")
            return False
        except BaseException as exc:
            self._fail(f"do_step(t={current_time!r}, dt={step_size!r})", exc)
            raise
        finally:
            _calling.slave = outer
            exit_hook.refresh_exit_hook()

    def _check_outputs_finite(self):
        for var in self.vars.values():
            if var.causality is Fmi2Causality.output and isinstance(var, Real):
                value = var.getter()
                if not math.isfinite(value):
                    raise StepDiscard(f"output '{var.name}' is {value!r}")

    def terminate(self):
        _keep_thread_state()
        self._guard("terminate", self.on_terminate)
        self._fmi_phase = TERMINATED

    # The getters: one lookup and one call per value reference, from a table built once
    # ({vr: getter} per type; slot outputs read output_values through a C-level partial).
    # pythonfmu's own loop does a dict lookup, an isinstance and a Python lambda per
    # variable: 19 us for ConeFMU's 58 Reals, which libcosim's last-value observer reads
    # after every step; this costs ~6 us.  Anything unusual (an unknown or negative value
    # reference, one of another type, a getter that raises) goes through pythonfmu's loop
    # again, which gives its exact error and the guard's log.

    def _derived(self, key, build: Callable, *args):
        """build(*args), kept until more variables are registered (all are, by the constructor):
        what is made from the variables for every call (getter tables, the fingerprint of
        a saved state, the variables by name)."""
        cache = self._fmi_derived
        if cache is None or cache[0] != len(self.vars):
            cache = self._fmi_derived = (len(self.vars), {})
        value = cache[1].get(key)
        if value is None:
            value = cache[1][key] = build(*args)
        return value

    def _fast_getters(self, var_cls) -> dict:
        return self._derived(var_cls, self._getter_table, var_cls)     # every getReal: no lambda

    def _getter_table(self, var_cls) -> dict:
        convert = {Real: float, Integer: int, Boolean: bool, String: str}[var_cls]
        table = {}
        for vr, var in self.vars.items():
            if type(var) is not var_cls:
                continue
            getter = var.getter
            if var_cls is Real and isinstance(getter, functools.partial) and \
                    getattr(getter.func, "__self__", None) is self.output_values:
                table[vr] = getter                       # a slot: already a float
            else:
                table[vr] = lambda g=getter, c=convert: c(g())
        return table

    def _get(self, phase: str, var_cls, slow, vrs):
        _keep_thread_state()
        try:
            getters = self._fast_getters(var_cls)
            return [getters[vr]() for vr in vrs]
        except Exception:
            return self._guard(phase, slow, vrs)

    def get_real(self, vrs):
        return self._get("get_real", Real, super().get_real, vrs)

    def get_integer(self, vrs):
        return self._get("get_integer", Integer, super().get_integer, vrs)

    def get_boolean(self, vrs):
        return self._get("get_boolean", Boolean, super().get_boolean, vrs)

    def get_string(self, vrs):
        return self._get("get_string", String, super().get_string, vrs)

    def _set(self, phase: str, fmi_name: str, setter, vrs, values):
        _keep_thread_state()

        def set_values():
            self._check_settable(fmi_name, vrs)
            return setter(vrs, values)

        return self._guard(phase, set_values)

    def set_real(self, vrs, values):
        return self._set("set_real", "fmi2SetReal", super().set_real, vrs, values)

    def set_integer(self, vrs, values):
        return self._set("set_integer", "fmi2SetInteger", super().set_integer, vrs, values)

    def set_boolean(self, vrs, values):
        return self._set("set_boolean", "fmi2SetBoolean", super().set_boolean, vrs, values)

    def set_string(self, vrs, values):
        return self._set("set_string", "fmi2SetString", super().set_string, vrs, values)

    # The FMU state handed to the C++ side is a state.SavedState: the meta and a private
    # copy of get_full_state's plain data (the copy is needed anyway: numpy arrays keep
    # changing in place), written to bytes (CONEFMU-STATE-2, data only) only when the host
    # serialises it. A restore of a SavedState copies the data again and checks it as one
    # from bytes (meta, then set_full_state): the same path without the encoding, which
    # was more than half of a save-and-restore through fmpy (an iterating master does one
    # every step). The two static methods are called on the class, where no instance is
    # available to guard, so they never raise: every check is done by _set_fmu_state,
    # which can report it. The host sees fmi2Fatal for a state it refuses (pythonfmu maps
    # every Python exception to fmi2Fatal; there is no path to fmi2Error), with the reason
    # in the log.

    def _state_meta(self) -> dict:
        """Who wrote a state: class, FMI phase and a fingerprint of the variables (names,
        types, causalities in value-reference order), which tells builds apart whose class
        names agree (ConeFMU with N_max = 8 and 20)."""
        return {"class": type(self).__qualname__, "phase": self._fmi_phase,
                "variables": self._derived("fingerprint", self._variables_fingerprint)}

    def _variables_fingerprint(self) -> str:
        import hashlib

        text = "\n".join(f"{vr} {var.name} {type(var).__name__} {var.causality.name}"
                         for vr, var in self.vars.items())
        return hashlib.sha256(text.encode()).hexdigest()[:32]

    def _get_fmu_state(self):
        _keep_thread_state()

        def snapshot():
            try:
                return _state.SavedState(self._state_meta(), self.get_full_state())
            except TypeError as exc:
                raise SlaveError(f"the state of this slave cannot be saved: {exc}") from None

        return self._guard("get_fmu_state", snapshot)

    def _set_fmu_state(self, state):
        _keep_thread_state()

        def restore():
            if isinstance(state, _state.SavedState):
                meta, tree = state.meta, _state.copy_tree(state.tree)
            else:
                try:
                    meta, tree = _state.loads(state)
                except _state.StateError as exc:
                    raise SlaveError(f"not an FMU state of this FMU: {exc}") from None
            mine = self._state_meta()
            if meta.get("class") != mine["class"]:
                owner = meta.get("class")
                raise SlaveError(f"FMU state belongs to {owner!r}, not {mine['class']!r}")
            if meta.get("variables") != mine["variables"]:
                raise SlaveError("FMU state belongs to another build of this FMU (its variables "
                                 "differ)")
            phase = meta.get("phase")
            if phase not in _PHASES:
                raise SlaveError(f"FMU state: unknown FMI state {phase!r}")
            try:
                self.set_full_state(tree)
            except (TypeError, ValueError, KeyError, IndexError, ArithmeticError) as exc:
                raise SlaveError(f"FMU state refused: {exc}") from None
            # The FMU state includes the FMI state it was taken in (e.g. stepComplete
            # restored after fmi2Terminate allows doStep again).
            self._fmi_phase = phase

        self._guard("set_fmu_state", restore)

    @staticmethod
    def _fmu_state_to_bytes(state) -> bytes:
        if isinstance(state, _state.SavedState):
            try:
                return state.to_bytes()
            except Exception:        # checked when it was saved: only out of memory is left
                return b""
        return state if isinstance(state, bytes) else b""

    @staticmethod
    def _fmu_state_from_bytes(data) -> bytes:
        try:
            return bytes(data)
        except Exception:
            return b""
