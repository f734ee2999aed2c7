"""The emulated Xsens MTi 600-series IMU on the rig's CAN bus (default IDs, the DBC's scalings).

Pure logic, no bus I/O: `update` takes the plant's truth at a time and returns
the frames of every sample that fell due on the IMU's own free-running clock
since the last call, each stamped with its sample time. A sample carries the
truth of that `update` call (a hold of at most one plant step). It computes only
at its sample times: `next_sample` says when the next one falls due, so the master
gathers the truth (and its faults) only then; an `update` before it returns nothing.

Conventions (Xsens'): world ENU, sensor FLU, orientation q_LS (scalar first)
rotating sensor vectors into the world, Euler angles with
R_LS = Rz(yaw) Ry(pitch) Rx(roll). The plant's body is turned by the heading
theta about world z, then tilted by alpha about its y (left) axis:
R_LS = Rz(theta) Ry(alpha). A positive right-handed rotation about +y turns +z
towards +x, so alpha > 0 (CoM ahead of the axle, nose down) reads as
**pitch = +alpha**, roll = 0, yaw = theta, and
q = (cos a/2 cos t/2, -sin a/2 sin t/2, sin a/2 cos t/2, cos a/2 sin t/2).

Measurement model per channel (Roll, Pitch, Yaw in deg; GyrX..Z in rad/s;
AccX..Z in m/s^2, named as the DBC signals): truth + bias + Gaussian noise
with std sqrt(noise_std^2 + (noise_ratio * |truth|)^2), drawn from a numpy
Generator seeded by `seed` (nine draws per sample, always, so a seed fixes the
frames). Orientation noise is added to the Euler angles and the quaternion is
built from the noisy angles, so both frames describe one orientation. The
codec then quantises to the DBC's LSB and saturates at the int16 range (a unit
quaternion's q0 = 1 reads 0.99997, it does not wrap to -1).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import can
import numpy as np

from can_dbc.codec import Frame, RigDatabase, rig_database
from rig.devices.base import Imu

_DRAW_BLOCK = 256  # samples' noise drawn at once

CHANNELS = ("Roll", "Pitch", "Yaw", "GyrX", "GyrY", "GyrZ", "AccX", "AccY", "AccZ")
NODE = "MTi"  # the IMU's DBC node


def quaternion_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """q = qz(yaw) * qy(pitch) * qx(roll) (angles in rad), scalar first, q0 >= 0."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    q = (
        cy * cp * cr + sy * sp * sr,
        cy * cp * sr - sy * sp * cr,
        cy * sp * cr + sy * cp * sr,
        sy * cp * cr - cy * sp * sr,
    )
    return q if q[0] >= 0 else (-q[0], -q[1], -q[2], -q[3])


def euler_from_quaternion(q: Sequence[float]) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad from q_LS, with Xsens' formulas (R32/R33, -asin R31, R21/R11)."""
    q0, q1, q2, q3 = q
    roll = math.atan2(2 * (q2 * q3 + q0 * q1), 2 * (q0 * q0 + q3 * q3) - 1)
    pitch = -math.asin(max(-1.0, min(1.0, 2 * (q1 * q3 - q0 * q2))))
    yaw = math.atan2(2 * (q1 * q2 + q0 * q3), 2 * (q0 * q0 + q1 * q1) - 1)
    return roll, pitch, yaw


