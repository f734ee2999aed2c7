"""Faults: what goes wrong on the bus, in the devices, in the IMU and on the floor.

`parse_fault` reads the command line's fault texts, `Fault` is a scenario's
`[[fault]]` table, `FaultInjector` applies them to a run; `rig.faults.matrix`
runs every controller against a set of them (`sets/`).
"""

from rig.errors import FaultError
from rig.faults.catalogue import (
    Fault,
    FaultInjector,
    format_fault,
    parse_fault,
    validate_fault,
)

__all__ = ["Fault", "FaultError", "FaultInjector", "format_fault", "parse_fault", "validate_fault"]
