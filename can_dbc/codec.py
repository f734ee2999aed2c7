"""The rig's CAN database: every DBC in `can_dbc/`, loaded once, with a fast codec per message.

The DBC files are the single source of truth for IDs, layouts, scalings and
value tables. cantools reads them; for the hot path (a frame per drive per
control tick) each message is compiled once into a `struct` format plus a
per-signal scale/offset, derived from the DBC's start bit, length, byte order
and type, so nothing about a frame's layout is restated in Python.
"""

from __future__ import annotations

import functools
import re
import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import can
import cantools
from cantools.database.can import Database, Message, Signal

from can_dbc import DBC_DIR
from can_dbc.errors import DatabaseError


class Frame(can.Message):
    """A can.Message that is cheap to make and to copy.

    The rig sends thousands of frames per simulated second, and python-can's virtual
    bus deep-copies each one for each receiver. can.Message's checked constructor is
    most of that cost; a Frame fills the slots directly (`of` for a classic data
    frame, `as_received` for the frame a receiver gets, `__deepcopy__` for a copy, as
    deep as before: a new payload bytearray). `_SLOTS` pins the slots this relies on,
    so a python-can that adds one fails at import, not with a half-made frame.
    """

    __slots__ = ()
    _SLOTS = frozenset(
        {
            "timestamp",
            "arbitration_id",
            "is_extended_id",
            "is_remote_frame",
            "is_error_frame",
            "channel",
            "dlc",
            "data",
            "is_fd",
            "is_rx",
            "bitrate_switch",
            "error_state_indicator",
        }
    )

    @classmethod
    def of(cls, timestamp: float, arbitration_id: int, data: bytes) -> Frame:
        """A classic data frame with a standard ID, as can.Message(...) with those fields makes it."""
        f = object.__new__(cls)
        f.timestamp, f.arbitration_id, f.is_extended_id = timestamp, arbitration_id, False
        f.is_remote_frame = f.is_error_frame = f.is_fd = f.bitrate_switch = f.error_state_indicator = False
        f.is_rx, f.channel, f.data, f.dlc = True, None, bytearray(data), len(data)
        return f

    @classmethod
    def as_received(cls, msg: can.Message, timestamp: float, channel: object, is_rx: bool) -> Frame:
        """`msg` as a receiver sees it: a new Frame with its own timestamp, channel and direction,
        and `msg`'s payload itself, not a copy. A frame is never changed once sent (whoever changes
        one, a fault or the rig stamping its arrival time, makes a new one), so the sender and every
        receiver can share one payload."""
        f = object.__new__(cls)
        f.timestamp, f.channel, f.is_rx = timestamp, channel, is_rx
        f.arbitration_id, f.is_extended_id = msg.arbitration_id, msg.is_extended_id
        f.is_remote_frame, f.is_error_frame, f.dlc, f.data = msg.is_remote_frame, msg.is_error_frame, msg.dlc, msg.data
        f.is_fd, f.bitrate_switch, f.error_state_indicator = msg.is_fd, msg.bitrate_switch, msg.error_state_indicator
        return f

    def __deepcopy__(self, memo: dict | None) -> Frame:
        f = Frame.as_received(self, self.timestamp, self.channel, self.is_rx)
        f.data = bytearray(self.data)
        return f


_MESSAGE_SLOTS = {s for c in can.Message.__mro__ for s in getattr(c, "__slots__", ()) if s != "__weakref__"}
if _MESSAGE_SLOTS != Frame._SLOTS:
    raise ImportError(
        f"python-can's Message slots changed ({sorted(_MESSAGE_SLOTS ^ Frame._SLOTS)}): update rig.can_db.Frame"
    )


_INT_CODES = {8: "b", 16: "h", 32: "i", 64: "q"}  # lower case: signed, upper case: unsigned
_FLOAT_CODES = {32: "f", 64: "d"}


@dataclass(frozen=True)
class _BitField:
    """A signal that lives inside one byte of the payload (e.g. a 1-bit flag)."""

    index: int  # position in the message's signal order
    shift: int
    length: int
    signed: bool


