"""The drive profiles: the one registry of how the rig builds its two wheel drives.

A profile is a drive family the rig emulates (its protocol, its description file in
`can_dbc/`); the scenario's `[drives] profile` names one. Like python-can's interface
registry, this is the only place that maps a name to an implementation: the master builds
its drives here and the scenario checks names here, so a profile is added by writing its
`Drive` module and one entry below (docs/devices.md).

A builder takes the scenario's resolved `[drives]` table as plain data (this layer sits
below the scenario schema) and the rig's database, and gives the drives by side, "L" then "R".
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from can_dbc.codec import RigDatabase
from can_dbc.mit import MitRanges
from rig.devices.base import Drive
from rig.devices.cia402 import CIA402_DRIVE_NODES, Cia402Drive
from rig.devices.mit import MIT_DRIVE_NODES, MitDrive
from rig.devices.odrive import DRIVE_NODES, ODriveAxis

SIDES = ("L", "R")


DriveBuilder = Callable[[Mapping[str, Any], RigDatabase], dict[str, Drive]]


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
            torque_constant=d["torque_constant"],
            current_limit=d["current_limit"],
            current_time_constant=d["current_time_constant"],
            watchdog_timeout=d["watchdog_timeout"],
            bus_voltage=d["bus_voltage"],
            counts_per_rev=d["encoder_cpr"],
            periods=periods,
            phase=d[f"phase_{side}"],
        )
        for side in SIDES
    }


def _mit(d: Mapping[str, Any], db: RigDatabase) -> dict[str, Drive]:
    m = d["mit"]
    ranges = MitRanges(p_max=m["p_max"], v_max=m["v_max"], kp_max=m["kp_max"], kd_max=m["kd_max"], t_max=m["t_max"])
    return {
        side: MitDrive(
            MIT_DRIVE_NODES[side],
            motor_id=m[f"node_{side}"],
            master_id=m["master_id"],
            ranges=ranges,
            torque_constant=d["torque_constant"],
            current_limit=d["current_limit"],
            loop_period=1.0 / m["loop_hz"],
            watchdog_timeout=d["watchdog_timeout"],
            bus_voltage=d["bus_voltage"],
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
            torque_constant=d["torque_constant"],
            current_limit=d["current_limit"],
            watchdog_timeout=d["watchdog_timeout"],
            cycle_period=c["sync_period"],
            sync_loss_periods=c["sync_loss_periods"],
            heartbeat_period=c["heartbeat"],
            bus_voltage=d["bus_voltage"],
        )
        for side in SIDES
    }


PROFILES: dict[str, DriveBuilder] = {  # its description file in can_dbc/: ODrive's DBC, mit.py, the CiA 402 EDS
    "odrive": _odrive,
    "mit": _mit,
    "cia402": _cia402,
}


def build_drives(drives: Mapping[str, Any], db: RigDatabase) -> dict[str, Drive]:
    """The two drives of the resolved `[drives]` table's profile, by side."""
    name = drives["profile"]
    if name not in PROFILES:
        raise KeyError(f"drives.profile: unknown profile {name!r}; one of {sorted(PROFILES)}")
    return PROFILES[name](drives, db)
