"""The plant's variable table (`fmu/variables.toml`), read once for every generated artefact.

The table is the single source of the FMU's interface: the C header with the
value references and both modelDescription.xml files are generated from it, so
they cannot drift apart.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

KINDS = ("parameter", "input", "output", "local")


@dataclass(frozen=True)
class Variable:
    name: str
    vr: int
    kind: str  # parameter | input | output | local
    type: str  # real | boolean
    start: float | bool | None
    unit: str | None
    description: str
    tunable: bool = False
    state: bool = False
    derivative_of: str | None = None  # for der(x): the state's name

    @property
    def c_name(self) -> str:
        """Identifier-safe name: der(x) -> der_x."""
        return self.name.replace("der(", "der_").replace(")", "")


@dataclass(frozen=True)
class ModelInfo:
    name: str
    description: str
    guid: str
    version: str
    variables: tuple[Variable, ...]

    @property
    def states(self) -> tuple[Variable, ...]:
        return tuple(v for v in self.variables if v.state)

    @property
    def derivatives(self) -> tuple[Variable, ...]:
        return tuple(v for v in self.variables if v.derivative_of)

    @property
    def event_indicators(self) -> tuple[Variable, ...]:
        return tuple(v for v in self.variables if v.name.startswith("z_"))

    def by_name(self, name: str) -> Variable:
        for v in self.variables:
            if v.name == name:
                return v
        raise KeyError(name)


def load_model_info(path: Path) -> ModelInfo:
    doc = tomllib.loads(path.read_text())
    unknown = set(doc) - {"model", *KINDS}
    if unknown:
        raise ValueError(f"{path}: unknown table(s) {sorted(unknown)}")
    variables: list[Variable] = []
    for kind in KINDS:
        for entry in doc.get(kind, []):
            type_ = entry.get("type", "real")
            default = False if type_ == "boolean" else 0.0
            start = entry.get("start", default if kind in ("parameter", "input") else None)
            variables.append(
                Variable(
                    name=entry["name"],
                    vr=len(variables) + 1,
                    kind=kind,
                    type=type_,
                    start=start,
                    unit=entry.get("unit"),
                    description=entry["description"],
                    tunable=entry.get("tunable", False),
                    state=entry.get("state", False),
                )
            )
    for s in [v for v in variables if v.state]:
        variables.append(
            Variable(
                name=f"der({s.name})",
                vr=len(variables) + 1,
                kind="local",
                type="real",
                start=None,
                unit=_derivative_unit(s.unit),
                description=f"Time derivative of {s.name}",
                derivative_of=s.name,
            )
        )
    m = doc["model"]
    return ModelInfo(m["name"], m["description"], m["guid"], m["version"], tuple(variables))


def _derivative_unit(unit: str | None) -> str | None:
    return {"m": "m/s", "rad": "rad/s", "m/s": "m/s2", "rad/s": "rad/s2"}.get(unit or "")
