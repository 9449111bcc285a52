"""Reusable FMI 2.0 co-simulation plumbing on top of pythonfmu 0.7.0.

A concrete slave subclasses :class:`FmiSlave`, declares its variables with
:meth:`FmiSlave.parameter` / :meth:`~FmiSlave.input` / :meth:`~FmiSlave.output` /
:meth:`~FmiSlave.declare` (unit, displayUnit, min, max, nominal, description) and
implements hooks instead of pythonfmu's entry points::

    class Toy(FmiSlave):
        default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=1e-3)

        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.k = 10.0
            self.parameter("k", unit="N/m", min=0.0, max=1e6, description="stiffness")
            self.output("x", unit="m", getter=lambda: float(self._y[0]))

        def on_exit_initialization(self): ...       # after the automatic range check
        def step(self, current_time, step_size): ... # raise StepDiscard -> fmi2Discard
        def get_full_state(self): ...               # hidden state, numpy arrays welcome
        def set_full_state(self, state): ...

Why the indirection: pythonfmu 0.7.0's C++ wrapper (NTNU-IHB/PythonFMU,
``PySlaveInstance.cpp`` / ``fmi2.cpp``) has sharp edges that every slave would
otherwise have to work around by hand:

* **Status mapping.** Any Python exception escaping a callback becomes
  ``fmi2Fatal`` (``handle_py_exception`` always throws ``fatal_error``); there is no
  path to ``fmi2Error``.  ``do_step`` returning a falsy value becomes
  ``fmi2Discard`` (and ``fmi2Terminated`` status true); truthy -> ``fmi2OK``.
  Return values of setup/enter/exit initialization are ignored.
* **Lost exception text.** ``handle_py_exception`` flushes the log queue (calling
  the Python C API with the error still set) before ``PyErr_Fetch``, so the host only
  sees "Fatal py exception encountered: [...] unknown error".  We log the real
  message ourselves first; that flush is what delivers it.
* **Double DECREF after a failure.** ``handle_py_exception`` DECREFs the class, the
  instance and the log-queue list without clearing the pointers, and
  ``fmi2FreeInstance`` DECREFs them again.  A host that frees an instance after a
  failed call therefore corrupts Python's heap (observed: SIGSEGV in the free).
  :meth:`FmiSlave._fail` INCREFs the three objects once per escaping exception, so
  the later free is balanced (the instance merely leaks if the host never frees it,
  which is what fmpy does).
* **Exit-time abort.** See :func:`install_exit_workaround`.
* **Log messages are printf formats.** The wrapper passes our text as the *format*
  argument of the variadic fmi2 logger callback, so a literal ``%`` would make the
  host read garbage varargs.  :meth:`FmiSlave.log` escapes it.
* **State.** The default ``_get_fmu_state`` copies registered variables only and
  serialises with JSON (no numpy, no hidden solver state).  We pickle a dict from
  :meth:`FmiSlave.get_full_state` instead.
* **modelDescription.xml** lacks units, min/max, ``InitialUnknowns`` and the state
  capability flags, and its Real start values ("%.16g") do not round-trip;
  :meth:`FmiSlave.to_xml` is the one place that fixes them.

* **No life-cycle checks.** The C++ wrapper forwards every call to Python whatever
  the FMU's state: doStep before initialisation or after fmi2Terminate, or setting a
  fixed parameter after initialisation, would silently run.  :class:`FmiSlave` tracks
  the FMI 2.0 state (instantiated -> initializationMode -> stepComplete -> terminated)
  and rejects calls that the standard forbids in the current state with a logged
  :class:`SlaveError` (-> fmi2Fatal); fmi2Reset gives a fresh Python instance, hence a
  fresh state.
* **fmi2FreeInstance twice is a host bug we cannot catch.**  ``fmi2FreeInstance``
  deletes the C++ component before any Python code runs, so a second call on the same
  pointer is a double ``delete`` in the host (glibc: "free(): double free detected in
  tcache 2", SIGABRT; fmpy's ``FMU2Slave.freeInstance`` does not guard against it).
  ``fmi2FreeInstance(NULL)`` is a no-op, as the standard requires: a host must drop
  (or NULL) its component pointer after freeing; see
  :func:`conefmu.fmi_testing.free_instance`.

Other things to know:

* Messages logged by the slave reach the host only if it instantiated the FMU with
  ``loggingOn=True`` (pythonfmu filters in C++ otherwise).
* libcosim calls std::terminate (the host process dies with SIGABRT) when
  initialization fails; ``init_error_policy = "defer"`` keeps such hosts alive.
* pythonfmu instantiates the slave at build time and re-executes the slave script on
  every fmi2Instantiate (leaking the re-created classes); keep ``__init__`` and module
  level cheap: declare variables there, build heavy models in on_exit_initialization.
* ``Fmi2Slave.__init__`` shadows a ``default_experiment`` class attribute with None;
  :class:`FmiSlave` restores it so slave code can read ``self.default_experiment``.
"""

