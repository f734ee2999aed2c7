"""IMU faults: what goes wrong in the Xsens MTi (imu_bias, imu_drift, imu_noise, imu_stuck,
imu_dropout).

The channel faults change the truth the IMU measures (`on_truth`), before the IMU adds its
own noise and encodes it, so its quaternion and Euler angles stay one orientation; the others
act on the frames it sends (`device_frame`).
"""

from __future__ import annotations

import typing
from typing import ClassVar, Literal

import can
from pydantic import NonNegativeFloat

from rig.devices.xsens import NODE
from rig.faults.base import BaseFault, Run, Slot, copy_frame, unsent

ImuChannel = Literal["theta", "alpha", "gyro_x", "gyro_y", "gyro_z", "acc_x", "acc_y", "acc_z"]  # plant output names
IMU_CHANNELS: tuple[str, ...] = typing.get_args(ImuChannel)
_COUNTERS = ("SampleTime", "GroupCounter")  # the frames that keep counting under imu_stuck


class ImuFault(BaseFault):
    """Acts on the IMU."""

    def sources(self, run: Run) -> tuple[str, ...]:
        return (NODE,)


class ImuChannelFault(ImuFault):
    """Acts on one channel of the truth the IMU measures (plant output names and units)."""

    TARGET: ClassVar[str | None] = "channel"
    channel: ImuChannel


class ImuBias(ImuChannelFault):
    """A bias step of `value` [rad, rad/s, m/s^2]."""

    kind: Literal["imu_bias"] = "imu_bias"
    value: float

    def on_truth(self, slot: Slot, values: dict[str, float], t: float) -> None:
        values[self.channel] += self.value


class ImuDrift(ImuChannelFault):
    """A bias growing at `rate` per second from t_start."""

    kind: Literal["imu_drift"] = "imu_drift"
    rate: float

    def on_truth(self, slot: Slot, values: dict[str, float], t: float) -> None:
        values[self.channel] += self.rate * (t - slot.start)


class ImuNoise(ImuChannelFault):
    """A burst of white noise of standard deviation `std`."""

    kind: Literal["imu_noise"] = "imu_noise"
    std: NonNegativeFloat

    def on_truth(self, slot: Slot, values: dict[str, float], t: float) -> None:
        values[self.channel] += self.std * slot.rng.standard_normal()


class ImuStuck(ImuFault):
    """The IMU's data frames repeat the last payloads before the fault; SampleTime and
    GroupCounter keep counting, so a receiver cannot tell by them."""

    kind: Literal["imu_stuck"] = "imu_stuck"

    def prepare(self, slot: Slot, run: Run) -> None:
        slot.ids = frozenset(m.frame_id for m in run.db.messages if NODE in m.senders and m.name not in _COUNTERS)

    def device_frame(self, slot: Slot, node: str, f: can.Message, run: Run) -> can.Message | None:
        """memo: ID -> its last payload before the window."""
        if f.arbitration_id not in slot.ids:
            return f
        if f.timestamp < slot.start:
            slot.memo[f.arbitration_id] = bytes(f.data)
        elif slot.within(f.timestamp) and f.arbitration_id in slot.memo:
            slot.affected += 1
            return copy_frame(f, data=bytearray(slot.memo[f.arbitration_id]))
        return f


class ImuDropout(ImuFault):
    """The IMU sends nothing."""

    kind: Literal["imu_dropout"] = "imu_dropout"

    def device_frame(self, slot: Slot, node: str, f: can.Message, run: Run) -> can.Message | None:
        return unsent(slot, f)
