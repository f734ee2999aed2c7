"""Bus faults (babble, bus_off, interface_down) and the bus time they need.

Their events use the FMI-LS-BUS CAN vocabulary (Status: ERROR_ACTIVE, ERROR_PASSIVE,
BUS_OFF; Bus Error codes: BIT_ERROR, BIT_STUFFING_ERROR, FORM_ERROR, CRC_ERROR, ACK_ERROR),
and bus-off's error frames are python-can error frames laid out as SocketCAN reports them
(linux/can/error.h).

Babble and bus time. The rig does not model arbitration between its own frames (its load
stays under 50 %). While a babbling node floods the bus the injector does: the bus is one
resource with non-preemptive priority arbitration, the babbler's ID wins every arbitration
it takes part in, every other frame (the rig's and the controller's) waits until the bus is
idle with no babble frame pending, and each frame occupies its worst-case stuffed bit time
(`can_dbc.timing.frame_bits`) at the bitrate. A frame's timestamp becomes the time it starts on the
bus, so the added latency shows in the log, in the metrics' per-ID periods and in what the
controller receives; the flood's own frames count in the bus load. A flood at the bus
capacity starves every other frame until it ends, which is why such a flood must end.
"""

from __future__ import annotations

import heapq
import itertools
import math
from typing import Annotated, ClassVar, Literal

import can
from pydantic import Field, PositiveFloat

from can_dbc.codec import Frame
from can_dbc.timing import frame_bits
from rig.faults.base import EPS, BaseFault, CanId, Run, Slot

# FMI-LS-BUS Bus Error codes, by the short names the `bus_off` fault takes.
BUS_ERRORS = {
    "bit": "BIT_ERROR",
    "stuff": "BIT_STUFFING_ERROR",
    "form": "FORM_ERROR",
    "crc": "CRC_ERROR",
    "ack": "ACK_ERROR",
}
# SocketCAN error frames (linux/can/error.h): class bits in the ID, details in data[1..3].
CAN_ERR_CRTL, CAN_ERR_PROT, CAN_ERR_ACK, CAN_ERR_BUSOFF, CAN_ERR_RESTARTED = 0x04, 0x08, 0x20, 0x40, 0x100
CAN_ERR_CRTL_TX_PASSIVE, CAN_ERR_CRTL_ACTIVE, CAN_ERR_PROT_TX = 0x20, 0x40, 0x80
_PROT_TYPE = {"bit": 0x01, "form": 0x02, "stuff": 0x04, "crc": 0x00, "ack": 0x00}  # data[2]
_PROT_LOCATION = {"bit": 0x00, "form": 0x00, "stuff": 0x00, "crc": 0x08, "ack": 0x19}  # data[3]: CRC sequence, ACK slot


class Bus:
    """The bus as the faults shape it: the frames held for their time on it (delayed frames,
    the flood, error frames), the faults that take it down, and the babble's bus time."""

    def __init__(self, bitrate: float, down: list[Slot], babble: list[Slot]) -> None:
        self.bitrate = bitrate
        self.down = down  # faults with `silences`
        self.babble = babble  # faults with `flood`
        self.held: list[tuple[float, int, can.Message]] = []  # heap: (time on the bus, arrival, frame)
        self.rx_late: list[can.Message] = []  # rx frames released by a reorder that ended, for the next rx
        self.free = -math.inf  # the babble's bus model: when the last frame on the bus ends
        self._arrivals = itertools.count()

    def is_down(self, t: float) -> bool:
        """Whether a fault keeps every frame off the bus at t (counted by the first that does)."""
        for s in self.down:
            if s.fault.silences(s, t):
                s.affected += 1
                return True
        return False

    def hold(self, frame: can.Message) -> None:
        """Keep a frame until its timestamp comes (`release`)."""
        heapq.heappush(self.held, (frame.timestamp, next(self._arrivals), frame))

    def release(self, t: float) -> list[can.Message]:
        """The held frames whose time has come by t, in time order; those due while the bus is
        down are lost, error frames are not (they report the bus going down)."""
        out = []
        while self.held and self.held[0][0] <= t + EPS:
            ts, _, f = heapq.heappop(self.held)
            if f.is_error_frame or not self.is_down(ts):
                out.append(f)
        return out

    def frame_time(self, f: can.Message) -> float:
        """[s] the frame's worst-case stuffed bit time at the bitrate."""
        return frame_bits(f.dlc, f.is_remote_frame, f.is_error_frame, f.is_extended_id) / self.bitrate

    def arbitrate(self, f: can.Message) -> None:
        """Move the frame to when it wins the bus against a babbling node (see the module doc)."""
        if not self.babble or f.is_error_frame:
            return
        ts = f.timestamp
        if ts >= self.free and not any(s.within(ts) for s in self.babble):
            return
        start = max(ts, self.free)
        for s in self.babble:
            start = s.fault.flood(s, start, True, self)
        f.timestamp = start
        self.free = start + self.frame_time(f)

    def flood_until(self, t: float) -> None:
        """The babble frames ready by t, on the bus (once a step, when nothing else waits)."""
        for s in self.babble:
            s.fault.flood(s, t, False, self)


