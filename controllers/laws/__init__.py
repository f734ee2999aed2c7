"""The control laws: plain code, state in, torques out, and the one registry of them.

A law is a class built as `Law(model, period=..., **params)` (`model`: the
plant parameters it believes in, FMU names; `period`: its control period [s])
with a `name` and `control(x, ref) -> (tau_L, tau_R)`: `x` is the estimated
state [s, v, alpha, alpha_dot, theta, omega], `ref` a `controllers.reference.Reference`.
It knows nothing of CAN; `controllers.node` runs it on the bus.

`LAWS` is the one list of laws: the CLI's choices, the scenario's
`[controller] name`, `compare` and the fault matrix all read it.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any, Protocol

import numpy as np

from can_dbc.errors import WiprigError
from controllers.reference import Reference

LAWS: dict[str, tuple[str, str]] = {
    "lqr": ("controllers.laws.lqr", "LQR"),
    "pid": ("controllers.laws.pid", "CascadedPID"),
    "li-zhang": ("controllers.laws.li_zhang", "LiZhang"),
    "dao": ("controllers.laws.dao", "Dao"),
}
"""name -> (module, class); imported on use, so a broken law cannot stop the others."""


class ControlLaw(Protocol):
    name: str

    def control(self, x: np.ndarray, ref: Reference) -> tuple[float, float]: ...


class ControllerError(WiprigError, ValueError):
    """A controller that cannot be built: an unknown name, or parameters its law does not take."""


def make_law(name: str, plant_params: Mapping[str, Any], period: float, params: Mapping[str, Any] | None = None) -> ControlLaw:
    """The law `name`, with `params` as its keyword arguments, except `model`: plant
    parameters the law's model believes in, over `plant_params` (how a test gives a
    controller a 20 % wrong body mass without touching the plant)."""
    if name not in LAWS:
        raise ControllerError(f"unknown controller {name!r}; choose one of {sorted(LAWS)}")
    params = dict(params or {})
    model = {**plant_params, **params.pop("model", {})}
    module, cls = LAWS[name]
    return getattr(importlib.import_module(module), cls)(model, period=period, **params)
