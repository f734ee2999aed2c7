"""The node's CiA 402 adapter: canopen's own master side (BaseNode402, its PDO maps, NMT and
SYNC producer), run from the control loop without blocking.

A controller that runs a law every IMU sample cannot wait on the bus: in lockstep the rig
itself waits for it, so a blocking SDO or `BaseNode402.state = ...` (which polls the
statusword until it changes) would never return. So the adapter takes the PDO mapping from
the EDS (`read(from_od=True)`, what a DCF-configured master does), starts the nodes with NMT,
(again, every RESTART_INTERVAL, while a heartbeat says a node is not OPERATIONAL), and
every control cycle sends each drive's RPDO (controlword, target torque, mode 10) and then
one SYNC, stepping the controlword along canopen's own transition table (`State402`) until
the statusword reads OPERATION ENABLED; until then the target torque is 0. Encoders come
from the TPDOs: increments (0x6064) and increments/s (0x606C) over `drives.encoder_cpr`.
canopen's network sends through the node and is fed the node's frames (`notify`), the
library's documented way to plug it into another loop, so no notifier thread competes with
the node for its bus.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import can
import canopen
from canopen.profiles.p402 import State402

from can_dbc import CIA402_EDS
from can_dbc.codec import RigDatabase
from controllers.drives.base import SIDES, NodeLink
from controllers.estimator import WheelEncoder

CST = 10  # modes of operation: cyclic synchronous torque
TARGET = "OPERATION ENABLED"
RESTART_INTERVAL = 0.1  # s between NMT starts of a drive whose heartbeat says it is not OPERATIONAL


class _NodeNetwork(canopen.Network):
    """canopen's network on the node's bus: out through the node's sender."""

    def __init__(self, link: NodeLink) -> None:
        super().__init__(bus=None)
        self.link = link

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        self.link.send(can_id, bytes(data))


def controlword_towards_enabled(state: str) -> int:
    """The controlword of the next transition from `state` towards OPERATION ENABLED, by
    canopen's table (0: the drive's own transitions, from NOT READY and FAULT REACTION)."""
    if (state, TARGET) in State402.TRANSITIONTABLE:
        return State402.TRANSITIONTABLE[(state, TARGET)]
    step = State402.next_state_indirect(state)
    return State402.TRANSITIONTABLE.get((state, step), State402.CW_DISABLE_VOLTAGE)


class Cia402Adapter:
    """Two CiA 402 drives, `drives.cia402.node_L` and `node_R`, in cyclic synchronous torque."""

    def __init__(self, drives: Mapping[str, Any], link: NodeLink, db: RigDatabase) -> None:
        c = drives["cia402"]
        self.link = link
        self.rated = c["rated_torque"]  # [N m]: target torque is in per mille of it
        self.cpr = drives["encoder_cpr"]
        self.network = _NodeNetwork(link)
        ids = {"left": c["node_L"], "right": c["node_R"]}
        self.nodes = {side: canopen.BaseNode402(ids[side], str(CIA402_EDS)) for side in SIDES}
        self.encoders = {side: WheelEncoder() for side in SIDES}
        self._side_of: dict[int, str] = {}
        for side, node in self.nodes.items():
            self.network.add_node(node)
            node.tpdo.read(from_od=True)
            node.rpdo.read(from_od=True)
            node.setup_402_state_machine(read_pdos=False)
            node.emcy.add_callback(self._emcy_callback(side))
            for cob_id in (*(m.cob_id for m in node.tpdo.map.values() if m.enabled), 0x80 + node.id, 0x700 + node.id):
                self._side_of[cob_id] = side
        self._states = dict.fromkeys(SIDES, "")
        self._started = dict.fromkeys(SIDES, -math.inf)  # when each was last sent NMT start
        self._now = 0.0

    @staticmethod
    def torque_limit(drives: Mapping[str, Any]) -> float:
        c = drives["cia402"]
        return min(c["max_torque"] / 1000 * c["rated_torque"], drives["current_limit"] * drives["torque_constant"])

    @property
    def frame_ids(self) -> frozenset[int]:
        """The drives' TPDOs, EMCY and heartbeats."""
        return frozenset(self._side_of)

    def handle(self, msg: can.Message, now: float) -> None:
        self._now = now
        self.network.notify(msg.arbitration_id, bytearray(msg.data), now)
        side = self._side_of[msg.arbitration_id]
        node, enc = self.nodes[side], self.encoders[side]
        enc.position = node.tpdo_values.get(0x6064, 0) / self.cpr
        enc.velocity = node.tpdo_values.get(0x606C, 0) / self.cpr
        if node.state != self._states[side]:
            self._states[side] = node.state
            self.link.events.append((now, "drive_state", {"node": node.id, "state": node.state}))

    def arm(self, side: str, now: float) -> None:
        """NMT start; the controlword then steps the drive to OPERATION ENABLED, cycle by cycle."""
        node = self.nodes[side]
        node.nmt.state = "OPERATIONAL"
        self._started[side] = now
        self.link.events.append((now, "arm", {"node": node.id}))

    def torque(self, side: str, tau: float) -> None:
        node = self.nodes[side]
        heard = node.nmt.state not in ("INITIALISING", "OPERATIONAL")  # from its heartbeat (or boot-up)
        if heard and self.link.may_rearm() and self._now - self._started[side] >= RESTART_INTERVAL:
            self.link.events.append((self._now, "rearm", {"node": node.id, "nmt": node.nmt.state}))
            self.arm(side, self._now)
        if node.state == TARGET:
            self._rpdo(node, 0x0F, max(-0x8000, min(0x7FFF, round(tau / self.rated * 1000))))
        else:
            self._rpdo(node, controlword_towards_enabled(node.state), 0)

    def commanded(self, now: float) -> None:
        """Both RPDOs are out: the SYNC, at which the drives take them and answer."""
        self.network.sync.transmit()

    def safe(self) -> None:
        """Zero torque and shutdown (READY TO SWITCH ON), taken at one last SYNC."""
        for node in self.nodes.values():
            self._rpdo(node, State402.CW_SHUTDOWN, 0)
        self.network.sync.transmit()

    def _rpdo(self, node: canopen.BaseNode402, controlword: int, target: int) -> None:
        pointers = node.rpdo_pointers
        pointers[0x6040].raw = controlword
        pointers[0x6071].raw = target
        pointers[0x6060].raw = CST
        for pdo in {id(p.pdo_parent): p.pdo_parent for p in (pointers[i] for i in (0x6040, 0x6071, 0x6060))}.values():
            pdo.transmit()

    def _emcy_callback(self, side: str) -> Callable[[canopen.emcy.EmcyError], None]:
        def on_emcy(entry: canopen.emcy.EmcyError) -> None:
            details = {"node": self.nodes[side].id, "code": entry.code, "register": entry.register}
            self.link.events.append((entry.timestamp, "emcy", details))

        return on_emcy
