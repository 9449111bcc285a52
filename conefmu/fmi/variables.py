"""Declaring FMU variables with their FMI metadata (unit, displayUnit, min, max, nominal,
description), checking parameters against their ranges, and the default full state."""

from __future__ import annotations

import functools
import math
import numbers
from typing import Any, Callable, Dict, Optional, Union

from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Variability
from pythonfmu.variables import Boolean, Integer, Real, ScalarVariable, String

from .guard import SlaveError

__all__ = ["VariablesMixin"]

_PY_TYPES = {float: Real, int: Integer, bool: Boolean, str: String}

_Enumish = Union[str, Fmi2Causality, Fmi2Variability, Fmi2Initial, None]


def _enum(enum_cls, value):
    if value is None or isinstance(value, enum_cls):
        return value
    return enum_cls[value]


class VariablesMixin:
    """declare / parameter / input / output, the range check and the default full state."""

    def declare(self, name: str, causality: _Enumish, *, vtype: type = float,
                variability: _Enumish = None, initial: _Enumish = None,
                unit: Optional[str] = None, display_unit: Optional[str] = None,
                min: Optional[float] = None, max: Optional[float] = None,  # noqa: A002
                nominal: Optional[float] = None, description: Optional[str] = None,
                getter: Optional[Callable[[], Any]] = None,
                setter: Optional[Callable[[Any], None]] = None,
                slot: Optional[int] = None) -> ScalarVariable:
        """Register a variable and remember its XML metadata.

        ``vtype`` is float/int/bool/str (-> Real/Integer/Boolean/String).  Without a
        getter the value is the attribute ``self.<name>``, which must exist now because
        pythonfmu reads start values from it when writing the XML.  ``slot=k`` (Real
        outputs): the value is ``self.output_values[k]``, set for all slots at once by
        :meth:`publish` -- the cheap way to serve many outputs to a master that reads them
        all after every step (see GuardMixin.get_real).
        """
        var_cls = _PY_TYPES[vtype]
        if slot is not None:
            if var_cls is not Real or getter is not None:
                raise ValueError(f"{name}: slot is for Real variables without a getter")
            slot = int(slot)
            if slot < 0:
                raise ValueError(f"{name}: slot must be >= 0")
            if len(self.output_values) <= slot:
                self.output_values.extend([0.0] * (slot + 1 - len(self.output_values)))
            getter = functools.partial(self.output_values.__getitem__, slot)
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

        var = var_cls(name, causality=_enum(Fmi2Causality, causality),
                      variability=_enum(Fmi2Variability, variability),
                      initial=_enum(Fmi2Initial, initial), description=description,
                      getter=getter, setter=setter)
        self.register_variable(var)
        self._fmi_meta[name] = {"unit": unit, "displayUnit": display_unit, "min": min,
                                "max": max, "nominal": nominal}
        return var

    def parameter(self, name: str, *, tunable: bool = False, **kw) -> ScalarVariable:
        """A parameter (variability fixed unless ``tunable``); range-checked at init."""
        return self.declare(name, "parameter", variability="tunable" if tunable else "fixed", **kw)

    def input(self, name: str, **kw) -> ScalarVariable:
        """An input (continuous for Real, discrete otherwise); range-checked at init."""
        return self._signal(name, "input", kw)

    def output(self, name: str, **kw) -> ScalarVariable:
        """An output (continuous for Real, discrete otherwise; initial calculated)."""
        return self._signal(name, "output", kw)

    def _signal(self, name: str, causality: str, kw: dict) -> ScalarVariable:
        kw.setdefault("variability", "continuous" if kw.get("vtype", float) is float
                      else "discrete")
        return self.declare(name, causality, **kw)

    def publish(self, values) -> None:
        """Set ``output_values`` (all slots at once) from a sequence or a 1-D array of
        floats of the same length."""
        new = values.tolist() if hasattr(values, "tolist") else [float(v) for v in values]
        if len(new) != len(self.output_values):
            raise ValueError(f"publish: {len(new)} values for {len(self.output_values)} "
                             "output slots")
        self.output_values[:] = new

    def calculated_parameter(self, name: str, **kw) -> ScalarVariable:
        """A calculatedParameter (variability fixed): computed during initialization."""
        kw.setdefault("variability", "fixed")
        return self.declare(name, "calculatedParameter", **kw)

    # ---- hooks -----------------------------------------------------------------------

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
                raise SlaveError(f"{var.causality.name} '{var.name}'{what} = {value!r}{unit} "
                                 f"is outside its range {rng}{unit}")

    def get_full_state(self) -> Dict[str, Any]:
        """Everything needed to resume from here, as plain data: dicts with string keys,
        lists, tuples, numpy arrays and scalars (numeric), floats, ints, bools, strings and
        None -- no other objects (state.py writes nothing else).

        Default: the values of the variables a restore can set (parameters and inputs;
        an output is what the slave computes from its state, and set_full_state skips it:
        ConeFMU's 54 outputs were two thirds of the nodes of its state).  Subclasses with
        hidden state extend the dict (``state = super().get_full_state(); state["y"] =
        self._y``).
        No copying needed: the plumbing copies it when the state is saved (the host holds
        a state.SavedState) and again for each restore, so a slave may keep and change in
        place what set_full_state gives it.
        """
        return {"variables": {v.name: v.getter() for v in self.vars.values()
                              if v.setter is not None}}

    def set_full_state(self, state: Dict[str, Any]) -> None:
        """Inverse of :meth:`get_full_state` (variables without setter are skipped).

        The state may come from a file: check everything (types, shapes, finiteness,
        ranges) and raise SlaveError, TypeError or ValueError saying what is wrong.  The
        default checks that ``variables`` names this slave's variables with values of their
        types (a Real: a float or an int; NaN only where the variable is NaN now).
        """
        variables = state.get("variables") if isinstance(state, dict) else None
        if not isinstance(variables, dict):
            raise SlaveError("FMU state: no 'variables'")
        by_name = self._derived("by_name", lambda: {v.name: v for v in self.vars.values()})
        unknown = sorted(set(variables) - by_name.keys())
        if unknown:
            raise SlaveError(f"FMU state: unknown variables {unknown[:5]}")
        checked = []
        for name, value in variables.items():
            var = by_name[name]
            if not _value_fits(var, value):
                raise SlaveError(f"FMU state: {type(var).__name__} variable '{name}' cannot be "
                                 f"{value!r}")
            if var.setter is not None:
                checked.append((var, value))
        for var, value in checked:
            var.setter(value)


def _value_fits(var: ScalarVariable, value) -> bool:
    """Whether a restored value has the type of the variable (numpy scalars accepted)."""
    if type(value) is float and type(var) is Real and math.isfinite(value):
        return True              # most of them; the ABC checks below cost ~1 us each
    if isinstance(var, Boolean):
        return isinstance(value, bool)
    if isinstance(value, bool):
        return False
    if isinstance(var, Integer):
        return isinstance(value, numbers.Integral)
    if isinstance(var, Real):
        if not isinstance(value, numbers.Real):
            return False
        if not math.isfinite(value):
            now = var.getter()
            return isinstance(now, numbers.Real) and not math.isfinite(now)
        return True
    if isinstance(var, String):
        return isinstance(value, str)
    return False
