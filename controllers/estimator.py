"""The controller's view of the robot, built only from what a real robot's frames carry.

The IMU gives orientation (quaternion) and body rates; each drive gives its
encoder's position and velocity in turns, relative to the body. From these:
tilt and heading from the quaternion, tilt rate from the body y rate, yaw rate
from the body rates rotated back to the vertical, and distance and speed from
the absolute wheel angle (encoder angle plus tilt).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

TAU = 2 * math.pi


def euler_from_quaternion(q0: float, q1: float, q2: float, q3: float) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad of R = Rz(yaw) Ry(pitch) Rx(roll), the Xsens convention."""
    roll = math.atan2(2 * (q0 * q1 + q2 * q3), 1 - 2 * (q1 * q1 + q2 * q2))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (q0 * q2 - q3 * q1))))
    yaw = math.atan2(2 * (q0 * q3 + q1 * q2), 1 - 2 * (q2 * q2 + q3 * q3))
    return roll, pitch, yaw


@dataclass
class ImuSample:
    """One IMU sample, assembled from the frames that share a GroupCounter."""

    counter: int = -1
    sample_time: float | None = None
    quaternion: tuple[float, float, float, float] | None = None
    gyro: tuple[float, float, float] | None = None
    acc: tuple[float, float, float] | None = None

    @property
    def complete(self) -> bool:
        return None not in (self.sample_time, self.quaternion, self.gyro)


@dataclass
class WheelEncoder:
    position: float = 0.0  # turns, relative to the body
    velocity: float = 0.0  # turns/s, relative to the body


@dataclass
class StateEstimator:
    """x = [s, v, alpha, alpha_dot, theta, omega] from the latest IMU sample and encoders."""

    r_wheel: float
    _theta_unwrapped: float | None = field(default=None, init=False)
    _last_yaw: float = field(default=0.0, init=False)

    def estimate(self, imu: ImuSample, left: WheelEncoder, right: WheelEncoder) -> np.ndarray:
        _, alpha, yaw = euler_from_quaternion(*imu.quaternion)
        gx, gy, gz = imu.gyro
        theta = self._unwrap(yaw)
        omega = gz * math.cos(alpha) - gx * math.sin(alpha)
        phi_L = TAU * left.position + alpha
        phi_R = TAU * right.position + alpha
        s = 0.5 * self.r_wheel * (phi_L + phi_R)
        v = 0.5 * self.r_wheel * (TAU * (left.velocity + right.velocity) + 2 * gy)
        return np.array([s, v, alpha, gy, theta, omega])

    def _unwrap(self, yaw: float) -> float:
        if self._theta_unwrapped is None:
            self._theta_unwrapped = yaw
        else:
            self._theta_unwrapped += (yaw - self._last_yaw + math.pi) % TAU - math.pi
        self._last_yaw = yaw
        return self._theta_unwrapped
