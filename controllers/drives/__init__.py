"""The controller's side of each drive profile: how a node arms, commands and reads its drives.

The node (controllers/node.py) runs the law and knows nothing of a drive family; a
`DriveAdapter` turns its three requests (arm a wheel, give it a torque, make both safe) into
the profile's frames and its feedback frames into the estimator's wheel encoders. Each
adapter uses only `can_dbc` (the profile's description), never the rig: it is what a robot's
own software would send. `ADAPTERS` is the one registry, keyed like the rig's
`rig.devices.profiles.PROFILES`, by the resolved `[drives] profile`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from can_dbc.codec import RigDatabase
from controllers.drives.base import DriveAdapter, DriveProfileError, NodeLink
from controllers.drives.cia402 import Cia402Adapter
from controllers.drives.mit import MitAdapter
from controllers.drives.odrive import ODriveAdapter

__all__ = ["ADAPTERS", "DriveAdapter", "DriveProfileError", "NodeLink", "make_adapter", "torque_limit"]

AdapterClass = type[ODriveAdapter] | type[MitAdapter] | type[Cia402Adapter]
ADAPTERS: dict[str, AdapterClass] = {"odrive": ODriveAdapter, "mit": MitAdapter, "cia402": Cia402Adapter}


def adapter_class(drives: Mapping[str, Any]) -> AdapterClass:
    """The adapter class for the resolved `[drives]` table's profile."""
    name = drives.get("profile")
    if name is None:
        raise DriveProfileError("drives.profile: missing from the scenario document: give a resolved scenario")
    if name not in ADAPTERS:
        raise DriveProfileError(f"drives.profile: the controllers speak {sorted(ADAPTERS)}, not {name!r}")
    return ADAPTERS[name]


def make_adapter(drives: Mapping[str, Any], link: NodeLink, db: RigDatabase) -> DriveAdapter:
    """The adapter for the resolved `[drives]` table, sending through `link`."""
    return adapter_class(drives)(drives, link, db)


def torque_limit(drives: Mapping[str, Any]) -> float:
    """The largest torque [N m] the profile's drives give, from the resolved `[drives]` table."""
    return adapter_class(drives).torque_limit(drives)
