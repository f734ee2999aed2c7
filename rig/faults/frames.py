"""Frame faults: what happens to the frames of one message between the devices and the controller.

A frame fault names its frames by `message` (a DBC name, a drive frame of both drives by its
profile's name such as "Get_Encoder_Estimates" or CiA 402's "TPDO2", one drive's such as
"CiA402_L_TPDO2", an ID, or "*"; `bus_frames` says which) and acts on them on the way to the
controller (tx) or to the drives (rx). The injector passes each frame through the frame
faults of its ID and direction in the order they were given (`on_frame`).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping
from typing import Annotated, ClassVar, Literal

import can
from pydantic import Field, NonNegativeFloat, PositiveInt

from can_dbc.codec import RigDatabase, rig_database
from rig.devices.base import Drive
from rig.devices.profiles import AXIS_MESSAGE, frame_profiles
from rig.faults.base import BaseFault, CanId, Run, Slot, copy_frame, did_you_mean

Probability = Annotated[float, Field(ge=0.0, le=1.0)]


class FrameFault(BaseFault):
    """Acts on the frames of `message`: a DBC name, a drive frame (both drives, or one), an ID,
    or "*". `direction`: "tx" (devices to controller), "rx" (controller to drives) or "both";
    default: from the DBC's sender ("*": both). Each matching frame in the window is affected
    with probability `p`, up to `count` frames in all."""

    TARGET: ClassVar[str | None] = "message"
    PAYLOAD: ClassVar[bool] = False  # changes the payload, so leaves remote frames alone

    message: str | CanId = "*"
    direction: Literal["tx", "rx", "both"] | None = None
    p: Probability = 1.0
    count: PositiveInt | None = None

    def prepare(self, slot: Slot, run: Run) -> None:
        slot.ids = message_ids(run, self.message)
        direction = self.direction or sender_direction(run, slot.ids)
        slot.directions = ("tx", "rx") if direction == "both" else (direction,)

    def profile_refusal(self, profile: str) -> str | None:
        """A message that names another drive profile's frames (Get_Encoder_Estimates on CiA 402)."""
        if not isinstance(self.message, str) or self.message == "*":
            return None
        profiles = frame_profiles(rig_database(), self.message)
        if profiles is None or profile in profiles:
            return None
        made_for = " or ".join(repr(p) for p in profiles)
        return f"message: {self.message!r} is a frame of drives.profile {made_for}, not of {profile!r}"

    def in_chain(self, slot: Slot, direction: str, arbitration_id: int) -> bool:
        return direction in slot.directions and (slot.ids is None or arbitration_id in slot.ids)

    def selected(self, slot: Slot, f: can.Message) -> bool:
        """Whether this fault hits this frame: its ID, its window, its count, its probability
        (a draw only for a frame that passed the rest)."""
        if slot.ids is not None and f.arbitration_id not in slot.ids:
            return False
        if not slot.within(f.timestamp) or (self.count is not None and slot.affected >= self.count):
            return False
        if self.PAYLOAD and f.is_remote_frame:
            return False
        return self.p >= 1.0 or slot.rng.random() < self.p

    def on_frame(self, slot: Slot, f: can.Message, direction: str, run: Run) -> list[can.Message]:
        """A selected frame becomes `hit`'s frames (counted), unless `hit` has nothing to change."""
        if not self.selected(slot, f):
            return [f]
        out = self.hit(slot, f, run)
        if out is None:
            return [f]
        slot.affected += 1
        return out

    def hit(self, slot: Slot, f: can.Message, run: Run) -> list[can.Message] | None:
        """What a selected frame becomes; None: this frame gives the fault nothing to change."""
        raise NotImplementedError


class Drop(FrameFault):
    """The frame never reaches the bus: p for random loss, count for a burst of N."""

    kind: Literal["drop"] = "drop"

    def hit(self, slot: Slot, f: can.Message, run: Run) -> list[can.Message]:
        return []


class Delay(FrameFault):
    """The frame leaves `delay` + U(0, jitter) later. keep_order: frames of one ID never overtake
    each other (a CAN controller's queue for an ID is FIFO), so later frames wait behind it."""

    kind: Literal["delay"] = "delay"
    delay: NonNegativeFloat  # [s]
    jitter: NonNegativeFloat = 0.0  # [s]
    keep_order: bool = True

    def on_frame(self, slot: Slot, f: can.Message, direction: str, run: Run) -> list[can.Message]:
        """memo: ID -> the latest time a frame of it leaves (keep_order)."""
        ts = f.timestamp
        if self.selected(slot, f):
            slot.affected += 1
            ts += self.delay + (slot.rng.uniform(0.0, self.jitter) if self.jitter else 0.0)
        if self.keep_order:
            ts = max(ts, slot.memo.get(f.arbitration_id, -math.inf))
            slot.memo[f.arbitration_id] = ts
        return [f if ts == f.timestamp else copy_frame(f, timestamp=ts)]


