"""What the robot is asked to track, and how it unfolds in time.

`Reference` is what a control law receives each period; `ReferenceProfile`
turns a scenario's `[reference]` table (a speed and a yaw rate from t = 0 and
timed steps of either) into one at any time. It lives with the controllers
because it is what a robot's own software would compute from its mission;
the rig uses the same profile for its tracking metrics, so both sides agree on
what "the reference" was.
"""

from __future__ import annotations

from bisect import bisect_right
from collections.abc import Iterable, Mapping
from typing import Any, NamedTuple

import numpy as np


class Reference(NamedTuple):
    """Where the robot should be: distance along its path and heading, with their rates."""

    s: float = 0.0  # distance along the path [m]
    v: float = 0.0  # forward speed [m/s]
    theta: float = 0.0  # heading [rad]
    omega: float = 0.0  # yaw rate [rad/s]


class ReferenceStep(NamedTuple):
    """From time t on, v and/or omega take a new value (None: unchanged)."""

    t: float
    v: float | None = None
    omega: float | None = None


class ReferenceProfile:
    """Piecewise-constant v and omega with their integrals s and theta, tabulated at the
    step times, so one evaluation is a bisection and two multiply-adds."""

    def __init__(self, v: float, omega: float, s_0: float, theta_0: float, steps: Iterable[ReferenceStep] = ()) -> None:
        self.t, self.v, self.omega = [0.0], [v], [omega]
        self.s, self.theta = [s_0], [theta_0]
        for step in steps:
            dt = step.t - self.t[-1]
            self.s.append(self.s[-1] + self.v[-1] * dt)
            self.theta.append(self.theta[-1] + self.omega[-1] * dt)
            self.t.append(step.t)
            self.v.append(self.v[-1] if step.v is None else step.v)
            self.omega.append(self.omega[-1] if step.omega is None else step.omega)

    @classmethod
    def from_table(cls, table: Mapping[str, Any], plant_theta_0: float) -> ReferenceProfile:
        """From a scenario's `[reference]` table (v, omega, s_0, theta_0, steps); the heading
        reference starts at the plant's own theta_0 unless the table gives one."""
        theta_0 = plant_theta_0 if table.get("theta_0") is None else table["theta_0"]
        steps = [ReferenceStep(s["t"], s.get("v"), s.get("omega")) for s in table.get("steps", ())]
        return cls(table.get("v", 0.0), table.get("omega", 0.0), table.get("s_0", 0.0), theta_0, steps)

    def at(self, t: float) -> Reference:
        i = max(bisect_right(self.t, t) - 1, 0)
        dt = t - self.t[i]
        return Reference(self.s[i] + self.v[i] * dt, self.v[i], self.theta[i] + self.omega[i] * dt, self.omega[i])

    def at_times(self, t: np.ndarray) -> np.ndarray:
        """`at` for many times at once, as rows (s, v, theta, omega): a record's thousands of
        rows in one pass, with the same arithmetic as `at`."""
        t = np.asarray(t, dtype=float)
        i = np.maximum(np.searchsorted(self.t, t, side="right") - 1, 0)
        dt = t - np.asarray(self.t)[i]
        v, omega = np.asarray(self.v)[i], np.asarray(self.omega)[i]
        return np.column_stack([np.asarray(self.s)[i] + v * dt, v, np.asarray(self.theta)[i] + omega * dt, omega])
