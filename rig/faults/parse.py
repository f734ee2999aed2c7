"""A fault from its two written forms, and back: the scenario's `[[fault]]` table and the
command line's `kind[:target][:key=value]...` (docs/faults.md).

`Fault` is the scenario's type for a fault table: the union of every registered kind
(KINDS), told apart by `kind`. Errors are FaultErrors that name the fault and what is wrong.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Mapping
from typing import Annotated, Any, Union

from pydantic import Field, TypeAdapter, ValidationError

from rig.errors import FaultError
from rig.faults.base import KINDS, BaseFault, did_you_mean

# Every kind is registered by now: importing this module runs rig/faults/__init__.py first, which
# imports the modules that define them.
Fault = Annotated[Union[tuple(KINDS.values())], Field(discriminator="kind")]  # noqa: UP007 (built from the registry)
FAULT_ADAPTER: TypeAdapter[Any] = TypeAdapter(Fault)

_NUMBER = r"(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?"
_TIME = re.compile(rf"(?P<start>{_NUMBER})(?:(?P<op>[-+])(?P<end>{_NUMBER}))?")


def parse_fault(text: str) -> Any:
    """A fault from `kind[:target][:key=value]...`, e.g. "drop:Get_Encoder_Estimates:p=0.5:t=2-8".

    The target (optional) is the kind's main field: the message of a frame fault, the drive of
    a drive fault, the channel of an IMU channel fault, the ID of a babble, the bus error of a
    bus-off. `t=A-B` is the window [A, B), `t=A+D` lasts D seconds, `t=A` starts at A. Values are
    TOML literals (0.5, 3, true, 0x001) or bare words (L, Get_Torques).
    """
    parts = [part.strip() for part in text.strip().split(":")]
    kind = parts[0]
    cls = KINDS.get(kind)
    if cls is None:
        raise FaultError(f"fault {text!r}: unknown kind {kind!r}{did_you_mean(kind, KINDS)}; kinds: {', '.join(KINDS)}")
    values: dict[str, Any] = {"kind": kind}
    for position, part in enumerate(parts[1:], start=1):
        key, sep, raw = part.partition("=")
        if not sep:
            if position != 1 or cls.TARGET is None:
                where = (
                    f"only the field after the kind may be its {cls.TARGET}"
                    if cls.TARGET
                    else f"a {kind} fault takes no target"
                )
                raise FaultError(f"fault {text!r}: {part!r} is not key=value ({where})")
            key, raw = cls.TARGET, part
        key, raw = key.strip(), raw.strip()
        if key == "t":
            window = _TIME.fullmatch(raw)
            if window is None:
                raise FaultError(
                    f"fault {text!r}: t={raw!r} is not a window: use t=START, t=START-END or t=START+DURATION"
                )
            new = {"t_start": float(window["start"])}
            if window["op"]:
                new["t_end" if window["op"] == "-" else "duration"] = float(window["end"])
        elif key in cls.model_fields and key != "kind":
            new = {key: _value(raw)}
        else:
            fields = [f for f in cls.model_fields if f != "kind"]
            raise FaultError(
                f"fault {text!r}: {key!r} is not a {kind} parameter{did_you_mean(key, [*fields, 't'])}; "
                f"parameters: {', '.join([*fields, 't'])}"
            )
        for name in new:
            if name in values:
                raise FaultError(f"fault {text!r}: {name} is given twice")
        values.update(new)
    return validate_fault(values, f"fault {text!r}")


def validate_fault(table: Any, where: str) -> Any:
    """A fault from its table form (a scenario's `[[fault]]`); a FaultError starting with `where`
    names what is wrong."""
    if not isinstance(table, Mapping):
        raise FaultError(f"{where}: a fault is a table (kind = ..., ...), not {type(table).__name__}")
    kind = table.get("kind")
    if kind not in KINDS:
        what = "no kind" if kind is None else f"unknown kind {kind!r}{did_you_mean(str(kind), KINDS)}"
        raise FaultError(f"{where}: {what}; kinds: {', '.join(KINDS)}")
    try:
        return FAULT_ADAPTER.validate_python(table)
    except ValidationError as e:
        raise FaultError(f"{where}: " + "; ".join(_describe(err) for err in e.errors())) from None


def format_fault(fault: BaseFault) -> str:
    """The command line form of a fault: `parse_fault(format_fault(f)) == f`."""
    data = fault.model_dump(exclude_defaults=True, exclude={"kind"})
    parts = [fault.kind]
    target = type(fault).TARGET
    if target in data:
        parts.append(_text(target, data.pop(target)))
    start = data.pop("t_start", 0.0)
    if "t_end" in data:
        parts.append(f"t={start!r}-{data.pop('t_end')!r}")
    elif "duration" in data:
        parts.append(f"t={start!r}+{data.pop('duration')!r}")
    elif start:
        parts.append(f"t={start!r}")
    parts += [f"{key}={_text(key, value)}" for key, value in data.items()]
    return ":".join(parts)


def _value(raw: str) -> Any:
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw


def _text(key: str, value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int) and key in ("message", "id"):
        return f"0x{value:03X}"
    return repr(value) if isinstance(value, float) else str(value)


def _describe(error: Any) -> str:
    """One pydantic error as `field p: Input should be less than or equal to 1`."""
    loc = [str(part) for part in error["loc"][1:]]  # the first part is the kind (the union's tag)
    message = error["msg"]
    if error["type"] == "value_error":
        name, _, message = str(error["ctx"]["error"]).partition(": ")
        loc.append(name)
    elif error["type"] == "extra_forbidden":
        message = "unknown field"
    return f"field {'.'.join(loc) or error['loc'][0]}: {message}"
