"""Opening the CAN bus from configuration: the bus is configuration, never code.

`inproc` (the rig's in-process bus, `can_dbc.inproc`), `virtual` (python-can's),
`socketcan` on vcan0 or a real adapter, or any other python-can interface: the
same call, so the rig and the controller never know which one they are on.
"""

from __future__ import annotations

from typing import Any, Protocol

import can

from can_dbc.errors import BusOpenError
from can_dbc.inproc import INTERFACE as INPROC

IN_PROCESS = frozenset({INPROC, "virtual"})
"""The interfaces whose bus lives inside one process: no other process reaches it, and a
channel is a name in this process only. `in_process` is the one place that knows them."""


def in_process(interface: str) -> bool:
    """Whether a bus of `interface` exists only in this process (a controller started as a
    process of its own cannot join it; two runs in one process must take different channels)."""
    return interface in IN_PROCESS


class BusSettings(Protocol):
    """What opening a bus needs: the rig's `[bus]` table and a controller's own settings both have it."""

    interface: str
    channel: str
    bitrate: int


def open_bus(config: BusSettings, *, receive_ids: list[int] | None = None, simulated_time: bool = False) -> can.BusABC:
    """A python-can bus for `config`.

    `receive_ids`: only these standard IDs are received (kernel filters on
    SocketCAN, python-can's software filters elsewhere). `simulated_time`:
    on an in-process bus, frames keep the sender's timestamp (the rig stamps
    simulated time in lockstep), instead of the wall clock at sending.
    """
    kwargs: dict[str, Any] = {"interface": config.interface, "channel": config.channel, "receive_own_messages": False}
    if receive_ids is not None:
        kwargs["can_filters"] = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in receive_ids]
    if in_process(config.interface):
        kwargs["preserve_timestamps"] = simulated_time
    elif config.interface != "socketcan":  # SocketCAN's bitrate belongs to `ip link`, not the socket
        kwargs["bitrate"] = config.bitrate
    try:
        return can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as e:
        hint = (
            " (python-can does not know it: reinstall wiprig, `pip install -e .`, to register its entry point)"
            if config.interface == INPROC and INPROC not in can.VALID_INTERFACES
            else ""
        )
        raise BusOpenError(
            f"cannot open CAN bus interface={config.interface!r} channel={config.channel!r}: {e}{hint}"
        ) from e