class Babble(BaseFault):
    """A babbling node floods the bus with one (high-priority) ID at `rate` frames/s."""

    TARGET: ClassVar[str | None] = "id"
    kind: Literal["babble"] = "babble"
    id: CanId = 0x001
    rate: PositiveFloat  # [frames/s]
    dlc: Annotated[int, Field(ge=0, le=8)] = 8

    def prepare(self, slot: Slot, run: Run) -> None:
        capacity = run.bitrate / frame_bits(self.dlc)
        if self.rate >= capacity and self.end == math.inf:
            raise ValueError(
                f"rate: {self.rate:g} frames/s fills the {run.bitrate:g} bit/s bus (at most "
                f"{capacity:.0f} frames/s): a flood that starves the bus must end (t_end or duration)"
            )

    def flood(self, slot: Slot, limit: float, grow: bool, bus: Bus) -> float:
        """Put on the bus the babble frames ready by `limit`; with `grow`, also those that become
        ready while they keep the bus busy (they win over the frame waiting at `limit`).
        memo["k"]: how many of its frames were ready so far."""
        k = slot.memo.get("k", 0)
        length = frame_bits(self.dlc) / bus.bitrate
        while (ready := slot.start + k / self.rate) <= limit and ready < slot.end:
            start = max(ready, bus.free)
            k += 1
            if bus.is_down(start):
                continue
            bus.hold(
                Frame(timestamp=start, arbitration_id=self.id, is_extended_id=False, dlc=self.dlc, data=bytes(self.dlc))
            )
            slot.affected += 1
            bus.free = start + length
            if grow:
                limit = max(limit, bus.free)
        slot.memo["k"] = k
        return limit

    def on_end(self, slot: Slot, run: Run) -> None:
        """The flood's last frames first, so that its count is complete."""
        self.flood(slot, slot.end, False, run.bus)
        super().on_end(slot, run)


class BusDown(BaseFault):
    """Takes the rig's CAN interface off the bus: no frame either way in the window."""

    def silences(self, slot: Slot, t: float) -> bool:
        return slot.within(t)


class BusOff(BusDown):
    """The rig's CAN interface goes bus-off after a run of `error` bus errors: no frame either
    way in the window; an error frame at its start (error class, passive, bus-off) and at its
    end (restarted, error-active)."""

    TARGET: ClassVar[str | None] = "error"
    kind: Literal["bus_off"] = "bus_off"
    error: Literal["bit", "stuff", "form", "crc", "ack"] = "bit"

    def on_start(self, slot: Slot, run: Run) -> None:
        super().on_start(slot, run)
        code, t = self.error, slot.start
        run.emit(t, slot, "can_bus_error", error_code=BUS_ERRORS[code], error_flag="PRIMARY_ERROR_FLAG", is_sender=True)
        run.emit(t, slot, "can_status", status="ERROR_PASSIVE")
        run.emit(t, slot, "can_status", status="BUS_OFF")
        error_class = CAN_ERR_PROT | CAN_ERR_BUSOFF | CAN_ERR_CRTL | (CAN_ERR_ACK if code == "ack" else 0)
        data = [0, CAN_ERR_CRTL_TX_PASSIVE, _PROT_TYPE[code] | CAN_ERR_PROT_TX, _PROT_LOCATION[code], 0, 0, 0, 0]
        run.bus.hold(error_frame(t, error_class, data))

    def on_end(self, slot: Slot, run: Run) -> None:
        super().on_end(slot, run)
        run.emit(slot.end, slot, "can_status", status="ERROR_ACTIVE")
        restarted = [0, CAN_ERR_CRTL_ACTIVE, 0, 0, 0, 0, 0, 0]
        run.bus.hold(error_frame(slot.end, CAN_ERR_RESTARTED | CAN_ERR_CRTL, restarted))


class InterfaceDown(BusDown):
    """The rig's CAN interface is down: no frame either way, and no error frame (a downed
    interface reports nothing on the bus)."""

    kind: Literal["interface_down"] = "interface_down"


def error_frame(t: float, error_class: int, data: list[int]) -> Frame:
    """A SocketCAN error frame: the error class in the ID, the details in the data."""
    return Frame(
        timestamp=t, arbitration_id=error_class, is_extended_id=False, is_error_frame=True, dlc=8, data=bytes(data)
    )