class Codec:
    """Encode and decode one message with a `struct` format compiled from its DBC signals.

    It gives the same bytes and values as cantools (the same rounding and
    scaling) but, unlike a strict cantools encode, it saturates integer
    signals at their raw range instead of raising: a real sensor clips, it
    neither refuses to send nor wraps. Layouts it cannot compile (a multi-byte
    signal off a byte boundary, a bit field across two bytes, mixed byte
    orders) raise at start-up, not on the bus. The message must come from a
    strict cantools load, which guarantees that its signals neither overlap
    nor run past the DLC.
    """

    def __init__(self, message: Message) -> None:
        self.name: str = message.name
        self.frame_id: int = message.frame_id
        self.length: int = message.length
        self.signal_names: tuple[str, ...] = tuple(s.name for s in message.signals)
        self._scales = tuple((s.scale, s.offset) for s in message.signals)
        # per signal (scale, offset, is_float, raw low, raw high): what _to_raw needs
        self._conversions = tuple((s.scale, s.offset, s.is_float, *_raw_range(s)) for s in message.signals)
        # one slot per struct item: a signal index (a whole-byte field) or the bit fields of one byte
        self._slots: list[int | tuple[_BitField, ...]] = []
        self._struct = struct.Struct(self._compile(message))
        # the common case, one struct item per signal, decodes in a single comprehension
        self._items = (
            tuple((self.signal_names[i], *self._scales[i]) for i in self._slots)  # type: ignore[index]
            if all(isinstance(slot, int) for slot in self._slots)
            else None
        )
        # ... and encodes in one
        self._pack_items = (
            tuple((self.signal_names[i], self._conversions[i]) for i in self._slots)  # type: ignore[index]
            if self._items is not None
            else None
        )

    def _compile(self, message: Message) -> str:
        whole: dict[int, tuple[int, str]] = {}  # byte offset -> (signal index, struct code)
        bits: dict[int, list[_BitField]] = {}  # byte offset -> bit fields in it
        orders = set()
        for i, s in enumerate(message.signals):
            placed = _whole_field(s)
            if placed is not None:
                offset, code = placed
                whole[offset] = (i, code)
                if s.length > 8:
                    orders.add(s.byte_order)
            else:
                offset, shift = _bit_field(message, s)
                bits.setdefault(offset, []).append(_BitField(i, shift, s.length, s.is_signed))
        if len(orders) > 1:
            raise NotImplementedError(f"{message.name}: mixed byte orders are not supported by the fast codec")
        fmt = ">" if orders == {"big_endian"} else "<"
        position = 0  # signals do not overlap and fit the DLC: cantools' strict load checks that
        for offset in sorted(whole.keys() | bits.keys()):
            fmt += "x" * (offset - position)
            if offset in whole:
                index, code = whole[offset]
                self._slots.append(index)
            else:
                code = "B"
                self._slots.append(tuple(bits[offset]))
            fmt += code
            position = offset + struct.calcsize(fmt[0] + code)
        return fmt + "x" * (message.length - position)

    def encode(self, values: Mapping[str, float]) -> bytes:
        """The payload for `values` (physical units, every signal given)."""
        if self._pack_items is not None:
            return self._struct.pack(*[_to_raw(values[name], *conversion) for name, conversion in self._pack_items])
        raw = [_to_raw(values[name], *self._conversions[i]) for i, name in enumerate(self.signal_names)]
        packed = []
        for slot in self._slots:
            if isinstance(slot, int):
                packed.append(raw[slot])
            else:
                byte = 0
                for f in slot:
                    byte |= (int(raw[f.index]) & ((1 << f.length) - 1)) << f.shift
                packed.append(byte)
        return self._struct.pack(*packed)

    def decode(self, data: bytes | bytearray) -> dict[str, int | float]:
        """Physical values by signal name, as cantools' `decode(..., decode_choices=False)`."""
        if self._items is not None:
            return {
                name: r * scale + offset
                for (name, scale, offset), r in zip(self._items, self._struct.unpack_from(data), strict=True)
            }
        raw: list[int | float] = [0] * len(self.signal_names)
        for slot, value in zip(self._slots, self._struct.unpack_from(data), strict=True):
            if isinstance(slot, int):
                raw[slot] = value
            else:
                for f in slot:
                    r = (value >> f.shift) & ((1 << f.length) - 1)
                    raw[f.index] = r - (1 << f.length) if f.signed and r >> (f.length - 1) else r
        return {
            name: r * scale + offset
            for name, r, (scale, offset) in zip(self.signal_names, raw, self._scales, strict=True)
        }


def _to_raw(value: float, scale: float, offset: float, is_float: bool, low: int, high: int) -> int | float:
    """cantools' scaled-to-raw conversion ((value - offset) / scale, rounded unless float), then
    saturated at the raw range."""
    raw = (value - offset) / scale
    return raw if is_float else min(max(round(raw), low), high)


def _raw_range(s: Signal) -> tuple[int, int]:
    if s.is_signed:
        return -(1 << (s.length - 1)), (1 << (s.length - 1)) - 1
    return 0, (1 << s.length) - 1


