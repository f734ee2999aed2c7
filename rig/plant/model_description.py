"""Generate the FMI 2.0 and FMI 3.0 modelDescription.xml and the FMI 3 buildDescription.xml from the variable table.

Both model descriptions declare Model Exchange and Co-Simulation (one binary
serves both). The causality / variability / initial combinations follow the
FMI 2 and FMI 3 tables exactly, and `initial` is written out wherever the
standard allows it, so that strict importers do not have to infer defaults:
libcosim's FMI Library, stricter than `fmpy validate`, logs "Start attribute is
required for this causality, variability and initial combination" whenever a
variable without start does not resolve to initial="calculated" (the Reference
FMUs' VanDerPol trips it with its start-less independent `time`). Hence:

- parameters: causality=parameter, variability=fixed or tunable, initial=exact, start;
- inputs: causality=input, start, no initial (the standards forbid it there);
- outputs (states included): initial=calculated and no start (the states'
  initial values come from the *_0 parameters);
- locals (event indicators z_*, derivatives der(x)): initial=calculated, no start;
- FMI 2 declares no independent variable (optional there); FMI 3 requires
  one: `time`, value reference 0, which variables.h leaves unused.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Sequence

from rig.plant.variables import ModelInfo, Variable

GENERATION_TOOL = "wiprig (rig/fmu_xml.py)"

# The C sources of each binary, in the FMU's sources/ folder.
COMMON_SOURCES = ("model.c", "instance.c")
FMI2_SOURCES = (*COMMON_SOURCES, "fmi2Functions.c")
FMI3_SOURCES = (*COMMON_SOURCES, "fmi3Functions.c")

# Must match LOG_CATEGORY_NAMES in fmu/src/instance.c.
LOG_CATEGORIES = (
    ("logEvents", "Events: the wheels start or stop slipping, the body falls (debug logging)"),
    ("logStatusWarning", "Warnings (always on unless switched off with SetDebugLogging)"),
    ("logStatusError", "Errors: illegal calls, bad values, non-physical parameters (always on unless switched off)"),
)

DEFAULT_EXPERIMENT = {"startTime": "0", "stopTime": "10", "stepSize": "0.001"}

TIME_VR = 0

# SI base-unit exponents of the unit symbols the table may use (FMI BaseUnit attributes).
_SYMBOLS: dict[str, dict[str, int]] = {
    "kg": {"kg": 1},
    "m": {"m": 1},
    "s": {"s": 1},
    "A": {"A": 1},
    "K": {"K": 1},
    "mol": {"mol": 1},
    "cd": {"cd": 1},
    "rad": {"rad": 1},
    "N": {"kg": 1, "m": 1, "s": -2},
    "J": {"kg": 1, "m": 2, "s": -2},
    "W": {"kg": 1, "m": 2, "s": -3},
    "V": {"kg": 1, "m": 2, "s": -3, "A": -1},
}
_BASE_ORDER = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
_FACTOR = re.compile(r"([A-Za-z]+)(-?\d+)?")


def base_unit(unit: str) -> dict[str, int]:
    """Exponents of a unit written like the table's: factors joined by '.', one optional '/', e.g. N.m.s/rad, m/s2, 1."""
    exponents: dict[str, int] = {}
    numerator, _, denominator = unit.partition("/")
    for sign, part in ((1, numerator), (-1, denominator)):
        if part in ("", "1"):
            continue
        for factor in part.split("."):
            match = _FACTOR.fullmatch(factor)
            if not match or match[1] not in _SYMBOLS:
                raise ValueError(f"unit {unit!r}: unknown factor {factor!r} (add it to rig/fmu_xml.py)")
            power = sign * int(match[2] or 1)
            for base, exponent in _SYMBOLS[match[1]].items():
                exponents[base] = exponents.get(base, 0) + power * exponent
    return {b: exponents[b] for b in _BASE_ORDER if exponents.get(b)}


def _units(variables: Iterable[Variable], extra: Iterable[str] = ()) -> ET.Element:
    element = ET.Element("UnitDefinitions")
    for name in sorted({v.unit for v in variables if v.unit} | set(extra)):
        unit = ET.SubElement(element, "Unit", name=name)
        ET.SubElement(unit, "BaseUnit", {k: str(e) for k, e in base_unit(name).items()})
    return element


def _number(value: float | bool) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(float(value))


def _causality(v: Variable) -> dict[str, str]:
    """causality, variability and initial of a variable, identical in FMI 2 and FMI 3."""
    continuous_or_discrete = "discrete" if v.type == "boolean" else "continuous"
    if v.kind == "parameter":
        return {"causality": "parameter", "variability": "tunable" if v.tunable else "fixed", "initial": "exact"}
    if v.kind == "input":
        return {"causality": "input", "variability": continuous_or_discrete}
    if v.kind in ("output", "local"):
        return {"causality": v.kind, "variability": continuous_or_discrete, "initial": "calculated"}
    raise ValueError(f"{v.name}: unknown kind {v.kind!r}")


def _has_start(v: Variable) -> bool:
    return v.kind in ("parameter", "input")


def _log_categories() -> ET.Element:
    element = ET.Element("LogCategories")
    for name, description in LOG_CATEGORIES:
        ET.SubElement(element, "Category", name=name, description=description)
    return element


def _to_string(root: ET.Element) -> str:
    ET.indent(root, space="  ")
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def _initial_unknowns(info: ModelInfo) -> list[Variable]:
    """Outputs with initial=calculated (the states among them) and the state derivatives, in table order."""
    return [v for v in info.variables if v.kind == "output" or v.derivative_of]


def _root_attributes(info: ModelInfo) -> dict[str, str]:
    return {
        "modelName": info.name,
        "description": info.description,
        "version": info.version,
        "generationTool": GENERATION_TOOL,
        "variableNamingConvention": "structured",
    }


