"""The MIT mini-cheetah CAN frame, shared by CubeMars AK, Damiao DM, RobStride and others.

It is not a DBC: its 12-bit fields straddle bytes, its special frames (enter, exit, zero)
share the command's ID and are told apart by their payload, and each vendor scales the same
bits to its own ranges. So the layout lives here, as pure functions, and the ranges are a
parameter (`MitRanges`), never a constant of the code.

Command (8 bytes, to the motor's ID), big-endian bit fields:
    p_des 16 | v_des 12 | kp 12 | kd 12 | t_ff 12
Reply (6 bytes, to the master's ID):
    motor id 8 | p 16 | v 12 | t 12
Special frames: FF FF FF FF FF FF FF FC enter motor mode, ...FD exit, ...FE set zero.

A value maps linearly onto the field's unsigned range, min -> 0 and max -> 2^bits - 1,
clamped first (the firmware's `float_to_uint`). Packing rounds to the nearest step (the C
firmware truncates; rounding makes the edges and the round trip exact), so a value survives a
round trip to within half a step. Zero falls between two steps: 0 N m is sent as the nearest
step, as on the real motors.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from can_dbc.errors import FrameError

COMMAND_LENGTH = 8
REPLY_LENGTH = 6
SPECIAL_FRAMES: dict[str, bytes] = {
    "enter": bytes([0xFF] * 7 + [0xFC]),
    "exit": bytes([0xFF] * 7 + [0xFD]),
    "zero": bytes([0xFF] * 7 + [0xFE]),
}
Special = Literal["enter", "exit", "zero"]
_SPECIAL_BY_PAYLOAD = {payload: name for name, payload in SPECIAL_FRAMES.items()}


@dataclass(frozen=True)
class MitRanges:
    """A vendor's scaling: p, v and t span [-max, max], kp and kd [0, max].

    The defaults are CubeMars AK80-9's MIT mode (position [rad], velocity [rad/s],
    torque [N m], kp [N m/rad], kd [N m s/rad]); other motors differ, so a scenario names its own.
    """

    p_max: float = 12.5
    v_max: float = 50.0
    kp_max: float = 500.0
    kd_max: float = 5.0
    t_max: float = 18.0

    def __post_init__(self) -> None:
        for name in ("p_max", "v_max", "kp_max", "kd_max", "t_max"):
            if not getattr(self, name) > 0:
                raise FrameError(f"MIT ranges: {name} must be positive, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class MitCommand:
    """What one command frame asks: torque = kp (p_des - p) + kd (v_des - v) + t_ff."""

    p_des: float = 0.0
    v_des: float = 0.0
    kp: float = 0.0
    kd: float = 0.0
    t_ff: float = 0.0


@dataclass(frozen=True)
class MitReply:
    """What one reply frame reports: the motor's id, position, velocity and torque."""

    motor_id: int
    p: float
    v: float
    t: float


def to_uint(x: float, low: float, high: float, bits: int) -> int:
    """x clamped to [low, high] and mapped onto 0 .. 2^bits - 1 (nearest step)."""
    steps = (1 << bits) - 1
    x = min(max(x, low), high)
    return round((x - low) * steps / (high - low))


def from_uint(raw: int, low: float, high: float, bits: int) -> float:
    """The value of a field's raw integer (the inverse of `to_uint` at the steps)."""
    return low + raw * (high - low) / ((1 << bits) - 1)


def pack_command(c: MitCommand, r: MitRanges) -> bytes:
    """The 8-byte command frame for `c` (each value clamped to its range)."""
    p = to_uint(c.p_des, -r.p_max, r.p_max, 16)
    v = to_uint(c.v_des, -r.v_max, r.v_max, 12)
    kp = to_uint(c.kp, 0.0, r.kp_max, 12)
    kd = to_uint(c.kd, 0.0, r.kd_max, 12)
    t = to_uint(c.t_ff, -r.t_max, r.t_max, 12)
    return (p << 48 | v << 36 | kp << 24 | kd << 12 | t).to_bytes(8, "big")


def unpack_command(data: bytes | bytearray, r: MitRanges) -> MitCommand:
    """The command an 8-byte frame carries (not a special frame: see `special`)."""
    if len(data) != COMMAND_LENGTH:
        raise FrameError(f"MIT command: payload is {len(data)} bytes, the frame has {COMMAND_LENGTH}")
    word = int.from_bytes(data, "big")
    return MitCommand(
        p_des=from_uint(word >> 48, -r.p_max, r.p_max, 16),
        v_des=from_uint(word >> 36 & 0xFFF, -r.v_max, r.v_max, 12),
        kp=from_uint(word >> 24 & 0xFFF, 0.0, r.kp_max, 12),
        kd=from_uint(word >> 12 & 0xFFF, 0.0, r.kd_max, 12),
        t_ff=from_uint(word & 0xFFF, -r.t_max, r.t_max, 12),
    )


def special(data: bytes | bytearray) -> Special | None:
    """Which special frame the payload is ("enter", "exit", "zero"), or None for a command.

    The firmware checks these before decoding a command, so a command whose bits happen to
    equal one (every field at its maximum, torque's low byte FC..FE) is taken for it, there
    as here: a property of the protocol."""
    return _SPECIAL_BY_PAYLOAD.get(bytes(data))


def pack_reply(motor_id: int, p: float, v: float, t: float, r: MitRanges) -> bytes:
    """The 6-byte reply frame (each value clamped to its range)."""
    if not 0 <= motor_id <= 0xFF:
        raise FrameError(f"MIT reply: motor_id must be 0..255, got {motor_id}")
    pi = to_uint(p, -r.p_max, r.p_max, 16)
    vi = to_uint(v, -r.v_max, r.v_max, 12)
    ti = to_uint(t, -r.t_max, r.t_max, 12)
    return (motor_id << 40 | pi << 24 | vi << 12 | ti).to_bytes(6, "big")


def unpack_reply(data: bytes | bytearray, r: MitRanges) -> MitReply:
    """The state a 6-byte reply frame reports."""
    if len(data) != REPLY_LENGTH:
        raise FrameError(f"MIT reply: payload is {len(data)} bytes, the frame has {REPLY_LENGTH}")
    word = int.from_bytes(data, "big")
    return MitReply(
        motor_id=word >> 40,
        p=from_uint(word >> 24 & 0xFFFF, -r.p_max, r.p_max, 16),
        v=from_uint(word >> 12 & 0xFFF, -r.v_max, r.v_max, 12),
        t=from_uint(word & 0xFFF, -r.t_max, r.t_max, 12),
    )