from __future__ import annotations

import atexit
import ctypes
import functools
import math
import os
import pickle
import sys
import threading
import traceback
from abc import abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, Iterable, Mapping, Optional, Union
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import DefaultExperiment, Fmi2Slave  # noqa: F401  (DefaultExperiment re-exported)
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability
from pythonfmu.variables import Boolean, Integer, Real, ScalarVariable, String

__all__ = [
    "DefaultExperiment",
    "FmiSlave",
    "SlaveError",
    "StepDiscard",
    "UnitDef",
    "UNITS",
    "build_fmu",
    "install_exit_workaround",
    "finalize_pythonfmu_libraries",
    "loaded_pythonfmu_libraries",
]


# --------------------------------------------------------------------------------------
# Units
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class UnitDef:
    """An FMI 2.0 ``<Unit>``: SI base-unit exponents and optional display units.

    ``display`` maps a display-unit name to ``factor`` or ``(factor, offset)`` with the
    FMI convention ``value_display = factor * value + offset``.
    """

    base: Mapping[str, int]
    display: Mapping[str, Union[float, tuple]] = field(default_factory=dict)


# Exponents use the FMI BaseUnit attribute names (kg, m, s, A, K, mol, cd, rad).
UNITS: Dict[str, UnitDef] = {
    "1": UnitDef({}),
    "m": UnitDef({"m": 1}, {"mm": 1e3}),
    "s": UnitDef({"s": 1}, {"ms": 1e3}),
    "kg": UnitDef({"kg": 1}),
    "N": UnitDef({"kg": 1, "m": 1, "s": -2}, {"kN": 1e-3}),
    "Pa": UnitDef({"kg": 1, "m": -1, "s": -2}, {"kPa": 1e-3, "MPa": 1e-6, "bar": 1e-5}),
    "kg/m3": UnitDef({"kg": 1, "m": -3}),
    "rad": UnitDef({"rad": 1}, {"deg": 180.0 / math.pi}),  # 57.29577951308232
    "rad/s": UnitDef({"rad": 1, "s": -1}, {"deg/s": 180.0 / math.pi}),
    "m/s": UnitDef({"m": 1, "s": -1}, {"km/h": 3.6}),
    "m/s2": UnitDef({"m": 1, "s": -2}),
    "1/s": UnitDef({"s": -1}, {"Hz": 1.0}),
    "N/m": UnitDef({"kg": 1, "s": -2}),
    "N.s/m": UnitDef({"kg": 1, "s": -1}),
    "J": UnitDef({"kg": 1, "m": 2, "s": -2}),
}
_BASE_UNIT_ATTRS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


# --------------------------------------------------------------------------------------
# Exceptions understood by the slave guard
# --------------------------------------------------------------------------------------


class SlaveError(Exception):
    """An expected, user-facing failure (bad parameter, inconsistent input...).

    Logged without a traceback; the host sees fmi2Fatal (pythonfmu has no fmi2Error).
    """


class StepDiscard(Exception):
    """Raise from :meth:`FmiSlave.step` to reject the step: the host sees fmi2Discard."""


# --------------------------------------------------------------------------------------
# Exit-time abort workaround
# --------------------------------------------------------------------------------------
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


# --------------------------------------------------------------------------------------
# The slave base class
# --------------------------------------------------------------------------------------

_STATE_MAGIC = b"CONEFMU-STATE-1\n"

# FMI 2.0 co-simulation states tracked by FmiSlave (fig. 4.2 of the standard, without the
# error/fatal states: after fmi2Fatal the standard allows no call but fmi2FreeInstance).
INSTANTIATED = "instantiated"
INITIALIZATION_MODE = "initializationMode"
STEP_COMPLETE = "stepComplete"
TERMINATED = "terminated"
_PHASES = (INSTANTIATED, INITIALIZATION_MODE, STEP_COMPLETE, TERMINATED)

