"""The root of the project's one error hierarchy.

Every error a user can cause (a bad scenario field, a fault text, a bus that
cannot be opened, an unknown controller, a missing FMU) is a `WiprigError`:
the CLI, `python -m controllers` and the pytest plugin catch this one class
and print its one-line message. It lives here, in the package both sides
share, so that `controllers` (which imports nothing from `rig`) raises the
same kind of error as the rig, as python-can roots its errors in `CanError`.
"""

from __future__ import annotations


class WiprigError(Exception):
    """An error the user can fix; its message is one line that names the field, file or value."""

    exit_code = 2
    """The command line's exit status for this error."""


class DatabaseError(WiprigError):
    """A DBC file is missing or does not hold what the rig expects."""


class BusOpenError(WiprigError):
    """The bus could not be opened; the message says which interface and channel, and why."""


class FrameError(WiprigError, ValueError):
    """A payload that does not have the layout its protocol defines (a wrong length), or values
    that protocol cannot carry; the message names the frame and the field."""
