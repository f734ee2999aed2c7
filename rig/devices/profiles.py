"""The drive profiles: the one registry of how the rig builds its two wheel drives.

A profile is a drive family the rig emulates (its protocol, its description file in
`can_dbc/`); the scenario's `[drives] profile` names one. Like python-can's interface
registry, this is the only place that maps a name to an implementation: the master builds
its drives here and the scenario checks names here, so a profile is added by writing its
`Drive` module and one entry below (docs/devices.md).

Each entry is a `Profile`: how to build its two drives, the names of its frames (what a frame
fault may name, known before any drive is built, so a scenario can refuse another profile's),
and how to decode its frames from a bus log where the rig's DBC does not describe them. Each
takes the scenario's resolved `[drives]` table as plain data (this layer sits below the
scenario schema) and the rig's database; drives come by side, "L" then "R".
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from can_dbc.codec import RigDatabase
from can_dbc.mit import MitRanges
from rig.devices.base import Drive
from rig.devices.cia402 import CIA402_DRIVE_NODES, Cia402Drive, cia402_services
from rig.devices.decoders import FrameDecoder, cia402_decoder, mit_decoder
from rig.devices.mit import MIT_DRIVE_NODES, MIT_FRAMES, MitDrive
from rig.devices.odrive import DRIVE_NODES, ODriveAxis

SIDES = ("L", "R")


DriveBuilder = Callable[[Mapping[str, Any], RigDatabase], dict[str, Drive]]
AXIS_MESSAGE = re.compile(r"(Axis\d+)_(.+)")  # a CANSimple frame in the DBC: Axis<node id>_<command>


@dataclass(frozen=True)
class Profile:
    """A drive family: `build` its two drives; `frame_names`, every name its frames go by (each
    frame by the profile's name, for both drives, and by drive: the DBC's Axis8_Heartbeat,
    CiA402_L_TPDO2, MIT_L_command); `decoder`, its frames from a log where the DBC has none."""

    build: DriveBuilder
    frame_names: Callable[[RigDatabase], frozenset[str]]
    decoder: Callable[[Mapping[str, Any]], FrameDecoder] | None = None


def _named(frames: tuple[str, ...], nodes: Mapping[str, str], shared: tuple[str, ...]) -> frozenset[str]:
    """The frames' names for both drives, and by drive as <node>_<frame> but for the `shared`
    ones (one ID for both drives: no drive has it alone)."""
    own = [frame for frame in frames if frame not in shared]
    return frozenset({*frames, *(f"{node}_{frame}" for node in nodes.values() for frame in own)})


def _odrive_names(db: RigDatabase) -> frozenset[str]:
    """The DBC's CANSimple frames, by their own names and by command (both axes)."""
    matches = [m for m in (AXIS_MESSAGE.fullmatch(msg.name) for msg in db.messages) if m]
    return frozenset({*(m.group(0) for m in matches), *(m.group(2) for m in matches)})


def _shared(d: Mapping[str, Any]) -> dict[str, float]:
    """The `[drives]` fields every profile's drive takes, by the same names."""
    return {k: d[k] for k in ("torque_constant", "current_limit", "watchdog_timeout", "bus_voltage")}


def _odrive(d: Mapping[str, Any], db: RigDatabase) -> dict[str, Drive]:
    f = d["feedback"]
    periods = {
        "Get_Encoder_Estimates": f["encoder"],
        "Get_Torques": f["torques"],
        "Get_Iq": f["iq"],
        "Heartbeat": f["heartbeat"],
        "Get_Error": f["error"],
        "Get_Bus_Voltage_Current": f["bus_voltage"],
    }
    return {
        side: ODriveAxis(
            DRIVE_NODES[side],
            db=db,
            **_shared(d),
            current_time_constant=d["current_time_constant"],
            counts_per_rev=d["encoder_cpr"],
            periods=periods,
            phase=d[f"phase_{side}"],
        )
        for side in SIDES
    }


def _mit(d: Mapping[str, Any], db: RigDatabase) -> dict[str, Drive]:
    m = d["mit"]
    ranges = _mit_ranges(m)
    return {
        side: MitDrive(
            MIT_DRIVE_NODES[side],
            motor_id=m[f"node_{side}"],
            master_id=m["master_id"],
            ranges=ranges,
            **_shared(d),
            loop_period=1.0 / m["loop_hz"],
            counts_per_rev=m["counts_per_rev"],
            phase=d[f"phase_{side}"],
        )
        for side in SIDES
    }


def _cia402(d: Mapping[str, Any], db: RigDatabase) -> dict[str, Drive]:
    c = d["cia402"]
    return {
        side: Cia402Drive(
            CIA402_DRIVE_NODES[side],
            node_id=c[f"node_{side}"],
            rated_torque=c["rated_torque"],
            max_torque=c["max_torque"],
            counts_per_rev=d["encoder_cpr"],
            **_shared(d),
            cycle_period=c["sync_period"],
            sync_loss_periods=c["sync_loss_periods"],
            heartbeat_period=c["heartbeat"],
        )
        for side in SIDES
    }


def _mit_ranges(m: Mapping[str, Any]) -> MitRanges:
    return MitRanges(p_max=m["p_max"], v_max=m["v_max"], kp_max=m["kp_max"], kd_max=m["kd_max"], t_max=m["t_max"])


def _mit_decoder(d: Mapping[str, Any]) -> FrameDecoder:
    m = d["mit"]
    return mit_decoder({side: m[f"node_{side}"] for side in SIDES}, m["master_id"], _mit_ranges(m))


def _cia402_decoder(d: Mapping[str, Any]) -> FrameDecoder:
    return cia402_decoder({side: d["cia402"][f"node_{side}"] for side in SIDES})


PROFILES: dict[str, Profile] = {  # its description file in can_dbc/: ODrive's DBC, mit.py, the CiA 402 EDS
    "odrive": Profile(_odrive, _odrive_names),
    "mit": Profile(_mit, lambda db: _named(MIT_FRAMES, MIT_DRIVE_NODES, ("reply",)), _mit_decoder),
    "cia402": Profile(
        _cia402, lambda db: _named(cia402_services(), CIA402_DRIVE_NODES, ("NMT", "SYNC")), _cia402_decoder
    ),
}


def build_drives(drives: Mapping[str, Any], db: RigDatabase) -> dict[str, Drive]:
    """The two drives of the resolved `[drives]` table's profile, by side."""
    name = drives["profile"]
    if name not in PROFILES:
        raise KeyError(f"drives.profile: unknown profile {name!r}; one of {sorted(PROFILES)}")
    return PROFILES[name].build(drives, db)


def frame_profiles(db: RigDatabase, name: str) -> tuple[str, ...] | None:
    """The profiles whose frames `name` names, in registry order; None when it names a frame of
    no drive (the IMU's, or none at all: the injector says which)."""
    profiles = tuple(p for p, profile in PROFILES.items() if name in profile.frame_names(db))
    return profiles or None
