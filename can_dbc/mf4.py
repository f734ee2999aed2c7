"""python-can's MF4 bus-log support, loaded when a log needs it instead of at `import can`.

python-can's `can.io.mf4` imports asammdf inside `import can` whenever it is installed, and
asammdf brings pandas and sympy with it: about a second of start-up on this machine, 40 s in the
emulated vcan guest, in every process, for one log format of four. The rig's command line and
the node process (`python -m controllers`) are started often (every CLI call, every node of a
cross-process run, every README block), and few of them write MF4. So their entry points import
python-can with asammdf out of sight (`import_can_without_mf4`), and the code that writes or
reads an MF4 log asks for it first (`load_mf4`): that runs python-can's MF4 module again with
asammdf in sight. Its writer and reader look asammdf up in that module when they are called, so
the classes python-can registered for the `.mf4` suffix work from then on.

A process that imported python-can before (a user's script, a pytest session) keeps it as it is.
"""

from __future__ import annotations

import importlib
import importlib.abc
import sys
from collections.abc import Sequence
from importlib.machinery import ModuleSpec
from types import ModuleType

from can_dbc.errors import WiprigError


class Mf4Unavailable(WiprigError):
    """An MF4 bus log was asked for where asammdf, which python-can writes and reads MF4 with, is missing."""


class _OutOfSight(importlib.abc.MetaPathFinder):
    """Finds asammdf nowhere: python-can's `try: import asammdf` then leaves MF4 unsupported."""

    def find_spec(
        self, fullname: str, path: Sequence[str] | None, target: ModuleType | None = None
    ) -> ModuleSpec | None:
        if fullname.partition(".")[0] == "asammdf":
            raise ModuleNotFoundError(f"{fullname} is loaded only for MF4 logs (can_dbc/mf4.py)", name=fullname)
        return None


def import_can_without_mf4() -> None:
    """Import python-can with its MF4 support left for `load_mf4`, unless it is imported already.
    For a process's entry point, before anything imports python-can; asammdf is importable again
    as soon as this returns."""
    if "can" in sys.modules:
        return
    finder = _OutOfSight()
    sys.meta_path.insert(0, finder)
    try:
        importlib.import_module("can")
    finally:
        sys.meta_path.remove(finder)


def load_mf4() -> None:
    """Make python-can's MF4 writer and reader work in this process (a no-op where they do)."""
    module = importlib.import_module("can.io.mf4")
    if getattr(module, "asammdf", None) is None:
        importlib.reload(module)
    if getattr(module, "asammdf", None) is None:
        raise Mf4Unavailable("an MF4 bus log needs asammdf (pip install asammdf), which is not installed here")