# pythonfmu entry points called by the C++ wrapper.  They are implemented (and guarded)
# here once; subclasses implement the hooks instead.
_ENTRY_POINTS = frozenset(
    {
        "setup_experiment",
        "enter_initialization_mode",
        "exit_initialization_mode",
        "do_step",
        "terminate",
        "get_integer",
        "get_real",
        "get_boolean",
        "get_string",
        "set_integer",
        "set_real",
        "set_boolean",
        "set_string",
        "_get_fmu_state",
        "_set_fmu_state",
        "_fmu_state_to_bytes",
        "_fmu_state_from_bytes",
        "_get_log_queue",
    }
)

_PY_TYPES = {float: Real, int: Integer, bool: Boolean, str: String}

_Enumish = Union[str, Fmi2Causality, Fmi2Variability, Fmi2Initial, None]


def _enum(enum_cls, value):
    if value is None or isinstance(value, enum_cls):
        return value
    return enum_cls[value]


_py_incref = ctypes.pythonapi.Py_IncRef
_py_incref.argtypes, _py_incref.restype = [ctypes.py_object], None


def _xml_float(x: float) -> str:
    return repr(float(x))  # shortest string that round-trips


class FmiSlave(Fmi2Slave):
    """pythonfmu slave with units/ranges in the XML, safe error mapping and full state.

    Class attributes a subclass may set:

    ``default_experiment``   pythonfmu ``DefaultExperiment(start_time, stop_time, step_size)``
    ``extra_units``          ``{name: UnitDef}`` added to :data:`UNITS`
    ``discard_exceptions``   exception types from :meth:`step` mapped to fmi2Discard
    ``check_finite_outputs`` treat non-finite Real outputs after a step as a discard
    ``init_error_policy``    "fatal" (default): a failed initialization returns fmi2Fatal.
                             "defer": log it, return fmi2OK, and discard every step --
                             for masters that cannot survive a failed initialization
                             (libcosim calls std::terminate, killing the host process).

    Hooks: :meth:`on_setup_experiment`, :meth:`on_enter_initialization`,
    :meth:`validate_parameters`, :meth:`on_exit_initialization`, :meth:`step`,
    :meth:`on_terminate`, :meth:`get_full_state`, :meth:`set_full_state`.
    """

    extra_units: Mapping[str, UnitDef] = {}
    discard_exceptions: tuple = (StepDiscard, ArithmeticError)
    check_finite_outputs: bool = True
    init_error_policy: str = "fatal"

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        # Overriding an entry point would silently bypass the error guard.
        clash = sorted(_ENTRY_POINTS.intersection(vars(cls)))
        if clash:
            raise TypeError(
                f"{cls.__name__} overrides pythonfmu entry point(s) {clash}; "
                "implement the FmiSlave hooks (step, on_exit_initialization, ...) instead"
            )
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
        self._failures = 0
        self._init_error: Optional[str] = None  # set by the "defer" init_error_policy
        self._fmi_phase = INSTANTIATED  # FMI 2.0 co-simulation state, see _require_phase
        # The instance also exists at build time (pythonfmu instantiates it to write the
        # XML); registering the hook there is harmless.
        install_exit_workaround()

    # ---- variable declaration --------------------------------------------------------

    def declare(
        self,
        name: str,
        causality: _Enumish,
        *,
        vtype: type = float,
        variability: _Enumish = None,
        initial: _Enumish = None,
        unit: Optional[str] = None,
        display_unit: Optional[str] = None,
        min: Optional[float] = None,  # noqa: A002  (FMI attribute names)
        max: Optional[float] = None,  # noqa: A002
        nominal: Optional[float] = None,
        description: Optional[str] = None,
        getter: Optional[Callable[[], Any]] = None,
        setter: Optional[Callable[[Any], None]] = None,
    ) -> ScalarVariable:
        """Register a variable and remember its XML metadata.

        ``vtype`` is float/int/bool/str (-> Real/Integer/Boolean/String).  Without a
        getter the value is the attribute ``self.<name>``, which must exist now because
        pythonfmu reads start values from it when writing the XML.
        """
        var_cls = _PY_TYPES[vtype]
        if unit is not None or display_unit is not None or nominal is not None:
            if var_cls is not Real:
                raise ValueError(f"{name}: unit/displayUnit/nominal are for Real variables only")
        if (min is not None or max is not None) and var_cls not in (Real, Integer):
            raise ValueError(f"{name}: min/max are for Real and Integer variables only")
        units = self._units()
        if unit is not None and unit not in units:
            raise ValueError(f"{name}: unit {unit!r} is not defined (add it to extra_units)")
        if display_unit is not None:
            if unit is None or display_unit not in units[unit].display:
                raise ValueError(f"{name}: displayUnit {display_unit!r} not defined for {unit!r}")
        for label, bound in (("min", min), ("max", max), ("nominal", nominal)):
            if bound is not None and not math.isfinite(bound):
                raise ValueError(f"{name}: {label} must be finite")
        if min is not None and max is not None and min > max:
            raise ValueError(f"{name}: min > max")

        var = var_cls(
            name,
            causality=_enum(Fmi2Causality, causality),
            variability=_enum(Fmi2Variability, variability),
            initial=_enum(Fmi2Initial, initial),
            description=description,
            getter=getter,
            setter=setter,
        )
        self.register_variable(var)
        self._fmi_meta[name] = {
            "unit": unit,
            "displayUnit": display_unit,
            "min": min,
            "max": max,
            "nominal": nominal,
        }
        return var

    def parameter(self, name: str, *, tunable: bool = False, **kw) -> ScalarVariable:
        """A parameter (variability fixed unless ``tunable``); range-checked at init."""
        return self.declare(name, "parameter", variability="tunable" if tunable else "fixed", **kw)

    def input(self, name: str, **kw) -> ScalarVariable:
        """An input (continuous for Real, discrete otherwise); range-checked at init."""
        vtype = kw.get("vtype", float)
        kw.setdefault("variability", "continuous" if vtype is float else "discrete")
        return self.declare(name, "input", **kw)

    def output(self, name: str, **kw) -> ScalarVariable:
        """An output (continuous for Real, discrete otherwise; initial calculated)."""
        vtype = kw.get("vtype", float)
        kw.setdefault("variability", "continuous" if vtype is float else "discrete")
        return self.declare(name, "output", **kw)

    def calculated_parameter(self, name: str, **kw) -> ScalarVariable:
        """A calculatedParameter (variability fixed): computed during initialization."""
        kw.setdefault("variability", "fixed")
        return self.declare(name, "calculatedParameter", **kw)

    # ---- hooks -----------------------------------------------------------------------

    def on_setup_experiment(self, start_time, stop_time, tolerance) -> None:
        """Called from fmi2SetupExperiment."""

    def on_enter_initialization(self) -> None:
        """Called from fmi2EnterInitializationMode."""

    def validate_parameters(self) -> None:
        """Reject out-of-range parameters/inputs; raise SlaveError naming the variable.

        Default: finiteness and the declared min/max of every parameter and input.
        Override and call super() to add cross-checks.
        """
        for var in self.vars.values():
            if var.causality not in (Fmi2Causality.parameter, Fmi2Causality.input):
                continue
            meta = self._fmi_meta.get(var.name)
            if meta is None or not isinstance(var, (Real, Integer)):
                continue
            value = var.getter()
            unit = f" {meta['unit']}" if meta["unit"] not in (None, "1") else ""
            if isinstance(var, Real) and not math.isfinite(value):
                raise SlaveError(f"{var.causality.name} '{var.name}' = {value!r} is not finite")
            lo, hi = meta["min"], meta["max"]
            if (lo is not None and value < lo) or (hi is not None and value > hi):
                rng = f"[{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}]"
                what = f" ({var.description})" if var.description else ""
                raise SlaveError(
                    f"{var.causality.name} '{var.name}'{what} = {value!r}{unit} "
                    f"is outside its range {rng}{unit}"
                )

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

    def get_full_state(self) -> Dict[str, Any]:
        """Everything needed to resume from here; must be picklable.

        Default: the values of all registered variables.  Subclasses with hidden state
        extend the dict (``state = super().get_full_state(); state["y"] = self._y``).
        No copying needed: the dict is pickled immediately.
        """
        return {"variables": {v.name: v.getter() for v in self.vars.values()}}

    def set_full_state(self, state: Dict[str, Any]) -> None:
        """Inverse of :meth:`get_full_state` (variables without setter are skipped)."""
        by_name = {v.name: v for v in self.vars.values()}
        for name, value in state.get("variables", {}).items():
            var = by_name.get(name)
            if var is not None and var.setter is not None:
                var.setter(value)

    # ---- logging ---------------------------------------------------------------------

    def log(
        self,
        msg: str,
        status: Fmi2Status = Fmi2Status.ok,
        category: Optional[str] = None,
        debug=None,
    ):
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
        self._failures += 1

    def _guard(self, phase: str, fn: Callable, *args):
        try:
            return fn(*args)
        except BaseException as exc:
            self._fail(phase, exc)
            raise

    def _units(self) -> Dict[str, UnitDef]:
        return {**UNITS, **self.extra_units}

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
            if (
                causality not in (Fmi2Causality.parameter, Fmi2Causality.input)
                or variability is Fmi2Variability.constant
                or var.setter is None
            ):
                raise SlaveError(f"{call}: {what} cannot be set (not a parameter or input)")
            if phase == TERMINATED:
                raise SlaveError(f"{call}: {what} cannot be set after fmi2Terminate")
            fixed = variability in (None, Fmi2Variability.fixed)
            if phase == STEP_COMPLETE and causality is Fmi2Causality.parameter and fixed:
                raise SlaveError(
                    f"{call}: {what} has variability fixed and cannot be set after "
                    "initialisation (FMI 2.0: only before fmi2ExitInitializationMode); "
                    "use fmi2Reset to start over with new parameters"
                )

    # ---- pythonfmu entry points (do not override) ------------------------------------

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        def setup():
            self._require_phase("fmi2SetupExperiment", INSTANTIATED)
            self.on_setup_experiment(start_time, stop_time, tolerance)

        self._guard("setup_experiment", setup)

    def enter_initialization_mode(self):
        def enter():
            self._require_phase("fmi2EnterInitializationMode", INSTANTIATED)
            self.on_enter_initialization()
            self._fmi_phase = INITIALIZATION_MODE

        self._guard("enter_initialization_mode", enter)

    def exit_initialization_mode(self):
        self._guard(
            "exit_initialization_mode",
            self._require_phase,
            "fmi2ExitInitializationMode",
            INITIALIZATION_MODE,
        )
        try:
            self.validate_parameters()
            self.on_exit_initialization()
        except BaseException as exc:
            if self.init_error_policy != "defer" or not isinstance(exc, Exception):
                self._fail("exit_initialization_mode", exc)
                raise
            self._init_error = f"initialization failed: {exc}"
            self.log(
                f"exit_initialization_mode failed (deferred to do_step): {exc}", Fmi2Status.error
            )
        self._fmi_phase = STEP_COMPLETE

    def do_step(self, current_time: float, step_size: float) -> bool:
        # pythonfmu maps the return value: truthy -> fmi2OK, falsy -> fmi2Discard.
        if self._fmi_phase != STEP_COMPLETE:
            self._guard(
                f"do_step(t={current_time!r}, dt={step_size!r})",
                self._require_phase,
                "fmi2DoStep",
                STEP_COMPLETE,
            )
        if self._init_error is not None:
            self.log(f"do_step discarded: {self._init_error}", Fmi2Status.discard)
            return False
        try:
            ok = self.step(current_time, step_size)
            if ok is not None and not ok:
                raise StepDiscard("step() returned False")
            if self.check_finite_outputs:
                self._check_outputs_finite()
            return True
        except (StepDiscard, *self.discard_exceptions) as exc:
            self.log(
                f"do_step(t={current_time!r}, dt={step_size!r}) discarded: "
                f"{type(exc).__name__}: {exc}",
                Fmi2Status.discard,
            )
            return False
        except BaseException as exc:
            self._fail(f"do_step(t={current_time!r}, dt={step_size!r})", exc)
            raise

    def _check_outputs_finite(self):
        for var in self.vars.values():
            if var.causality is Fmi2Causality.output and isinstance(var, Real):
                value = var.getter()
                if not math.isfinite(value):
                    raise StepDiscard(f"output '{var.name}' is {value!r}")

    def terminate(self):
        self._guard("terminate", self.on_terminate)
        self._fmi_phase = TERMINATED

    def get_real(self, vrs):
        return self._guard("get_real", super().get_real, vrs)

    def get_integer(self, vrs):
        return self._guard("get_integer", super().get_integer, vrs)

    def get_boolean(self, vrs):
        return self._guard("get_boolean", super().get_boolean, vrs)

    def get_string(self, vrs):
        return self._guard("get_string", super().get_string, vrs)

    def set_real(self, vrs, values):
        def set_values():
            self._check_settable("fmi2SetReal", vrs)
            return super(FmiSlave, self).set_real(vrs, values)

        return self._guard("set_real", set_values)

    def set_integer(self, vrs, values):
        def set_values():
            self._check_settable("fmi2SetInteger", vrs)
            return super(FmiSlave, self).set_integer(vrs, values)

        return self._guard("set_integer", set_values)

    def set_boolean(self, vrs, values):
        def set_values():
            self._check_settable("fmi2SetBoolean", vrs)
            return super(FmiSlave, self).set_boolean(vrs, values)

        return self._guard("set_boolean", set_values)

    def set_string(self, vrs, values):
        def set_values():
            self._check_settable("fmi2SetString", vrs)
            return super(FmiSlave, self).set_string(vrs, values)

        return self._guard("set_string", set_values)

    # The FMU state handed to the C++ side is an immutable bytes snapshot: pickling at
    # get time is the deep copy we need anyway (numpy arrays keep changing in place), and
    # it makes (de)serialization trivial.  The two static methods are called on the
    # class, where no instance is available to guard, so they never raise: invalid data
    # is rejected by _set_fmu_state, which can report it.

    def _get_fmu_state(self):
        def snapshot():
            payload = {
                "class": type(self).__qualname__,
                "phase": self._fmi_phase,
                "state": self.get_full_state(),
            }
            return _STATE_MAGIC + pickle.dumps(payload, protocol=pickle.HIGHEST_PROTOCOL)

        return self._guard("get_fmu_state", snapshot)

    def _set_fmu_state(self, state):
        def restore():
            if not isinstance(state, bytes) or not state.startswith(_STATE_MAGIC):
                raise SlaveError("not an FMU state of this FMU (bad or truncated data)")
            payload = pickle.loads(state[len(_STATE_MAGIC) :])
            if payload.get("class") != type(self).__qualname__:
                owner, mine = payload.get("class"), type(self).__qualname__
                raise SlaveError(f"FMU state belongs to {owner!r}, not {mine!r}")
            self.set_full_state(payload["state"])
            # The FMU state includes the FMI state it was taken in (e.g. stepComplete
            # restored after fmi2Terminate allows doStep again).
            if payload.get("phase") in _PHASES:
                self._fmi_phase = payload["phase"]

        self._guard("set_fmu_state", restore)

    @staticmethod
    def _fmu_state_to_bytes(state) -> bytes:
        return state if isinstance(state, bytes) else b""

    @staticmethod
    def _fmu_state_from_bytes(data) -> bytes:
        try:
            return bytes(data)
        except Exception:
            return b""

    # ---- modelDescription.xml (the single place where pythonfmu's XML is extended) --

    def to_xml(self, model_options: Optional[Dict[str, str]] = None) -> Element:
        # State support is implemented above, so advertise it unless the builder is told
        # otherwise (build_FMU applies its **options after this returns).
        options = {"canGetAndSetFMUstate": True, "canSerializeFMUstate": True}
        options.update(model_options or {})
        root = super().to_xml(options)
        units = self._units()

        # unit/displayUnit/min/max/nominal on the type element (<Real>, <Integer>)
        used_units = []
        for sv, var in zip(root.find("ModelVariables"), self.vars.values(), strict=True):
            type_elem = sv[0]
            # pythonfmu writes Real start values with "%.16g", which does not round-trip
            # every double (radians(10) -> 0.1745329251994329): masters applying the XML
            # start values would then not get the slave's defaults.
            if type_elem.tag == "Real" and type_elem.get("start") is not None:
                type_elem.set("start", _xml_float(var.start))
            meta = self._fmi_meta.get(sv.get("name"))
            if not meta:
                continue
            for key in ("unit", "displayUnit"):
                if meta[key] is not None:
                    type_elem.set(key, meta[key])
            for key in ("min", "max", "nominal"):
                if meta[key] is not None:
                    value = meta[key]
                    type_elem.set(
                        key, _xml_float(value) if type_elem.tag == "Real" else str(int(value))
                    )
            if meta["unit"] is not None and meta["unit"] not in used_units:
                used_units.append(meta["unit"])

        # <UnitDefinitions> must directly follow <CoSimulation> (schema order).
        if used_units:
            unit_defs = Element("UnitDefinitions")
            for name in used_units:
                udef = units[name]
                unit_elem = SubElement(unit_defs, "Unit", name=name)
                SubElement(
                    unit_elem,
                    "BaseUnit",
                    {k: str(udef.base[k]) for k in _BASE_UNIT_ATTRS if udef.base.get(k)},
                )
                for dname, spec in udef.display.items():
                    factor, offset = spec if isinstance(spec, tuple) else (spec, 0.0)
                    attrs = {"name": dname, "factor": _xml_float(factor)}
                    if offset:
                        attrs["offset"] = _xml_float(offset)
                    SubElement(unit_elem, "DisplayUnit", attrs)
            position = list(root).index(root.find("CoSimulation")) + 1
            root.insert(position, unit_defs)

        # <InitialUnknowns> (FMI 2.0 sec. 2.2.8): outputs with initial approx/calculated
        # and all calculatedParameters, ascending index, after <Outputs>.  No
        # "dependencies" attribute = depends on all knowns, which is always correct.
        structure = root.find("ModelStructure")
        initial_unknowns = [
            index
            for index, var in enumerate(self.vars.values(), start=1)
            if var.causality is Fmi2Causality.calculatedParameter
            or (
                var.causality is Fmi2Causality.output
                and _effective_initial(var) is not Fmi2Initial.exact
            )
        ]
        if initial_unknowns:
            node = SubElement(structure, "InitialUnknowns")
            for index in initial_unknowns:
                SubElement(node, "Unknown", index=str(index))
        return root


