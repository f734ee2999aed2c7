"""The rig's errors: one hierarchy under `WiprigError`, which the CLI catches once.

Each class names the part that refused (a scenario field, a fault text, the
FMU, the telemetry, the record folder); its message is one line that names the
field, file or value, so the CLI prints it as is, with no traceback.
`WiprigError` itself lives in `can_dbc.errors`, the one package both the rig
and the controllers import, so a controller's error is one of these too.
"""

from __future__ import annotations

from can_dbc.errors import BusOpenError, DatabaseError, WiprigError

__all__ = [
    "BenchError",
    "BusLost",
    "BusOpenError",
    "DatabaseError",
    "FaultError",
    "PlantError",
    "RecordError",
    "RecordFolderInUse",
    "ScenarioError",
    "TelemetryError",
    "WiprigError",
]


class BusLost(RuntimeError):
    """The bus went away mid-run (raised by the master's loop); the record is closed with status
    `bus_lost`. Not a WiprigError: the run was carried out as far as the bus allowed."""


class ScenarioError(WiprigError, ValueError):
    """A scenario that cannot be used; the message is one line that names the field."""


class FaultError(WiprigError, ValueError):
    """A fault that cannot be used; the message is one line naming the fault and the field."""


class PlantError(WiprigError, RuntimeError):
    """The FMU is missing, damaged, or refused a call; the message carries what its logger said."""


class TelemetryError(WiprigError, RuntimeError):
    """Telemetry could not be opened (bad rig id, no free port, Zenoh refused the config)."""


class RecordError(WiprigError, OSError):
    """The run record's folder cannot be made or written."""


class RecordFolderInUse(RecordError, FileExistsError):
    """The record folder holds files already: a run record needs a folder of its own."""


class BenchError(WiprigError, RuntimeError):
    """A measured run did not do what it is measured for (it failed, or its robot fell)."""
