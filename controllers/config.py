"""What a controller node is told before it starts, and the node built from it.

`NodeConfig` is what a robot's software would know: which law, its
parameters and the plant model it believes in, the control and IMU rates, the
drives' torque limit and the reference to track. It is read from a resolved
scenario document (every value explicit: what `wiprig scenario NAME` prints,
or the `scenario.toml` of a run record), as plain data, so this package never
needs the rig's scenario schema.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import can

from controllers.drives import torque_limit
from controllers.laws import ControllerError, make_law
from controllers.node import ControllerNode
from controllers.reference import ReferenceProfile

# The first line of a resolved scenario (every value explicit, as the rig writes it into a run
# record and for a controller process): such a file the node reads itself, without asking the rig.
RESOLVED_HEADER = "# Resolved scenario: every value this run used. Load it again as a scenario file.\n"


@dataclass(frozen=True)
class NodeConfig:
    law: str
    plant: Mapping[str, Any]
    rate_hz: float
    imu_rate_hz: float
    torque_limit: float
    reference: ReferenceProfile
    params: Mapping[str, Any] = field(default_factory=dict)
    drives: Mapping[str, Any] = field(default_factory=lambda: {"profile": "odrive"})
    """The resolved `[drives]` table: its profile picks the node's drive adapter."""
    stop_sending_at: float | None = None
    lockstep_timeout: float | None = None
    """Set when the rig runs in lockstep: its wall-clock wait for this node [s]. A node in its own
    process then judges stale input by this, not by IMU periods: a lockstep rig's time is
    simulated, and on a machine slower than real time every sample would look late."""

    @classmethod
    def from_scenario(cls, doc: Mapping[str, Any], law: str | None = None) -> NodeConfig:
        """From a resolved scenario document (`scenario.model_dump()`, or a resolved TOML read
        with tomllib); `law` overrides its `[controller] name`. A missing field is an error naming it."""
        try:
            plant, controller, ref = doc["plant"], doc["controller"], doc["reference"]
            drives = doc["drives"]
            return cls(
                law=law or controller["name"],
                plant=dict(plant),
                rate_hz=controller["rate_hz"],
                imu_rate_hz=doc["imu"]["rate_hz"],
                torque_limit=torque_limit(drives),
                reference=ReferenceProfile.from_table(ref, plant["theta_0"]),
                params=dict(controller.get("params", {})),
                stop_sending_at=controller.get("stop_sending_at"),
                lockstep_timeout=doc["rig"]["lockstep_timeout"] if doc["rig"]["mode"] == "lockstep" else None,
                drives=dict(drives),
            )
        except KeyError as e:
            raise ControllerError(f"scenario document has no field {e.args[0]!r}: give a resolved scenario") from None


def build_node(config: NodeConfig, bus: can.BusABC, telemetry: Any = None) -> ControllerNode:
    """The controller node for `config` on `bus`; `telemetry` receives the law's internals."""
    period = 1.0 / config.rate_hz
    law = make_law(config.law, config.plant, period, config.params)
    return ControllerNode(
        law,
        bus,
        r_wheel=config.plant["r_wheel"],
        reference=config.reference.at,
        imu_period=1.0 / config.imu_rate_hz,
        every=max(1, round(config.imu_rate_hz / config.rate_hz)),
        torque_limit=config.torque_limit,
        stop_sending_at=config.stop_sending_at,
        telemetry=telemetry,
        drives=config.drives,
    )