def fmi2_model_description(info: ModelInfo, source_files: Sequence[str] = FMI2_SOURCES) -> str:
    index = {v.name: i for i, v in enumerate(info.variables, start=1)}
    root = ET.Element(
        "fmiModelDescription",
        {
            "fmiVersion": "2.0",
            **_root_attributes(info),
            "guid": info.guid,
            "numberOfEventIndicators": str(len(info.event_indicators)),
        },
    )
    capabilities = {
        "canNotUseMemoryManagementFunctions": "true",  # the binary uses malloc/free
        "canGetAndSetFMUstate": "true",
        "canSerializeFMUstate": "false",
    }
    me = ET.SubElement(
        root,
        "ModelExchange",
        {"modelIdentifier": info.name, "completedIntegratorStepNotNeeded": "true", **capabilities},
    )
    cs = ET.SubElement(
        root,
        "CoSimulation",
        {"modelIdentifier": info.name, "canHandleVariableCommunicationStepSize": "true", **capabilities},
    )
    for interface in (me, cs):
        files = ET.SubElement(interface, "SourceFiles")
        for name in source_files:
            ET.SubElement(files, "File", name=name)
    root.append(_units(info.variables))
    root.append(_log_categories())
    ET.SubElement(root, "DefaultExperiment", DEFAULT_EXPERIMENT)

    variables = ET.SubElement(root, "ModelVariables")
    for v in info.variables:
        sv = ET.SubElement(
            variables,
            "ScalarVariable",
            {"name": v.name, "valueReference": str(v.vr), "description": v.description, **_causality(v)},
        )
        attributes: dict[str, str] = {}
        if _has_start(v):
            attributes["start"] = _number(v.start)
        if v.type == "real":
            if v.unit:
                attributes["unit"] = v.unit
            if v.derivative_of:
                attributes["derivative"] = str(index[v.derivative_of])
            if v.state:
                attributes["reinit"] = "true"  # events (fall, slip stopping) may reset states
        ET.SubElement(sv, "Boolean" if v.type == "boolean" else "Real", attributes)

    structure = ET.SubElement(root, "ModelStructure")
    for tag, unknowns in (
        ("Outputs", [v for v in info.variables if v.kind == "output"]),
        ("Derivatives", list(info.derivatives)),  # their order is the state vector's
        ("InitialUnknowns", _initial_unknowns(info)),
    ):
        element = ET.SubElement(structure, tag)
        for v in unknowns:
            ET.SubElement(element, "Unknown", index=str(index[v.name]))
    return _to_string(root)


def fmi3_model_description(info: ModelInfo) -> str:
    by_name = {v.name: v for v in info.variables}
    if any(v.vr == TIME_VR for v in info.variables):
        raise ValueError(f"value reference {TIME_VR} is reserved for the independent variable time")
    root = ET.Element(
        "fmiModelDescription", {"fmiVersion": "3.0", **_root_attributes(info), "instantiationToken": info.guid}
    )
    capabilities = {"canGetAndSetFMUState": "true", "canSerializeFMUState": "false"}
    ET.SubElement(
        root, "ModelExchange", {"modelIdentifier": info.name, "needsCompletedIntegratorStep": "false", **capabilities}
    )
    ET.SubElement(
        root,
        "CoSimulation",
        {
            "modelIdentifier": info.name,
            "canHandleVariableCommunicationStepSize": "true",
            "hasEventMode": "false",
            **capabilities,
        },
    )
    root.append(_units(info.variables, extra=["s"]))
    root.append(_log_categories())
    ET.SubElement(root, "DefaultExperiment", DEFAULT_EXPERIMENT)

    variables = ET.SubElement(root, "ModelVariables")
    ET.SubElement(
        variables,
        "Float64",
        name="time",
        valueReference=str(TIME_VR),
        description="Simulation time",
        causality="independent",
        variability="continuous",
        unit="s",
    )
    for v in info.variables:
        attributes = {"name": v.name, "valueReference": str(v.vr), "description": v.description, **_causality(v)}
        if _has_start(v):
            attributes["start"] = _number(v.start)
        if v.type == "real":
            if v.unit:
                attributes["unit"] = v.unit
            if v.derivative_of:
                attributes["derivative"] = str(by_name[v.derivative_of].vr)
            if v.state:
                attributes["reinit"] = "true"  # events (fall, slip stopping) may reset states
        ET.SubElement(variables, "Boolean" if v.type == "boolean" else "Float64", attributes)

    structure = ET.SubElement(root, "ModelStructure")
    for tag, unknowns in (
        ("Output", [v for v in info.variables if v.kind == "output"]),
        ("ContinuousStateDerivative", list(info.derivatives)),  # their order is the state vector's
        ("InitialUnknown", _initial_unknowns(info)),
        ("EventIndicator", list(info.event_indicators)),  # their order is the indicator vector's
    ):
        for v in unknowns:
            ET.SubElement(structure, tag, valueReference=str(v.vr))
    return _to_string(root)


def fmi3_build_description(info: ModelInfo, source_files: Sequence[str] = FMI3_SOURCES) -> str:
    root = ET.Element("fmiBuildDescription", fmiVersion="3.0")
    configuration = ET.SubElement(
        root,
        "BuildConfiguration",
        modelIdentifier=info.name,
        description="Any C99 compiler, e.g. gcc -std=c99 -shared -fPIC *.c -lm (see documentation/index.html)",
    )
    file_set = ET.SubElement(configuration, "SourceFileSet", language="C99")
    for name in source_files:
        ET.SubElement(file_set, "SourceFile", name=name)
    ET.SubElement(configuration, "Library", name="m", external="true", description="The C math library (libm)")
    return _to_string(root)
