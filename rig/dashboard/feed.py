"""`Feed`: one run as a page reads it, the same for a live rig (`live.RigFeed`, filled from
Zenoh) and a finished one (`replay.Replay`, filled from its record).

A feed holds rolling columns (plant, bus, one per controller), the event log and the run's
setup (names, references, robot size), and says what the status line shows at a time t.
Only where the run's timing comes from differs between the two (`timing`): the rig's
`timing` key live, summary.json in a record.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from rig.dashboard.buffers import Rolling
from rig.dashboard.events import EventLog
from rig.dashboard.signals import BUS_COLUMNS, PLANT_COLUMNS, RunSetup

CAPACITY = 60_000  # rows of each live buffer: 10 min of plant samples at 100 Hz, 60 s at 1 kHz
MAX_WINDOW = 60.0  # s, the widest window a page offers (the buffers hold it at 1 kHz)


@dataclass(frozen=True)
class Status:
    """The status line at one time: simulated time, real-time factor, lateness, bus load,
    active faults and the controller's state."""

    t: float
    rtf: float | None
    lateness: str
    bus_load: float | None  # fraction of the bitrate
    faults: tuple[str, ...]
    controller: str
    events_lost: int = 0  # events that did not come (gaps in their seq): the log is short of them


class Feed:
    """One run's columns, events and setup; `run` counts the runs seen under one name, so a
    page knows to start over when the same rig id starts again."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.run = 0
        self.state = "running"
        self.clear()

    def clear(self) -> None:
        """Empty buffers and an unknown setup: a feed's start, and a live rig's next run."""
        self.setup = RunSetup()
        self.plant = Rolling(PLANT_COLUMNS, CAPACITY)
        self.bus = Rolling(BUS_COLUMNS, CAPACITY // 100)
        self.controllers: dict[str, Rolling] = {}
        self.events = EventLog()
        self.events_lost = 0

    def end_time(self) -> float:
        """The simulated time of the last plant sample (0 before the first)."""
        last = self.plant.latest()
        return last["t"] if last else 0.0

    def timing(self, t: float) -> tuple[float | None, str]:
        """(real-time factor, lateness as text) at t."""
        raise NotImplementedError

    def status(self, t: float) -> Status:
        bus = self.bus.latest(t)
        state = self.events.state_at(t)
        rtf, lateness = self.timing(t)
        return Status(
            t=t,
            rtf=rtf,
            lateness=lateness,
            bus_load=bus["load"] if bus else None,
            faults=tuple(state.faults),
            controller=state.controller,
            events_lost=self.events_lost,
        )

    def row(self) -> dict[str, Any]:
        """This run's line in the page's list of rigs."""
        s = self.setup
        return {
            "rig": self.name,
            "scenario": s.scenario,
            "controller": s.controller,
            "mode": s.mode,
            "state": self.state,
        }


def lateness_text(p99_us: float | None, max_us: float | None = None) -> str:
    """Lateness as the status line says it: the p99 when known (the rig's timing key has the
    last second's), else the maximum (a rig of an older version), else none: lockstep."""
    if p99_us is not None:
        return f"p99 {p99_us:.0f} µs"
    if max_us is not None:
        return f"max {max_us:.0f} µs"
    return "none (lockstep)"
