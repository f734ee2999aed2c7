"""The node's MIT-mode adapter: enter motor mode, torque as t_ff with kp = kd = 0, exit;
encoders from the replies, whose wrapping position is unwrapped here. IDs and ranges come
from the resolved `[drives.mit]` table, the layout from can_dbc.mit.

The motors send nothing of their own: the state arrives as the reply to each command, so the
encoders are one command old, as on a robot built from these motors. The reply says nothing
of the motor's mode, so a motor that left motor mode is armed again only when the node's
input resumes after a stale period.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import can

from can_dbc.codec import RigDatabase
from can_dbc.errors import FrameError
from can_dbc.mit import SPECIAL_FRAMES, MitCommand, MitRanges, pack_command, unpack_reply
from controllers.drives.base import SIDES, NodeLink
from controllers.estimator import WheelEncoder


class MitAdapter:
    """Two MIT-mode motors, `drives.mit.node_L` and `node_R`, replying on `master_id`."""

    def __init__(self, drives: Mapping[str, Any], link: NodeLink, db: RigDatabase) -> None:
        m = drives["mit"]
        self.link = link
        self.ranges = MitRanges(
            p_max=m["p_max"], v_max=m["v_max"], kp_max=m["kp_max"], kd_max=m["kd_max"], t_max=m["t_max"]
        )
        self.motors = {"left": m["node_L"], "right": m["node_R"]}
        self._side = {motor: side for side, motor in self.motors.items()}
        self.master_id = m["master_id"]
        self.encoders = {side: WheelEncoder() for side in SIDES}
        self._angle: dict[str, float | None] = dict.fromkeys(SIDES)  # [rad] unwrapped, None before a reply
        self._last_p = dict.fromkeys(SIDES, 0.0)  # [rad] as the last reply had it

    @staticmethod
    def torque_limit(drives: Mapping[str, Any]) -> float:
        return min(drives["mit"]["t_max"], drives["current_limit"] * drives["torque_constant"])

    @property
    def frame_ids(self) -> frozenset[int]:
        return frozenset({self.master_id})

    def handle(self, msg: can.Message, now: float) -> None:
        try:
            reply = unpack_reply(msg.data, self.ranges)
        except FrameError:
            self.link.counters["bad_dlc:mit_reply"] += 1
            return
        side = self._side.get(reply.motor_id)
        if side is None:
            self.link.counters["mit_reply_unknown_motor"] += 1
            return
        span = 2 * self.ranges.p_max
        angle = self._angle[side]
        step = (reply.p - self._last_p[side] + span / 2) % span - span / 2  # the shortest way round
        self._angle[side] = angle = reply.p if angle is None else angle + step
        self._last_p[side] = reply.p
        enc = self.encoders[side]
        enc.position, enc.velocity = angle / math.tau, reply.v / math.tau

    def arm(self, side: str, now: float) -> None:
        """Enter motor mode (the motor starts from a zero command)."""
        self.link.send(self.motors[side], SPECIAL_FRAMES["enter"])
        self.link.events.append((now, "arm", {"motor": self.motors[side]}))

    def torque(self, side: str, tau: float) -> None:
        self.link.send(self.motors[side], pack_command(MitCommand(t_ff=tau), self.ranges))

    def commanded(self, now: float) -> None:
        """Nothing: each command frame acts on its own."""

    def safe(self) -> None:
        for motor in self.motors.values():
            self.link.send(motor, pack_command(MitCommand(), self.ranges))
            self.link.send(motor, SPECIAL_FRAMES["exit"])