class Duplicate(FrameFault):
    """The frame is sent `copies` more times back to back (a retransmission after a lost ACK)."""

    kind: Literal["duplicate"] = "duplicate"
    copies: PositiveInt = 1

    def hit(self, slot: Slot, f: can.Message, run: Run) -> list[can.Message]:
        step = run.bus.frame_time(f)
        return [f, *(copy_frame(f, timestamp=f.timestamp + k * step) for k in range(1, self.copies + 1))]


class Reorder(FrameFault):
    """The frame is held and sent right after the next frame of the same ID (swap = "same_id")
    or of any ID (swap = "any"); one still held when the fault ends is sent then."""

    kind: Literal["reorder"] = "reorder"
    swap: Literal["same_id", "any"] = "same_id"

    def in_chain(self, slot: Slot, direction: str, arbitration_id: int) -> bool:
        """swap = "any": every frame of its directions releases the held one."""
        any_id = self.swap == "any" and direction in slot.directions
        return any_id or super().in_chain(slot, direction, arbitration_id)

    def on_frame(self, slot: Slot, f: can.Message, direction: str, run: Run) -> list[can.Message]:
        """memo["held"]: ID (None for swap = "any") -> (the held frame, its direction)."""
        held_frames = slot.memo.setdefault("held", {})
        key = f.arbitration_id if self.swap == "same_id" else None
        held = held_frames.pop(key, None)
        if held is not None:
            frame, _ = held
            return [f, copy_frame(frame, timestamp=f.timestamp + run.bus.frame_time(f))]
        if self.selected(slot, f):
            slot.affected += 1
            held_frames[key] = (f, direction)
            return []
        return [f]

    def on_end(self, slot: Slot, run: Run) -> None:
        """The frames still held go out at the end of the window."""
        super().on_end(slot, run)
        for frame, direction in slot.memo.pop("held", {}).values():
            frame.timestamp = slot.end
            if direction == "tx":
                run.bus.hold(frame)
            else:
                run.bus.rx_late.append(frame)


class PayloadFault(FrameFault):
    """Changes the payload (so leaves remote frames alone): a copy with `payload`'s bytes."""

    PAYLOAD: ClassVar[bool] = True

    def hit(self, slot: Slot, f: can.Message, run: Run) -> list[can.Message] | None:
        data = self.payload(slot, f, bytearray(f.data))
        return None if data is None else [copy_frame(f, data=data, dlc=len(data))]

    def payload(self, slot: Slot, f: can.Message, data: bytearray) -> bytearray | None:
        """The new payload (`data` may be changed in place); None: nothing to change."""
        raise NotImplementedError