def _effective_initial(var: ScalarVariable) -> Fmi2Initial:
    # FMI 2.0 default of `initial` for outputs: exact if constant, else calculated.
    if var.initial is not None:
        return var.initial
    return (
        Fmi2Initial.exact if var.variability is Fmi2Variability.constant else Fmi2Initial.calculated
    )


# --------------------------------------------------------------------------------------
# Building
# --------------------------------------------------------------------------------------


_RESOURCES_FIRST = """\
import os as _conefmu_os, sys as _conefmu_sys
_conefmu_res = _conefmu_os.path.dirname(_conefmu_os.path.abspath(__file__))
if _conefmu_sys.path[:1] != [_conefmu_res]:
    _conefmu_sys.path.insert(0, _conefmu_res)
"""


def build_fmu(
    script: Union[str, Path],
    dest: Union[str, Path],
    packages: Iterable[Union[str, Path]] = (),
    files: Iterable[Union[str, Path]] = (),
    **options,
) -> Path:
    """Build an FMU with pythonfmu, shipping whole Python packages as resources.

    ``packages`` are directories copied (without ``__pycache__``) next to the slave
    script inside ``resources/``, which pythonfmu puts first on ``sys.path``; so the
    FMU runs in a Python that has only numpy/scipy installed.  ``options`` are
    pythonfmu's (e.g. ``canGetAndSetFMUstate=False``).  Returns the FMU path.
    """
    import shutil
    import tempfile

    from pythonfmu.builder import FmuBuilder

    with tempfile.TemporaryDirectory(prefix="conefmu_stage_") as stage:
        project_files = [Path(f) for f in files]
        for pkg in packages:
            pkg = Path(pkg)
            target = Path(stage) / pkg.name
            # pythonfmu special-cases a project dir equal to the script's parent, and
            # would copy __pycache__ and stale .pyc; stage a clean copy instead.
            shutil.copytree(pkg, target, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
            project_files.append(target)
        # pythonfmu puts resources/ on sys.path after site-packages, so a host with another
        # copy of these packages installed would run that copy: the staged script first moves
        # its own folder (resources/) to the front.
        staged = Path(stage) / Path(script).name
        staged.write_text(_RESOURCES_FIRST + Path(script).read_text())
        return Path(FmuBuilder.build_FMU(staged, dest=dest, project_files=project_files,
                                         **options))
