"""What the master and the faults may use of an emulated device, and nothing more.

A device is pure logic on the bus: it takes the frames addressed to it (`rx_ids`,
`on_frame`), and from what it senses of the plant it emits the frames that fell due on
its own clock (`update`). What it senses differs by kind (a drive its wheel, the IMU the
body), so `update` is declared by each kind's interface, with its own arguments; so is
what it gives the plant (a drive: its torque; the IMU gives nothing). The faults act on a
device only through the operations declared here, which is what keeps a device's
internals its own.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from typing import Any, Protocol

import can


class Device(Protocol):
    """A device on the rig's bus."""

    node: str  # its DBC node (the sender of its frames): the source of its events, what faults name

    @property
    def rx_ids(self) -> frozenset[int]:
        """The IDs of every frame it takes from the bus (commands, and polls of its own frames)."""
        ...

    def on_frame(self, msg: can.Message, t: float) -> list[can.Message]:
        """Handle a frame received at time t; return the answers to send at once."""
        ...


class Drive(Device, Protocol):
    """A wheel drive: senses its wheel, gives the plant a torque, and can be made to fail."""

    events: list[tuple[float, str, dict[str, Any]]]  # (time, name, details), for the run's record
    counters: Counter[str]  # what it handled and refused, for the run's summary ("watchdog": trips, "arms", "disarms")
    state: int  # its profile's state number (ODrive: Axis_State, a DBC value; MIT: rest 0, motor mode 1)
    active_errors: int  # error bits latched (ODrive: Axis_Error, DBC values; MIT: the rig's own, see mit.py)
    watchdog_timeout: float | None  # [s]; None or 0: no watchdog
    current_limit: float  # [A]
    bus_voltage: float  # [V] of its DC bus

    @property
    def armed(self) -> bool:
        """Whether it is in closed-loop control (it may give torque)."""
        ...

    @property
    def torque(self) -> float:
        """What it gives the plant: the torque on its wheel now [N.m], positive forward."""
        ...

    @property
    def command_ids(self) -> frozenset[int]:
        """The IDs of the frames that carry the controller's torque command: in lockstep the rig
        waits for one of each drive's after every IMU sample."""
        ...

    def update(self, t: float, phi: float, phi_dot: float) -> list[can.Message]:
        """Advance to t with its wheel's angle [rad] and rate [rad/s] relative to the body;
        return the cyclic frames due since the last call."""
        ...

    @property
    def frames(self) -> dict[str, int]:
        """Every frame it sends or takes, by its profile's name (ODrive: the CANSimple commands;
        MIT: command, reply; CiA 402: the CANopen services), and its ID: what frame faults name."""
        ...

    def frame_id(self, command: str) -> int:
        """The ID of its frame `command`, by its profile's name (ODrive: a CANSimple command, e.g. "Estop")."""
        ...

    def axis_error(self, name: str) -> int:
        """The Axis_Error bit the DBC names `name` (e.g. "DC_BUS_UNDER_VOLTAGE")."""
        ...

    def disarm(self, t: float, error: int, event: str) -> None:
        """Drop to IDLE at t, latching `error` (Axis_Error bits, 0 for none) until Clear_Errors;
        `event` names it in `events`."""
        ...

    def force_watchdog(self) -> float | None:
        """Make its watchdog expire at its next check while armed (through its own watchdog
        path); return the timeout it had, for `watchdog_timeout` to be given back."""
        ...


class Imu(Device, Protocol):
    """An inertial measurement unit: senses the body, gives the plant nothing."""

    next_sample: float  # [s] when its next sample falls due: before it, `update` has nothing to do

    def update(
        self, t: float, theta: float, alpha: float, gyro: Sequence[float], accel: Sequence[float]
    ) -> list[can.Message]:
        """The frames of the samples due up to t, from the body's heading and tilt [rad], its
        rate [rad/s] x3 and its specific force [m/s^2] x3."""
        ...