class XsensMTi(Imu):
    """An MTi on the bus: a sample every 1/rate s (default: the DBC's cycle time, 200 Hz). To the
    master and the faults an `Imu`: they use nothing else of it."""

    node = NODE
    rx_ids: frozenset[int] = frozenset()  # configured before a run, not over the rig's bus: it takes no frame

    def __init__(
        self,
        *,
        db: RigDatabase | None = None,
        seed: int = 0,
        rate_hz: float | None = None,
        noise_ratio: float = 0.0,
        noise_std: Mapping[str, float] | None = None,
        bias: Mapping[str, float] | None = None,
        status_word: int = 0b11,
        phase: float = 0.0,
        clock_drift_ppm: float = 0.0,
        t0: float = 0.0,
    ) -> None:
        """`status_word` is what StatusWord reports (default: bit 0 self-test passed,
        bit 1 filter valid); `phase` and `clock_drift_ppm` place the IMU's sample clock."""
        self.db = db or rig_database()
        for name, given in (("noise_std", noise_std), ("bias", bias)):
            unknown = set(given or {}) - set(CHANNELS)
            if unknown:
                raise ValueError(f"{name}: unknown channels {sorted(unknown)}; use {CHANNELS}")
        self.noise_ratio = noise_ratio
        self.noise_std = tuple((noise_std or {}).get(c, 0.0) for c in CHANNELS)
        self.bias = tuple((bias or {}).get(c, 0.0) for c in CHANNELS)
        self.status_word = status_word
        self.rng = np.random.default_rng(seed)
        self._draws: list[list[float]] = []  # the Generator's normals, drawn a block of samples at a time

        names = ("SampleTime", "GroupCounter", "StatusWord", "Quaternion", "EulerAngles", "RateOfTurn", "Acceleration")
        self._codecs = sorted((self.db.codec(n) for n in names), key=lambda c: c.frame_id)
        sample_time = self.db.message("SampleTime").get_signal_by_name("SampleTime")
        self._tick = sample_time.scale
        self._tick_wrap = 1 << sample_time.length
        self._counter_wrap = 1 << self.db.message("GroupCounter").get_signal_by_name("GroupCounter").length
        self.period = 1.0 / rate_hz if rate_hz else _cycle_time(self.db, "SampleTime")
        self._status_every = max(1, round(_cycle_time(self.db, "StatusWord") / self.period))
        self._t0 = t0
        self._origin = t0 + phase
        self._clock = 1.0 + clock_drift_ppm * 1e-6
        self._k = 0
        self.next_sample = self._sample_time(0)  # [s] when the next sample falls due

    def _sample_time(self, k: int) -> float:
        return self._origin + k * self.period * self._clock

    def on_frame(self, msg: can.Message, t: float) -> list[can.Message]:
        return []  # it takes no frame (rx_ids is empty)

    def update(
        self, t: float, theta: float, alpha: float, gyro: Sequence[float], accel: Sequence[float]
    ) -> list[can.Message]:
        """Frames of the samples due up to t. theta: heading [rad], alpha: tilt [rad],
        gyro: body-frame rate [rad/s] x3, accel: body-frame specific force [m/s^2] x3."""
        if self.next_sample > t:
            return []  # most plant steps: no sample due
        truth = (0.0, math.degrees(alpha), _wrap_deg(math.degrees(theta)), *gyro, *accel)
        if len(truth) != len(CHANNELS):
            raise ValueError("gyro and accel must have three components each")
        frames: list[can.Message] = []
        while (tk := self.next_sample) <= t:
            frames += self._sample(tk, truth)
            self._k += 1
            self.next_sample = self._sample_time(self._k)
        return frames

    def _sample(self, tk: float, truth: tuple[float, ...]) -> list[can.Message]:
        if not self._draws:  # the same stream as nine draws per sample; numpy per 9-vector costs more
            self._draws = self.rng.standard_normal((_DRAW_BLOCK, len(CHANNELS))).tolist()[::-1]
        r = self.noise_ratio
        roll, pitch, yaw, gx, gy, gz, ax, ay, az = (
            x + b + math.sqrt(s * s + (r * x) ** 2) * n
            for x, b, s, n in zip(truth, self.bias, self.noise_std, self._draws.pop(), strict=True)
        )
        q = quaternion_from_euler(math.radians(roll), math.radians(pitch), math.radians(yaw))
        euler = [math.degrees(a) for a in euler_from_quaternion(q)]
        ticks = round((tk - self._t0) / self._tick) % self._tick_wrap  # samples fall on clock ticks
        values: dict[str, Mapping[str, float]] = {
            "SampleTime": {"SampleTime": ticks * self._tick},
            "GroupCounter": {"GroupCounter": self._k % self._counter_wrap},
            "StatusWord": {"StatusWord": self.status_word},
            "Quaternion": dict(zip(("Q0", "Q1", "Q2", "Q3"), q, strict=True)),
            "EulerAngles": dict(zip(("Roll", "Pitch", "Yaw"), euler, strict=True)),
            "RateOfTurn": {"GyrX": gx, "GyrY": gy, "GyrZ": gz},
            "Acceleration": {"AccX": ax, "AccY": ay, "AccZ": az},
        }
        with_status = self._k % self._status_every == 0
        return [
            Frame.of(tk, c.frame_id, c.encode(values[c.name]))
            for c in self._codecs
            if with_status or c.name != "StatusWord"
        ]


def _cycle_time(db: RigDatabase, message: str) -> float:
    period = db.cycle_time(message)
    if period is None:
        raise ValueError(f"the DBC gives {message} no cycle time (GenMsgCycleTime)")
    return period


def _wrap_deg(angle: float) -> float:
    """Into [-180, 180)."""
    return (angle + 180.0) % 360.0 - 180.0
