"""wiprig: a hardware-in-the-loop rig for two-wheeled self-balancing robots."""

from rig import compiled

compiled.install()  # before any module of the hot path is imported: compiled or source (rig/compiled.py)
