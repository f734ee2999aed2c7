"""What goes on the wire: the DBC files and the Python that reads them.

This package is the only thing the rig (`rig/`) and the code under test
(`controllers/`) share. The DBC files here are the single source of truth for
every CAN ID, node number, signal layout and scaling: the codec
(`can_dbc.codec`), the frame timing (`can_dbc.timing`), the protected-frame
profile (`can_dbc.protected`: alive counter and CRC) and the bus opener
(`can_dbc.bus`) read them, and nothing restates them.
"""

from __future__ import annotations

from pathlib import Path

DBC_DIR = Path(__file__).resolve().parent
"""The folder of the rig's DBC files (and `protected/`), in a checkout and in an installed wheel alike."""

CIA402_EDS = DBC_DIR / "wiprig_cia402.eds"
"""The CiA 402 drive's electronic data sheet: the rig's emulated drive and a controller's master read the same file."""
