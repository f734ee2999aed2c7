"""The node's ODrive CANSimple adapter: Clear_Errors, torque mode, closed loop, and re-arm
from the heartbeat; encoders from Get_Encoder_Estimates. Nodes and frames from the DBC."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import can

from can_dbc.codec import RigDatabase
from controllers.drives.base import SIDES, NodeLink
from controllers.estimator import WheelEncoder

REARM_INTERVAL = 0.1  # s between re-arm attempts of a drive that dropped out


class ODriveAdapter:
    """Two ODrive axes, the DBC's `ODrive_L` and `ODrive_R`."""

    def __init__(self, drives: Mapping[str, Any], link: NodeLink, db: RigDatabase) -> None:
        self.db = db
        self.link = link
        self.axes = db.drive_nodes()  # {"left": 8, "right": 9}
        self.encoders = {side: WheelEncoder() for side in SIDES}
        self.axis_state = {side: 0 for side in SIDES}
        self._last_rearm = {side: -math.inf for side in SIDES}
        self._closed_loop = db.choice("Axis8_Heartbeat", "Axis_State", "CLOSED_LOOP_CONTROL")
        self._idle = db.choice("Axis8_Heartbeat", "Axis_State", "IDLE")
        self._handlers: dict[int, Callable[[dict, float], None]] = {}
        for side, node in self.axes.items():
            self._handlers[self._id(node, "Get_Encoder_Estimates")] = self._encoder_handler(side)
            self._handlers[self._id(node, "Heartbeat")] = self._heartbeat_handler(side)
        self._codecs = {i: db.codec(db.message_by_id(i).name) for i in self._handlers}

    @staticmethod
    def torque_limit(drives: Mapping[str, Any]) -> float:
        return drives["current_limit"] * drives["torque_constant"]

    @property
    def frame_ids(self) -> frozenset[int]:
        return frozenset(self._handlers)

    def handle(self, msg: can.Message, now: float) -> None:
        codec = self._codecs[msg.arbitration_id]
        if msg.dlc != codec.length or len(msg.data) != codec.length:
            self.link.counters[f"bad_dlc:{codec.name}"] += 1
            return
        self._handlers[msg.arbitration_id](codec.decode(msg.data), now)

    def arm(self, side: str, now: float) -> None:
        """Clear errors, torque mode with passthrough, zero torque, closed loop."""
        node = self.axes[side]
        mode = f"Axis{node}_Set_Controller_Mode"
        self._send(node, "Clear_Errors", {"Identify": 0})
        self._send(
            node,
            "Set_Controller_Mode",
            {
                "Control_Mode": self.db.choice(mode, "Control_Mode", "TORQUE_CONTROL"),
                "Input_Mode": self.db.choice(mode, "Input_Mode", "PASSTHROUGH"),
            },
        )
        self._send(node, "Set_Input_Torque", {"Input_Torque": 0.0})
        self._send(node, "Set_Axis_State", {"Axis_Requested_State": self._closed_loop})
        self._last_rearm[side] = now
        self.link.events.append((now, "arm", {"axis": node}))

    def torque(self, side: str, tau: float) -> None:
        self._send(self.axes[side], "Set_Input_Torque", {"Input_Torque": tau})

    def commanded(self, now: float) -> None:
        """Nothing: each Set_Input_Torque acts on its own."""

    def safe(self) -> None:
        for node in self.axes.values():
            self._send(node, "Set_Input_Torque", {"Input_Torque": 0.0})
            self._send(node, "Set_Axis_State", {"Axis_Requested_State": self._idle})

    def _encoder_handler(self, side: str) -> Callable[[dict, float], None]:
        def on_encoder(v: dict, now: float) -> None:
            enc = self.encoders[side]
            enc.position, enc.velocity = v["Pos_Estimate"], v["Vel_Estimate"]

        return on_encoder

    def _heartbeat_handler(self, side: str) -> Callable[[dict, float], None]:
        def on_heartbeat(v: dict, now: float) -> None:
            self.axis_state[side] = int(v["Axis_State"])
            dropped = self.axis_state[side] != self._closed_loop
            if dropped and self.link.may_rearm() and now - self._last_rearm[side] >= REARM_INTERVAL:
                self.link.events.append((now, "rearm", {"axis": self.axes[side], "axis_error": int(v["Axis_Error"])}))
                self.arm(side, now)

        return on_heartbeat

    def _id(self, node: int, command: str) -> int:
        return self.db.message(f"Axis{node}_{command}").frame_id

    def _send(self, node: int, command: str, values: dict) -> None:
        codec = self.db.codec(f"Axis{node}_{command}")
        self.link.send(codec.frame_id, codec.encode(values))
