"""Scenario files: finding them, applying `--set` overrides, writing them back.

`load_scenario` is the one override parser: the CLI, the controller process
(through `wiprig scenario`) and the pytest plugin all give it `section.key=value`
texts, and it applies them to the raw TOML document before validation, so an
override is checked exactly like a field written in the file.
"""

from __future__ import annotations

import difflib
import tomllib
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import tomli_w
from pydantic import ValidationError

from controllers.config import RESOLVED_HEADER
from rig.errors import ScenarioError
from rig.faults import format_fault, parse_fault
from rig.scenario.tables import PlantParameters, Scenario

SCENARIOS = Path(__file__).resolve().parent / "library"
"""The scenarios shipped with the rig, one TOML file each."""


def list_scenarios() -> list[str]:
    """The names of the scenarios shipped with the rig."""
    return sorted(p.stem for p in SCENARIOS.glob("*.toml"))


def load_scenario(name_or_path: str | Path, overrides: Iterable[str] = ()) -> Scenario:
    """A shipped scenario by name, or a scenario file by path, with `section.key=value` overrides applied."""
    path = _locate(name_or_path)
    try:
        doc = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{path}: not valid TOML: {e}") from None
    for item in overrides:
        _apply_override(doc, item)
    try:
        return Scenario.model_validate(doc)
    except ValidationError as e:
        raise ScenarioError(f"{path.name}: " + "; ".join(_describe(err) for err in e.errors())) from None


def scenario_to_toml(scenario: Scenario) -> str:
    """The resolved scenario, every value explicit, loadable again by `load_scenario`."""
    return RESOLVED_HEADER + "\n" + tomli_w.dumps(scenario.model_dump(exclude_none=True))


def _locate(name_or_path: str | Path) -> Path:
    text = str(name_or_path)
    if isinstance(name_or_path, Path) or "/" in text or text.endswith(".toml"):
        path = Path(name_or_path)
        if not path.is_file():
            raise ScenarioError(f"scenario file {path} not found")
        return path
    path = SCENARIOS / f"{text}.toml"
    if not path.is_file():
        raise ScenarioError(
            f"unknown scenario {text!r}: the rig has {list_scenarios()}, or give a path to a .toml file"
        )
    return path


def _apply_override(doc: dict[str, Any], item: str) -> None:
    """Set `a.b.c=value` in the raw document; list items are addressed by index (`disturbance.0.amplitude`)."""
    path, sep, text = item.partition("=")
    keys = path.strip().split(".")
    if not sep or not all(keys):
        raise ScenarioError(f"--set {item!r}: expected section.key=value")
    node: Any = doc
    for depth, key in enumerate(keys):
        where = ".".join(keys[:depth]) or "the scenario"
        if isinstance(node, list):
            if not key.isdigit() or int(key) >= len(node):
                raise ScenarioError(f"--set {path}: {where} has {len(node)} item(s), no item {key!r}")
            index: int | str = int(key)
        elif isinstance(node, dict):
            index = key
        else:
            raise ScenarioError(f"--set {path}: {where} is a value, not a table")
        if depth == len(keys) - 1:
            node[index] = _parse_value(text.strip())
        elif isinstance(node, dict):
            node = node.setdefault(index, {})
        else:
            node = node[index]


def _parse_value(text: str) -> Any:
    """A TOML value (`true`, `0.3`, `"vcan0"`, `[1, 2]`); anything else is taken as a bare string."""
    if "\n" not in text:
        try:
            return tomllib.loads(f"value = {text}")["value"]
        except tomllib.TOMLDecodeError:
            pass
    return text


def _describe(error: Any) -> str:
    """One pydantic error as `scenario field plant.m_bdy: unknown plant parameter`."""
    loc = [repr(str(part)) if not str(part).isprintable() else str(part) for part in error["loc"]]  # one line
    message = error["msg"]
    if error["type"] == "extra_forbidden":
        if loc[0] == "plant" and len(loc) == 2:
            close = difflib.get_close_matches(loc[1], PlantParameters.model_fields, n=1)
            message = "unknown plant parameter" + (f" (did you mean {close[0]}?)" if close else "")
        else:
            message = "unknown field"
    elif error["type"] == "value_error":
        field, _, message = str(error["ctx"]["error"]).partition(": ")
        loc.append(field)
    return f"scenario field {'.'.join(loc)}: {message}"


def with_faults(scenario: Scenario, texts: Iterable[str]) -> Scenario:
    """The scenario with `--fault` entries (docs/faults.md syntax) added to its own."""
    texts = list(texts)
    if not texts:
        return scenario
    data = scenario.model_dump()
    data["fault"] = [*data["fault"], *(parse_fault(text).model_dump() for text in texts)]
    try:
        return Scenario.model_validate(data)
    except ValidationError as e:  # a fault the scenario's drives cannot take
        raise ScenarioError("--fault: " + "; ".join(_describe(err) for err in e.errors())) from None


def with_realtime(scenario: Scenario) -> Scenario:
    """The scenario with real-time hygiene asked for (`wiprig run --rt`): its own `[rig] realtime`
    table if it has one, else the defaults."""
    if scenario.rig.realtime is not None:
        return scenario
    data = scenario.model_dump()
    data["rig"]["realtime"] = {}
    return Scenario.model_validate(data)


def scenario_warnings(scenario: Scenario) -> list[str]:
    """What is allowed but almost certainly not meant: a fault whose window starts at or after
    the end of the run never acts (a 60 s fault in a 20 s run is accepted, and said here), and
    real-time hygiene asked of a lockstep run, which does not pace to the wall clock."""
    end = scenario.rig.duration
    warnings = [
        f"fault {format_fault(f)} starts at {f.t_start:g} s, after the run's end at {end:g} s: it never acts"
        for f in scenario.fault
        if f.t_start >= end
    ]
    if scenario.rig.realtime is not None and scenario.rig.mode == "lockstep":
        warnings.append("rig.realtime (--rt) applies to real-time runs only: this run is lockstep")
    return warnings
