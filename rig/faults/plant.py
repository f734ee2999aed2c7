"""Plant events: what the floor and the load do to the robot (ice, push, payload, slope).

Through the FMU's tunable parameters (`parameters`) and its disturbance inputs (`disturb`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Annotated, ClassVar, Literal

from pydantic import Field, NonNegativeFloat, PositiveFloat, model_validator

from rig.faults.base import BaseFault, Run


class PlantFault(BaseFault):
    """Acts on the plant."""

    def sources(self, run: Run) -> tuple[str, ...]:
        return ("plant",)


class Ice(PlantFault):
    """An ice patch: the FMU's tunable friction coefficients, set together (the FMU checks
    mu_kinetic <= mu_static), restored at the end. Overlapping patches: the latest wins."""

    kind: Literal["ice"] = "ice"
    mu_static: NonNegativeFloat
    mu_kinetic: NonNegativeFloat

    @model_validator(mode="after")
    def _kinetic_below_static(self) -> Ice:
        if self.mu_kinetic > self.mu_static:
            raise ValueError(f"mu_kinetic: must not exceed mu_static ({self.mu_static})")
        return self

    def parameters(self) -> dict[str, float]:
        return {"mu_static": self.mu_static, "mu_kinetic": self.mu_kinetic}


class Push(PlantFault):
    """A push: a forward force at the hubs (split equally), a pitch torque on the body and/or a
    lateral force at the axle, for the window (a pulse, so it must end)."""

    WITHOUT_END: ClassVar[Literal["forever", "instant", "required"]] = "required"
    kind: Literal["push"] = "push"
    force: float = 0.0  # [N] forward
    torque: float = 0.0  # [N.m] on the pitch, positive tilts forward
    lateral: float = 0.0  # [N] left positive

    @model_validator(mode="after")
    def _pushes(self) -> Push:
        if not (self.force or self.torque or self.lateral):
            raise ValueError("force: a push needs a force, a torque or a lateral force")
        return self

    def disturb(self, u: dict[str, float], y: Mapping[str, float], plant: Mapping[str, float | bool]) -> None:
        u["F_dist_L"] += self.force / 2
        u["F_dist_R"] += self.force / 2
        u["tau_dist_pitch"] += self.torque
        u["F_dist_lat"] += self.lateral


class Payload(PlantFault):
    """A payload of `mass` on the body, `height` above the axle along the body axis and `offset`
    ahead of it: its weight's moment about the axle, m g (height sin(alpha) + offset cos(alpha)),
    on tau_dist_pitch. An approximation: its mass and inertia are not added to the plant (the
    FMU's masses are fixed parameters), nor its weight to the wheels' normal force."""

    kind: Literal["payload"] = "payload"
    mass: PositiveFloat  # [kg]
    height: float  # [m]
    offset: float = 0.0  # [m]

    def disturb(self, u: dict[str, float], y: Mapping[str, float], plant: Mapping[str, float | bool]) -> None:
        alpha, g = y["alpha"], float(plant["g"])
        u["tau_dist_pitch"] += self.mass * g * (self.height * math.sin(alpha) + self.offset * math.cos(alpha))


class Slope(PlantFault):
    """A slope of `angle` (positive: uphill ahead), as the downhill weight component
    m_total g sin(angle) on the hubs (F_dist_L and F_dist_R, half each). An approximation:
    gravity stays vertical to the plant, so the body's upright is not tilted, the normal force
    keeps its cos(angle) = 1 and the IMU's accelerometer does not see the slope."""

    kind: Literal["slope"] = "slope"
    angle: Annotated[float, Field(gt=-math.pi / 2, lt=math.pi / 2)]  # [rad]

    def disturb(self, u: dict[str, float], y: Mapping[str, float], plant: Mapping[str, float | bool]) -> None:
        m_total = float(plant["m_body"]) + float(plant["m_chassis"]) + 2 * float(plant["m_wheel"])
        g = float(plant["g"])
        u["F_dist_L"] -= m_total * g * math.sin(self.angle) / 2
        u["F_dist_R"] -= m_total * g * math.sin(self.angle) / 2
