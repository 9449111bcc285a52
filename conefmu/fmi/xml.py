"""modelDescription.xml: units, display units, ranges, InitialUnknowns and exact start values,
the one place where pythonfmu's XML is extended (pythonfmu 0.7.0 writes none of them)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, Mapping, Optional, Union
from xml.etree.ElementTree import Element, SubElement

from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Variability
from pythonfmu.variables import ScalarVariable

__all__ = ["UnitDef", "UNITS", "XmlMixin"]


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
    "N.s": UnitDef({"kg": 1, "m": 1, "s": -1}),         # momentum, impulse
    "J": UnitDef({"kg": 1, "m": 2, "s": -2}),
}
_BASE_UNIT_ATTRS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


def _xml_float(x: float) -> str:
    return repr(float(x))  # shortest string that round-trips


class XmlMixin:
    """`to_xml` for FmiSlave: pythonfmu's XML with the metadata declared by its variables."""

    extra_units: Mapping[str, UnitDef] = {}

    def _units(self) -> Dict[str, UnitDef]:
        return {**UNITS, **self.extra_units}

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
                    type_elem.set(key, _xml_float(value) if type_elem.tag == "Real"
                                  else str(int(value)))
            if meta["unit"] is not None and meta["unit"] not in used_units:
                used_units.append(meta["unit"])

        # <UnitDefinitions> must directly follow <CoSimulation> (schema order).
        if used_units:
            unit_defs = Element("UnitDefinitions")
            for name in used_units:
                udef = units[name]
                unit_elem = SubElement(unit_defs, "Unit", name=name)
                SubElement(unit_elem, "BaseUnit",
                           {k: str(udef.base[k]) for k in _BASE_UNIT_ATTRS if udef.base.get(k)})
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
            index for index, var in enumerate(self.vars.values(), start=1)
            if var.causality is Fmi2Causality.calculatedParameter
            or (var.causality is Fmi2Causality.output
                and _effective_initial(var) is not Fmi2Initial.exact)]
        if initial_unknowns:
            node = SubElement(structure, "InitialUnknowns")
            for index in initial_unknowns:
                SubElement(node, "Unknown", index=str(index))
        return root


def _effective_initial(var: ScalarVariable) -> Fmi2Initial:
    # FMI 2.0 default of `initial` for outputs: exact if constant, else calculated.
    if var.initial is not None:
        return var.initial
    return Fmi2Initial.exact if var.variability is Fmi2Variability.constant else \
        Fmi2Initial.calculated

