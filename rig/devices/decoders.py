"""The drive profiles' frames read back from a bus log, by each profile's own description file.

The rig's DBC files describe the IMU and the ODrive drives, so a log of those decodes with the
DBC alone. The other profiles' frames are described elsewhere: the MIT frame by `can_dbc.mit`
(its ranges are the scenario's), the CiA 402 drive's PDOs by the EDS's mapping, read by
canopen itself. A decoder here gives a frame its name (the one frame faults give it:
`MIT_L_reply`, `CiA402_L_TPDO2`; a frame both drives take alone by its service: `SYNC`) and its
values, so the record reader, the run assertions and the tests see every profile's frames the
same way.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import can
import canopen

from can_dbc import CIA402_EDS
from can_dbc.errors import FrameError
from can_dbc.mit import MitRanges, special, unpack_command, unpack_reply
from rig.devices.cia402 import CIA402_DRIVE_NODES
from rig.devices.mit import MIT_DRIVE_NODES

Decoded = tuple[str, dict[str, float]]  # (frame name, its values)
FrameDecoder = Callable[[can.Message], Decoded | None]  # None: not one of the profile's data frames


def mit_decoder(motors: Mapping[str, int], master_id: int, ranges: MitRanges) -> FrameDecoder:
    """MIT_<side>_command (p_des, v_des, kp, kd, t_ff; the special frames as `special`: 1 enter,
    2 exit, 3 zero) and MIT_<side>_reply (p, v, t), the reply's side by the motor id in its first
    byte. `motors`: side ("L", "R") -> the motor's CAN ID."""
    by_id = {motor: MIT_DRIVE_NODES[side] for side, motor in motors.items()}
    specials = {"enter": 1, "exit": 2, "zero": 3}

    def decode(msg: can.Message) -> Decoded | None:
        data = bytes(msg.data)
        try:
            if msg.arbitration_id == master_id:
                reply = unpack_reply(data, ranges)
                node = by_id.get(reply.motor_id)
                return None if node is None else (f"{node}_reply", {"p": reply.p, "v": reply.v, "t": reply.t})
            if msg.arbitration_id in by_id:
                name = f"{by_id[msg.arbitration_id]}_command"
                kind = special(data)
                if kind is not None:
                    return name, {"special": specials[kind]}
                c = unpack_command(data, ranges)
                return name, {"p_des": c.p_des, "v_des": c.v_des, "kp": c.kp, "kd": c.kd, "t_ff": c.t_ff}
        except FrameError:
            return None
        return None

    return decode


def cia402_decoder(nodes: Mapping[str, int]) -> FrameDecoder:
    """Each drive's PDOs by the EDS's default mapping (CiA402_<side>_RPDO1, _TPDO1, ...: the
    mapped objects by their EDS names, e.g. "Statusword", "Position actual value", raw as the
    drive holds them), its heartbeat (`state`, the NMT state byte) and EMCY (`code`, `register`).
    `nodes`: side -> node id. A PDO remapped during the run is read with the EDS's mapping."""
    maps: dict[int, tuple[str, canopen.pdo.base.PdoMap]] = {}
    services: dict[int, str] = {}
    network = canopen.Network(bus=None)  # no bus: canopen only reads the mapping
    for side, node_id in nodes.items():
        node = network.add_node(canopen.RemoteNode(node_id, str(CIA402_EDS)))
        prefix = CIA402_DRIVE_NODES[side]
        for kind, pdos in (("RPDO", node.rpdo), ("TPDO", node.tpdo)):
            pdos.read(from_od=True)
            for n, m in pdos.map.items():
                maps[m.cob_id] = (f"{prefix}_{kind}{n}", m)
        services[0x700 + node_id] = f"{prefix}_HEARTBEAT"
        services[0x080 + node_id] = f"{prefix}_EMCY"

    def decode(msg: can.Message) -> Decoded | None:
        data = bytearray(msg.data)
        if msg.arbitration_id in maps:
            name, m = maps[msg.arbitration_id]
            if len(data) * 8 < m.length:
                return None
            m.data = data
            return name, {var.name: var.raw for var in m}
        name = services.get(msg.arbitration_id)
        if name is None or not data:
            return None
        if name.endswith("_HEARTBEAT"):
            return name, {"state": data[0]}
        if len(data) < 3:
            return None
        return name, {"code": int.from_bytes(data[:2], "little"), "register": data[2]}

    return decode
