"""Opening the CAN bus from configuration: the bus is configuration, never code.

`virtual` (python-can's in-process bus), `socketcan` on vcan0 or a real
adapter, or any other python-can interface: the same call, so the rig and the
controller never know which one they are on.
"""

from __future__ import annotations

from typing import Any, Protocol

import can

from can_dbc.errors import BusOpenError


class BusSettings(Protocol):
    """What opening a bus needs: the rig's `[bus]` table and a controller's own settings both have it."""

    interface: str
    channel: str
    bitrate: int


def open_bus(config: BusSettings, *, receive_ids: list[int] | None = None, simulated_time: bool = False) -> can.BusABC:
    """A python-can bus for `config`.

    `receive_ids`: only these standard IDs are received (kernel filters on
    SocketCAN, python-can's software filters elsewhere). `simulated_time`:
    on the virtual bus, frames keep the sender's timestamp (the rig stamps
    simulated time in lockstep), instead of the wall clock at sending.
    """
    kwargs: dict[str, Any] = {"interface": config.interface, "channel": config.channel, "receive_own_messages": False}
    if receive_ids is not None:
        kwargs["can_filters"] = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in receive_ids]
    if config.interface == "virtual":
        kwargs["preserve_timestamps"] = simulated_time
    elif config.interface != "socketcan":  # SocketCAN's bitrate belongs to `ip link`, not the socket
        kwargs["bitrate"] = config.bitrate
    try:
        return can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as e:
        raise BusOpenError(f"cannot open CAN bus interface={config.interface!r} channel={config.channel!r}: {e}") from e
