"""What an event means to the page: its kind (and colour), and the state of the run it leaves.

Events come from the rig (`wiprig/<rig>/events` live, events.jsonl in a record) as
{"t", "source", "name", "details"}. The page logs the kinds below and marks them on the
plots' time axis (a fault's start and end also shade its window); it logs a run's start and
end too, and leaves out the "info" events (arming, modes, errors cleared: a dozen at every
re-arm), whose outcome the status line's controller state says. The status
line's active faults and controller state are folded from the events up to the time shown
(`EventLog.state_at`), so a replay at time T says what the rig said at T.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

# Each kind's event names; a name not listed is "info" (arming, modes, errors cleared): neither logged nor marked.
NAMES = {
    "run": ("run_start", "run_end", "controller_heard"),
    "fault": ("fault_start", "fault_end"),
    "trip": ("watchdog", "estop", "dc_bus_under_voltage", "torque_rejected", "arm_refused", "fall", "controller_lost"),
    "slip": ("slip_start", "slip_stop"),
    "controller": ("stale_input", "input_resumed", "rearm", "stopped_sending", "controller_back"),
    "bus": ("can_bus_error", "can_status", "bus_error", "bus_recovered", "recv_error", "send_error"),
}
KINDS = {name: kind for kind, names in NAMES.items() for name in names}
COLOURS = {
    "fault": "#d62728",
    "trip": "#9467bd",
    "slip": "#ff7f0e",
    "controller": "#8c564b",
    "bus": "#17becf",
    "run": "#2ca02c",
    "info": "#7f7f7f",
}
LOGGED = set(NAMES)  # the kinds the event log shows
MARKED = LOGGED - {"run"}  # and those marked on the plots' time axis
DRIVE_DISARMS = {"watchdog", "estop", "disarmed", "dc_bus_under_voltage", "torque_rejected"}  # ODrive.disarm's events
LOG_LENGTH = 1000  # events a live feed keeps (a page shows the newest first)


def kind(event: Mapping[str, Any]) -> str:
    return KINDS.get(event["name"], "info")


def describe(details: Mapping[str, Any]) -> str:
    """An event's details in one line: key=value, the fault text first."""
    items = sorted(details.items(), key=lambda kv: kv[0] != "fault")
    return " ".join(f"{k}={v}" for k, v in items)


@dataclass
class RunState:
    """What the events so far leave standing: the active faults, each drive armed or not, a
    controller whose input went stale (it goes safe) or that the rig lost, and the run's end."""

    faults: dict[str, float] = field(default_factory=dict)  # fault text -> start time
    armed: dict[str, bool] = field(default_factory=dict)  # drive (ODrive_L, ODrive_R) -> armed
    stale: bool = False
    lost: bool = False
    ended: bool = False

    def apply(self, event: Mapping[str, Any]) -> None:
        name, source, details = event["name"], event["source"], event.get("details") or {}
        if name == "fault_start":
            self.faults[str(details.get("fault", "?"))] = event["t"]
        elif name == "fault_end":
            self.faults.pop(str(details.get("fault", "?")), None)
        elif name == "armed":
            self.armed[source] = True
        elif name in DRIVE_DISARMS and source.startswith("ODrive"):
            self.armed[source] = False
        elif name == "stale_input":
            self.stale = True
        elif name == "input_resumed":
            self.stale = False
        elif name == "controller_lost":
            self.lost = True
        elif name == "controller_back":
            self.lost = False
        elif name == "run_end":
            self.ended = True

    @property
    def controller(self) -> str:
        """armed (every drive armed, input fresh), stale input, lost, or safe (a drive idle)."""
        if self.stale:
            return "stale input"
        if self.lost:
            return "controller lost"
        if self.armed and all(self.armed.values()):
            return "armed"
        return "safe"


class EventLog:
    """A run's events in time order, appended from a Zenoh thread and read by the pages; the
    newest `maxlen` are kept (None: all, for a record), the state they leave is kept up to date."""

    def __init__(self, events: Iterable[Mapping[str, Any]] = (), maxlen: int | None = LOG_LENGTH) -> None:
        self._events: deque[dict[str, Any]] = deque(maxlen=maxlen)
        self._all_kept = maxlen is None
        self.state = RunState()
        self._lock = threading.Lock()
        for event in events:
            self.append(event)

    def append(self, event: Mapping[str, Any]) -> None:
        e = {
            "t": float(event["t"]),
            "source": str(event["source"]),
            "name": str(event["name"]),
            "details": dict(event.get("details") or {}),
        }
        with self._lock:
            self._events.append(e)
            self.state.apply(e)

    def upto(self, t: float) -> list[dict[str, Any]]:
        """The kept events at or before t, oldest first."""
        with self._lock:
            return [e for e in self._events if e["t"] <= t]

    def state_at(self, t: float) -> RunState:
        """The state the events up to t leave: the running one when t is past the last event,
        else folded again (a replay's earlier time; a record keeps every event for it)."""
        with self._lock:
            if not self._events or t >= self._events[-1]["t"] or not self._all_kept:
                return self.state
            state = RunState()
            for e in self._events:
                if e["t"] > t:
                    break
                state.apply(e)
            return state


def fault_windows(events: Iterable[Mapping[str, Any]], t_now: float) -> dict[str, list[Any]]:
    """Each fault's window [start, end] (a fault still active ends at t_now), as plot columns."""
    out: dict[str, list[Any]] = {"start": [], "end": [], "fault": []}
    open_at: dict[str, float] = {}
    for e in events:
        fault = str((e.get("details") or {}).get("fault", "?"))
        if e["name"] == "fault_start":
            open_at[fault] = e["t"]
        elif e["name"] == "fault_end" and fault in open_at:
            out["start"].append(open_at.pop(fault))
            out["end"].append(e["t"])
            out["fault"].append(fault)
    for fault, start in open_at.items():
        out["start"].append(start)
        out["end"].append(t_now)
        out["fault"].append(fault)
    return out
