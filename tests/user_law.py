"""A user's control law as its own source file: written outside the repository by the tests
that give the rig a law of the user's (tests/test_user_controller.py in-process, and
tests/vcan/test_cross_process.py as a node process over vcan0)."""

from __future__ import annotations

from pathlib import Path

LAW = '''
"""A user's law: the rig's LQR with this user's own weights, and what it reports."""

from controllers.laws.lqr import LQR


class Upright:
    name = "upright"

    def __init__(self, model, period, tilt_weight=200.0):
        self.lqr = LQR(model, period=period, q=(4.0, 10.0, tilt_weight, 1.0, 50.0, 2.0))

    def control(self, x, ref):
        return self.lqr.control(x, ref)

    def internals(self):
        return {"k_alpha": float(self.lqr.K[0, 2])}
'''


def write_law(folder: Path) -> str:
    """The law written as FOLDER/userlaw/law.py; its `--controller` text (FILE:CLASS)."""
    (folder / "userlaw").mkdir(parents=True, exist_ok=True)
    path = folder / "userlaw" / "law.py"
    path.write_text(LAW)
    return f"{path}:Upright"
