"""What each campaign worker runs as it starts (Dask's worker `preload`): python-can imported
without its MF4 support, which a record loads when its scenario asks for an MF4 bus log
(can_dbc/mf4.py).

A worker is a rig process, and python-can imports asammdf (with pandas and sympy) at `import can`
wherever asammdf is installed: in a worker that imports the engine, 2.2 s of CPU and a 277 MB
peak with it, 1.3 s and 177 MB without (this machine). The engine's LocalCluster preloads this
file by its path (rig.campaign.engine.PRELOAD), so that nothing of the rig is imported before it.
"""

from __future__ import annotations

from typing import Any

from can_dbc.mf4 import import_can_without_mf4


def dask_setup(worker: Any) -> None:
    """Called by Dask in the worker's process as it starts, before its first task."""
    import_can_without_mf4()