class BitFlip(PayloadFault):
    """Exactly one payload bit is inverted: `bit` (0 = LSB of byte 0), or a random one."""

    kind: Literal["bitflip"] = "bitflip"
    bit: Annotated[int, Field(ge=0, le=63)] | None = None

    def payload(self, slot: Slot, f: can.Message, data: bytearray) -> bytearray | None:
        bit = self.bit if self.bit is not None else int(slot.rng.integers(8 * len(data))) if data else None
        if bit is None or bit >= 8 * len(data):
            return None
        data[bit // 8] ^= 1 << (bit % 8)
        return data


class Corrupt(PayloadFault):
    """One payload byte (`byte`, or a random one) takes `value`, or a random different value."""

    kind: Literal["corrupt"] = "corrupt"
    byte: Annotated[int, Field(ge=0, le=7)] | None = None
    value: Annotated[int, Field(ge=0, le=255)] | None = None

    def payload(self, slot: Slot, f: can.Message, data: bytearray) -> bytearray | None:
        byte = self.byte if self.byte is not None else int(slot.rng.integers(len(data))) if data else None
        if byte is None or byte >= len(data):
            return None
        data[byte] = self.value if self.value is not None else (data[byte] + int(slot.rng.integers(1, 256))) % 256
        return data


class Dlc(PayloadFault):
    """The frame is sent with `dlc` bytes: cut short, or padded with zeros."""

    kind: Literal["dlc"] = "dlc"
    dlc: Annotated[int, Field(ge=0, le=8)]

    def payload(self, slot: Slot, f: can.Message, data: bytearray) -> bytearray:
        return bytearray(bytes(data[: self.dlc]).ljust(self.dlc, b"\0"))


class Freeze(PayloadFault):
    """The frame repeats the last payload its ID carried before the fault started."""

    kind: Literal["freeze"] = "freeze"

    def on_frame(self, slot: Slot, f: can.Message, direction: str, run: Run) -> list[can.Message]:
        """memo: ID -> its last payload before the window."""
        if f.timestamp < slot.start and not f.is_remote_frame:
            slot.memo[f.arbitration_id] = bytes(f.data)
        return super().on_frame(slot, f, direction, run)

    def payload(self, slot: Slot, f: can.Message, data: bytearray) -> bytearray | None:
        frozen = slot.memo.get(f.arbitration_id)
        return None if frozen is None else bytearray(frozen)


# -- which frames a fault names -----------------------------------------------------------------------


def bus_frames(db: RigDatabase, drives: Mapping[str, Drive]) -> dict[str, frozenset[int]]:
    """Every name a frame fault may give on this run's bus, and the IDs it names: the DBC's
    messages other than the drives' (the IMU's), then each drive's frames by its profile's name
    (both drives: Get_Encoder_Estimates, TPDO2, reply) and by drive (the DBC's name where it
    describes the frame, Axis8_Get_Encoder_Estimates, else <node>_<name>: CiA402_L_TPDO2;
    none for an ID both drives share, CANopen's NMT and SYNC, MIT's reply). With no drives (a
    bare injector), the DBC's drives."""
    names: dict[str, set[int]] = {}
    for m in db.messages:
        axis = AXIS_MESSAGE.fullmatch(m.name)
        if axis is None or not drives:
            names[m.name] = {m.frame_id}
        if axis is not None and not drives:
            names.setdefault(axis.group(2), set()).add(m.frame_id)
    owners = Counter(i for d in drives.values() for i in set(d.frames.values()))
    for d in drives.values():
        for name, i in d.frames.items():
            names.setdefault(name, set()).add(i)
            if owners[i] == 1:
                names[_dbc_name(db, i, name) or f"{d.node}_{name}"] = {i}
    return {name: frozenset(ids) for name, ids in names.items()}


def _dbc_name(db: RigDatabase, frame_id: int, name: str) -> str | None:
    """The DBC's name of a drive's frame `name`, if the DBC describes it (Axis8_<name>)."""
    try:
        message = db.message_by_id(frame_id).name
    except KeyError:
        return None
    return message if message.endswith("_" + name) else None


def message_ids(run: Run, selector: str | int) -> frozenset[int] | None:
    """The IDs a message selector names on this run's bus (`bus_frames`): a name, an ID, "*"
    (None: every frame). A frame of another drive profile than the run's is refused, naming it."""
    if selector == "*":
        return None
    frames = bus_frames(run.db, run.drives)
    if isinstance(selector, int):
        if not any(selector in ids for ids in frames.values()):
            raise ValueError(f"message: no frame with ID 0x{selector:03X} on this run's bus (the IMU's or its drives')")
        return frozenset({selector})
    if selector in frames:
        return frames[selector]
    profiles = frame_profiles(run.db, selector)
    if profiles is not None:
        made_for = " or ".join(repr(p) for p in profiles)
        raise ValueError(f"message: {selector!r} is a frame of drives.profile {made_for}, not of this run's drives")
    raise ValueError(
        f"message: no frame {selector!r} on this run's bus (the IMU's or its drives'){did_you_mean(selector, frames)}"
    )


def sender_direction(run: Run, ids: frozenset[int] | None) -> str:
    """tx for frames the devices send, rx for the controller's (by the DBC's sender, else by
    whether a drive takes it), both for a mix or "*"."""
    if ids is None:
        return "both"
    kinds = {_direction(run, i) for i in ids}
    return kinds.pop() if len(kinds) == 1 else "both"


def _direction(run: Run, frame_id: int) -> str:
    try:
        return "rx" if "Controller" in run.db.message_by_id(frame_id).senders else "tx"
    except KeyError:
        return "rx" if any(frame_id in d.rx_ids for d in run.drives.values()) else "tx"
