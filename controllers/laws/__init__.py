"""The control laws: plain code, state in, torques out, and the one registry of them.

A law is a class built as `Law(model, period=..., **params)`: `model` is the
plant parameters it believes in (a dict of FMU parameter names, e.g. m_body,
r_wheel), `period` its control period [s], `params` the scenario's
`[controller] params`. It has a `name` and `control(x, ref) -> (tau_L, tau_R)`:
`x` is the estimated state [s, v, alpha, alpha_dot, theta, omega] (m, m/s,
rad, rad/s, rad, rad/s), `ref` a `controllers.reference.Reference`; the
torques are in N m at the wheels. It may also have `internals() -> dict` of
numbers to publish. It knows nothing of CAN; `controllers.node` runs it on the bus.

Where a law comes from, by its name:
  - a law shipped here: `lqr`, `pid`, `li-zhang`, `dao` (`LAWS`);
  - a package's entry point in the group `wiprig.controllers` (`name = "pkg.module:Class"`);
  - `pkg.module:Class` (importable) or `path/to/file.py:Class`, given directly.
Everything that lists or builds controllers (the CLI, scenarios, compare, the
fault matrix, `python -m controllers`) goes through `law_names` and `law_class`.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import importlib.metadata
import importlib.util
import inspect
import re
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from can_dbc.errors import WiprigError
from controllers.reference import Reference

LAWS: dict[str, str] = {
    "lqr": "controllers.laws.lqr:LQR",
    "pid": "controllers.laws.pid:CascadedPID",
    "li-zhang": "controllers.laws.li_zhang:LiZhang",
    "dao": "controllers.laws.dao:Dao",
}
"""The laws shipped with the rig: name -> "module:Class", imported on use (a broken law cannot stop the others)."""

ENTRY_POINT_GROUP = "wiprig.controllers"
RESERVED = ("model", "period")  # what make_law passes itself, never a `[controller] params` key


class ControlLaw(Protocol):
    name: str

    def control(self, x: np.ndarray, ref: Reference) -> tuple[float, float]: ...


class ControllerError(WiprigError, ValueError):
    """A controller that cannot be built: an unknown name, or parameters its law does not take."""


@functools.cache
def law_names() -> dict[str, str]:
    """Every law known by name: the shipped ones, then the installed packages' entry points
    (scanned once a process: every scenario's validation asks)."""
    names = dict(LAWS)
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        names.setdefault(ep.name, ep.value)
    return names


def law_class(name: str) -> type:
    """The class of the law `name` (a registered name, `pkg.module:Class` or `file.py:Class`)."""
    target = law_names().get(name, name)
    module_name, sep, attr = target.partition(":")
    if not sep or not module_name or not attr:
        raise ControllerError(
            f"unknown controller {name!r}; choose one of {sorted(law_names())}, "
            "or give module:Class or path/to/file.py:Class"
        )
    try:
        module = _load_file(Path(module_name)) if module_name.endswith(".py") else importlib.import_module(module_name)
    except ImportError as e:
        raise ControllerError(f"controller {name!r}: cannot import {module_name}: {e}") from None
    cls = getattr(module, attr, None)
    if not inspect.isclass(cls) or not callable(getattr(cls, "control", None)):
        raise ControllerError(
            f"controller {name!r}: {module_name} has no law class {attr!r} (a class with control(x, ref))"
        )
    return cls


def law_argument(text: str) -> str:
    """argparse `type=` for a controller option: the name, once it resolves to a law (or "external")."""
    if text != "external":
        try:
            law_class(text)
        except ControllerError as e:
            raise argparse.ArgumentTypeError(str(e)) from None
    return text


def check_params(name: str, params: Mapping[str, Any]) -> type:
    """The law's class, once `params` are known to fit its signature (names and required ones)."""
    cls = law_class(name)
    signature = inspect.signature(cls)
    takes = [p for p in signature.parameters.values() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
    accepts_any = any(p.kind is p.VAR_KEYWORD for p in signature.parameters.values())
    known = {p.name for p in takes[1:]}  # the first is the model
    for key in params:
        if key == "model":
            continue
        if key in RESERVED or (key not in known and not accepts_any):
            options = sorted(known - set(RESERVED))
            raise ControllerError(f"controller {name!r} takes no parameter {key!r}; it takes {options}")
    missing = [p.name for p in takes[1:] if p.default is p.empty and p.name not in RESERVED and p.name not in params]
    if missing:
        raise ControllerError(f"controller {name!r} needs parameter(s) {missing} in [controller] params")
    return cls


def make_law(
    name: str, plant_params: Mapping[str, Any], period: float, params: Mapping[str, Any] | None = None
) -> ControlLaw:
    """The law `name`, with `params` as its keyword arguments, except `model`: plant
    parameters the law's model believes in, over `plant_params` (how a test gives a
    controller a 20 % wrong body mass without touching the plant)."""
    params = dict(params or {})
    cls = check_params(name, params)
    model = {**plant_params, **params.pop("model", {})}
    try:
        return cls(model, period=period, **params)
    except (TypeError, ValueError) as e:
        raise ControllerError(f"controller {name!r} refused its parameters {params}: {e}") from None


def _load_file(path: Path) -> Any:
    """A law's module from its file, imported once under a name derived from its path."""
    if not path.is_file():
        raise ImportError(f"no such file {path}")
    key = "wiprig_user_law_" + re.sub(r"\W", "_", str(path.resolve()))
    if key in sys.modules:
        return sys.modules[key]
    spec = importlib.util.spec_from_file_location(key, path)
    if spec is None or spec.loader is None:
        raise ImportError(f"{path} is not a Python module")
    module = importlib.util.module_from_spec(spec)
    sys.modules[key] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[key]
        raise
    return module
