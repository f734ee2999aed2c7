"""What every drive adapter is, and what it may use of its node (see controllers.drives)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import can

from can_dbc.errors import WiprigError
from controllers.estimator import WheelEncoder

SIDES = ("left", "right")


@dataclass
class NodeLink:
    """What an adapter may use of its node: its sender, its event list and counters, and
    whether the node wants its drives armed now (not in its safe state, not crashed)."""

    send: Callable[[int, bytes], None]
    events: list[tuple[float, str, dict]]
    counters: Counter[str]
    may_rearm: Callable[[], bool]


class DriveAdapter(Protocol):
    """The two wheel drives of one profile, as the node drives them."""

    encoders: dict[str, WheelEncoder]  # by side, "left" and "right": turns and turns/s relative to the body

    @property
    def frame_ids(self) -> frozenset[int]:
        """The IDs of the drives' frames it reads (handed to `handle`)."""
        ...

    def handle(self, msg: can.Message, now: float) -> None:
        """One data frame of `frame_ids`; a malformed one is counted and dropped."""
        ...

    def arm(self, side: str, now: float) -> None:
        """Bring the wheel's drive to where it gives torque, from a zero command."""
        ...

    def torque(self, side: str, tau: float) -> None:
        """Command the wheel's torque [N m], positive forward."""
        ...

    def commanded(self, now: float) -> None:
        """Both wheels' torques of a control cycle are sent (CiA 402: the SYNC that applies them)."""
        ...

    def safe(self) -> None:
        """Zero torque, then stop both drives."""
        ...


class DriveProfileError(WiprigError, ValueError):
    """The resolved `[drives]` table names a profile the controllers cannot speak."""
