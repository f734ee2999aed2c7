"""`inproc`: the rig's own in-process CAN bus, a python-can interface.

It is registered through python-can's `can.interface` entry point (pyproject.toml), so
`can.Bus(interface="inproc", channel=...)` opens it and a controller's code is the same on it,
on `virtual`, on vcan and on hardware. Every bus opened on one channel in this process hears
the frames each other one sends, as on python-can's `virtual` bus, which it replaces as the
default of in-process runs because of what `virtual` does per frame: a deep copy for each
receiver and a `queue.Queue` (a Python lock and condition) per put and per get.

Here a sent frame is made once into the frame the receivers see (`Frame.as_received`: the
channel's name, `is_rx`, the timestamp; the sender's payload itself, not a copy), and that one
object goes into each other bus's `queue.SimpleQueue` (C, no Python-level lock). This is safe
because a frame is never changed once sent: whoever changes one (a fault, the rig stamping
its arrival time) makes a new one. A sender must not reuse a payload bytearray it has sent.

What a controller can see is python-can's `virtual`, checked side by side in
tests/test_inproc_bus.py: `recv(timeout)` (None waits forever, 0 polls), software
`can_filters` (BusABC's `recv` applies them to what `_recv_internal` returns),
`receive_own_messages` (the own copy has `is_rx` False), `preserve_timestamps` (otherwise the
wall clock at sending), `state` (always ACTIVE, as python-can's default), no `fileno` (so
`can.Notifier` reads in a thread), and `send` or `recv` on a shut-down bus raising
`CanOperationError`. One difference: a `recv` blocked in another thread when the bus shuts
down raises at once, where `virtual` waits out its timeout (forever, for None). The queues
are unbounded, so `send` never waits and its `timeout` is not used (as `virtual`'s default
`rx_queue_size=0`).

Why SimpleQueue: measured in the lockstep pattern (three frames sent, then polled until
empty), a `collections.deque` polls about 0.15 us a step faster, but blocking on it needs a
`threading.Condition`, whose wake-up takes twice as long (about 11 us against 6 us a round
trip between two threads); 0.15 us is noise beside a step's tens of microseconds, and the
SimpleQueue needs no wake-up protocol of its own.
"""

from __future__ import annotations

import queue
import threading
import time
from typing import Any

import can

from can_dbc.codec import Frame

INTERFACE = "inproc"
"""Its python-can interface name (the entry point in pyproject.toml): it says what the bus is, one
inside this process, rather than whose; and it is not `wiprig`, the default channel's name."""

_Queue = queue.SimpleQueue[can.Message | None]  # None: the bus was shut down (wakes a blocked recv)


class _Channel:
    """The receive queues of the buses open on one channel. The tuple is replaced, never
    changed, when a bus opens or shuts down, so that a sender walks it without a lock."""

    def __init__(self) -> None:
        self.queues: tuple[_Queue, ...] = ()


_channels: dict[Any, _Channel] = {}
_channels_lock = threading.Lock()  # opening and shutting down only


class InProcessBus(can.BusABC):
    """One node's connection to the in-process channel `channel` (any hashable name)."""

    def __init__(
        self,
        channel: Any = "channel-0",
        receive_own_messages: bool = False,
        preserve_timestamps: bool = False,
        protocol: can.CanProtocol = can.CanProtocol.CAN_20,
        **kwargs: Any,
    ) -> None:
        """`preserve_timestamps`: frames keep the sender's timestamp (the rig stamps simulated
        time in lockstep) instead of the wall clock at sending. `protocol` is reported, not
        enforced (CAN FD frames pass either way), as on `virtual`. Other keyword arguments
        (`bitrate`, `can_filters`, ...) go to BusABC, which applies the filters."""
        super().__init__(channel=channel, **kwargs)
        self.channel_id = channel
        self.channel_info = f"wiprig in-process bus channel {channel}"
        self.receive_own_messages = receive_own_messages
        self.preserve_timestamps = preserve_timestamps
        self._can_protocol = protocol
        self._queue: _Queue = queue.SimpleQueue()
        with _channels_lock:
            self._channel = _channels.setdefault(channel, _Channel())
            self._channel.queues = (*self._channel.queues, self._queue)
        self._open = True

    def _check_open(self) -> None:
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """`msg` to every other bus on the channel (and back to this one with
        `receive_own_messages`), as one shared frame; `msg` itself is left as it was."""
        self._check_open()
        timestamp = msg.timestamp if self.preserve_timestamps else time.time()
        delivered = Frame.as_received(msg, timestamp, self.channel_id, is_rx=True)
        own = self._queue
        for q in self._channel.queues:
            if q is not own:
                q.put(delivered)
            elif self.receive_own_messages:
                q.put(Frame.as_received(msg, timestamp, self.channel_id, is_rx=False))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        """The next frame, unfiltered (BusABC.recv filters it); None when `timeout` passes."""
        self._check_open()
        q = self._queue
        if timeout == 0 and q.empty():  # the lockstep poll finding nothing: no exception raised
            return None, False
        try:
            msg = q.get_nowait() if timeout == 0 else q.get(timeout=timeout)
        except queue.Empty:  # timed out (or another thread took the frame between empty and get)
            return None, False
        if msg is None:  # shut down while this call waited: wake the next waiter too
            q.put(None)
            self._check_open()
        return msg, False

    def shutdown(self) -> None:
        """Leave the channel (frames sent from now on do not reach this bus) and wake any
        `recv` waiting on it in another thread; a channel with no bus left is forgotten."""
        super().shutdown()
        if not self._open:
            return
        self._open = False
        with _channels_lock:
            self._channel.queues = tuple(q for q in self._channel.queues if q is not self._queue)
            if not self._channel.queues and _channels.get(self.channel_id) is self._channel:
                del _channels[self.channel_id]
        self._queue.put(None)