def _whole_field(s: Signal) -> tuple[int, str] | None:
    """(byte offset, struct code) of a byte-aligned 8/16/32/64-bit signal, else None."""
    # DBC start bits: little endian names the LSB, big endian (Motorola) the MSB, so a
    # byte-aligned field starts at bit 0 of its first byte or at bit 7 of it respectively.
    aligned = s.start % 8 == (0 if s.byte_order == "little_endian" else 7)
    if not aligned or s.length not in _INT_CODES:
        return None
    if s.is_float:
        code = _FLOAT_CODES.get(s.length)
        if code is None:
            return None
    else:
        code = _INT_CODES[s.length] if s.is_signed else _INT_CODES[s.length].upper()
    return s.start // 8, code


def _bit_field(message: Message, s: Signal) -> tuple[int, int]:
    """(byte offset, shift) of a signal that fits inside one byte."""
    shift = s.start % 8 if s.byte_order == "little_endian" else s.start % 8 - s.length + 1
    if s.is_float or shift < 0 or shift + s.length > 8:
        raise NotImplementedError(f"{message.name}.{s.name}: layout not supported by the fast codec")
    return s.start // 8, shift


_HEARTBEAT = re.compile(r"Axis(\d+)_Heartbeat")
_DRIVE_SIDES = {"ODrive_L": "left", "ODrive_R": "right"}  # the DBC's node names (BU_)


class RigDatabase:
    """All messages of the rig, by name and by ID, across the DBC files.

    Names and IDs must be unique across the whole rig (a trace is decoded
    with all files at once), so a clash between files is an error at load.
    """

    def __init__(self, databases: Iterable[Database]) -> None:
        self.databases = tuple(databases)
        self._by_name: dict[str, Message] = {}
        self._by_id: dict[int, Message] = {}
        for db in self.databases:
            for m in db.messages:
                if m.name in self._by_name:
                    raise ValueError(f"message name {m.name} is defined twice")
                if m.frame_id in self._by_id:
                    raise ValueError(
                        f"frame ID 0x{m.frame_id:03X} is used by {self._by_id[m.frame_id].name} and {m.name}"
                    )
                self._by_name[m.name] = m
                self._by_id[m.frame_id] = m
        self._codecs = {name: Codec(m) for name, m in self._by_name.items()}

    @property
    def messages(self) -> list[Message]:
        return list(self._by_name.values())

    def drive_nodes(self) -> dict[str, int]:
        """The wheel drives' CANSimple node ids by side, {"left": 8, "right": 9}, read from the DBC:
        the node `ODrive_L` / `ODrive_R` that sends `Axis<node id>_Heartbeat`."""
        nodes: dict[str, int] = {}
        for m in self._by_name.values():
            match = _HEARTBEAT.fullmatch(m.name)
            if match and m.senders and m.senders[0] in _DRIVE_SIDES:
                nodes[_DRIVE_SIDES[m.senders[0]]] = int(match.group(1))
        if set(nodes) != set(_DRIVE_SIDES.values()):
            raise DatabaseError(
                f"the DBC names drive nodes for {sorted(nodes)}, not both {sorted(_DRIVE_SIDES.values())}"
            )
        return {side: nodes[side] for side in ("left", "right")}

    def message(self, name: str) -> Message:
        return self._by_name[name]

    def message_by_id(self, frame_id: int) -> Message:
        return self._by_id[frame_id]

    def codec(self, name: str) -> Codec:
        return self._codecs[name]

    def cycle_time(self, name: str) -> float | None:
        """The DBC's GenMsgCycleTime in seconds; None for an event frame."""
        ms = self._by_name[name].cycle_time
        return ms / 1000.0 if ms else None

    def choice(self, message: str, signal: str, label: str) -> int:
        """The raw value of a value-table entry (VAL_), e.g. Axis_State "IDLE"."""
        choices = self._by_name[message].get_signal_by_name(signal).choices or {}
        for value, text in choices.items():
            if str(text) == label:
                return int(value)
        raise KeyError(f"{message}.{signal} has no value {label!r}")


def load_database(directory: Path | None = None) -> RigDatabase:
    """Every `*.dbc` in `directory` (default: the rig's), loaded strictly."""
    files = sorted((directory or DBC_DIR).glob("*.dbc"))
    if not files:
        raise DatabaseError(f"no DBC files in {directory or DBC_DIR}")
    return RigDatabase(cantools.database.load_file(f, strict=True) for f in files)


@functools.cache
def rig_database() -> RigDatabase:
    """The rig's database, loaded once per process."""
    return load_database()
