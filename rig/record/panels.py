"""What report.png draws besides the signals: the run's faults, events and timing, and the scales
and legends that keep every panel readable. rig.record.report lays the panels out; this module
draws on them.

- Fault windows (summary.json's faults.injected) are shaded on every time panel, one colour
  per fault, named once in the top panel's legend; an instant fault (a push) is a line.
- The events strip puts events.jsonl on one row per kind (faults, drive trips, arming, stale
  input, slip, bus errors, a lost controller, the fall); a kind with a start and an end (slip,
  stale input) is a bar, the others are ticks. Every row is drawn, so an empty one says "none".
- The lateness panel (real-time runs) shows the summary's lateness figures against the step.
  The master keeps the per-step lateness in memory only; a record of it (time, lateness per
  step) would let this panel draw it against time like the others.
- Scales: no panel zooms into round-off (MIN_SPAN: a heading that never turns stays a flat
  line, not 1e-15 of noise); the friction panel is scaled to the friction actually used, with a
  gauge beside it that shows the same peak against the limit; the x-y path is drawn to equal
  scale, fitted to the path with a margin. Legends sit outside the panels, right of them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

FRICTION_LIMIT = 1.0  # friction_use at which the wheels slip sideways (plant-model.md)
MIN_SPAN = {  # the least y span of a common panel, in its units: finer is round-off, not signal
    "tilt": 1.0,  # deg
    "heading": 5.0,  # deg
    "speed": 0.1,  # m/s
    "torque": 0.5,  # N m
}
FRICTION_MIN_TOP = 0.01  # the friction axis' least top: a friction use under it is none to speak of
HEADROOM = 1.15  # a data-scaled axis ends this factor above the data's peak
PATH_MARGIN = 0.08  # of the path's larger extent, around the x-y path
MIN_PATH_SPAN = 0.5  # m: the least extent of either x-y axis (a robot that stood still is a point)
FAULT_COLOURS = colormaps["Set2"].colors  # pale, and apart from the curves' C0, C1, ...
FAULT_ALPHA = 0.3
LEGEND = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "borderaxespad": 0.0, "fontsize": 8}


@dataclass(frozen=True)
class FaultWindow:
    label: str  # the fault as `--fault` text
    start: float
    end: float  # == start for an instant

    @property
    def gid(self) -> str:
        """The shading's matplotlib id, by which a test finds it."""
        return f"fault {self.label}"


def fault_windows(summary: Mapping[str, Any], t_end: float) -> list[FaultWindow]:
    """summary.json's injected faults that began within the run, each ending at its t_end or,
    without one (a fault to the end of the run), at t_end."""
    injected = (summary.get("faults") or {}).get("injected") or []
    return [
        FaultWindow(f["fault"], f["t_start"], min(t_end, f["t_end"] if f["t_end"] is not None else math.inf))
        for f in injected
        if f["t_start"] <= t_end
    ]


def shade_faults(ax: Axes, windows: Sequence[FaultWindow]) -> None:
    """Each window on a time panel, unlabelled: `fault_legend` names them once, for the figure."""
    for i, w in enumerate(windows):
        if w.end > w.start:
            ax.axvspan(w.start, w.end, color=_colour(i), alpha=FAULT_ALPHA, linewidth=0, gid=w.gid)
        else:  # behind the curves and the events' ticks, as the spans are
            ax.axvline(w.start, color=_colour(i), linewidth=2.0, zorder=0.5, gid=w.gid)


def fault_legend(ax: Axes, windows: Sequence[FaultWindow]) -> None:
    """One entry per fault window, above `ax` (the top panel) and across it: the faults named
    once for the whole figure, clear of the curves and of the panel's own legend."""
    if not windows:
        return
    handles = [
        Patch(color=_colour(i), alpha=FAULT_ALPHA)
        if w.end > w.start
        else Line2D([], [], color=_colour(i), linewidth=2.0)
        for i, w in enumerate(windows)
    ]
    legend = ax.legend(
        handles,
        [f"fault {w.label}" for w in windows],
        loc="lower left",
        bbox_to_anchor=(0.0, 1.02),
        borderaxespad=0.0,
        ncols=min(len(windows), 3),
        fontsize=8,
    )
    legend.set_gid("faults")
    ax.add_artist(legend)  # kept when the panel's own legend is made
    legend.set_clip_on(False)  # add_artist clips it to the panel, which would leave it out of the layout


def _colour(i: int) -> tuple[float, float, float]:
    return FAULT_COLOURS[i % len(FAULT_COLOURS)]


@dataclass(frozen=True)
class EventRow:
    """One row of the events strip: the events.jsonl names it shows. With `until`, each of the
    names starts a bar that the next `until` event ends (or the run's end)."""

    label: str
    names: tuple[str, ...]
    until: str | None = None


EVENT_ROWS = (
    EventRow("fault start, end", ("fault_start", "fault_end")),
    EventRow("watchdog, Estop", ("watchdog", "estop")),
    EventRow("disarmed", ("disarmed", "arm_refused")),
    EventRow("(re-)armed", ("armed", "rearm")),
    EventRow("stale input", ("stale_input",), until="input_resumed"),
    EventRow("slip", ("slip_start",), until="slip_stop"),
    EventRow("bus error", ("bus_error", "can_bus_error")),
    EventRow("controller lost", ("controller_lost",), until="controller_back"),
    EventRow("fall", ("fall",)),
)


Bars = list[tuple[float, float]]  # (start, length) of each, as broken_barh takes them


def event_marks(row: EventRow, events: Sequence[Mapping[str, Any]], t_end: float) -> tuple[list[float], Bars]:
    """(instants, bars) of one row, from events in time order."""
    instants: list[float] = []
    bars: Bars = []
    opened: float | None = None
    for e in events:
        if e["name"] in row.names:
            if row.until is None:
                instants.append(e["time"])
            elif opened is None:
                opened = e["time"]
        elif e["name"] == row.until and opened is not None:
            bars.append((opened, e["time"] - opened))
            opened = None
    if opened is not None:
        bars.append((opened, t_end - opened))
    return instants, bars


def draw_events(ax: Axes, events: Sequence[Mapping[str, Any]], t_end: float) -> None:
    """The events strip: EVENT_ROWS top to bottom, each row's count in its label."""
    events = sorted(events, key=lambda e: e["time"])
    labels = []
    for i, row in enumerate(EVENT_ROWS):
        y = len(EVENT_ROWS) - 1 - i
        instants, bars = event_marks(row, events, t_end)
        colour = f"C{i % 10}"
        if bars:
            ax.broken_barh(bars, (y - 0.3, 0.6), color=colour, gid=f"events {row.label}")
        if instants:
            ax.plot(
                instants,
                [y] * len(instants),
                "|",
                color=colour,
                markersize=10,
                markeredgewidth=1.5,
                gid=f"events {row.label}",
            )
        labels.append(f"{row.label} ({len(instants) + len(bars)})")
    ax.set_yticks(range(len(EVENT_ROWS)), labels[::-1], fontsize=8)
    ax.set_ylim(-0.6, len(EVENT_ROWS) - 0.4)
    ax.set_ylabel("events")


def draw_lateness(ax: Axes, realtime: Mapping[str, Any] | None, policy: str) -> None:
    """A real-time run's lateness figures from the summary, against one step (the deadline)."""
    ax.set_ylabel("lateness")
    if not realtime or not realtime.get("steps"):
        ax.text(0.5, 0.5, "no lateness figures in the summary", transform=ax.transAxes, ha="center", va="center")
        return
    names = ("median", "p99", "max")
    values = [realtime["p50_us"], realtime["p99_us"], realtime["max_us"]]
    floor = 0.1  # us: the axis' left end; a value under it is written, not drawn
    ax.barh(names, [max(v, floor) for v in values], color="C0", height=0.6)
    for y, v in enumerate(values):
        ax.text(max(v, floor), y, f" {_duration_us(v)}", va="center", fontsize=8)
    ax.axvline(
        realtime["step_us"],
        color="red",
        linestyle=":",
        linewidth=1.0,
        label=f"one step ({_duration_us(realtime['step_us'])}): the deadline",
    )
    ax.set_xscale("log")
    ax.set_xlim(left=floor, right=max(*values, realtime["step_us"]) * 5)  # room for the values' text
    ax.invert_yaxis()
    ax.set_xlabel("lateness of a step's start [us] (per-step lateness is not in the record: summary figures)")
    steps, overruns = realtime["steps"], realtime["overruns"]
    ax.set_title(
        f"real time: {overruns} of {steps} steps overran ({overruns / steps:.1%}), "
        f"{realtime['skipped_steps']} skipped; overrun policy {policy}",
        fontsize=9,
        loc="left",
    )


def _duration_us(us: float) -> str:
    return f"{us / 1000:.3g} ms" if us >= 1000 else f"{us:.3g} us"


def draw_friction(ax: Axes, t: np.ndarray, y: np.ndarray) -> None:
    """friction_use on an axis scaled to it (with the limit line when it is in range), and a gauge
    right of the panel with the run's peak against the limit: both read, whatever the scale."""
    peak = float(y.max()) if len(y) else 0.0
    ax.plot(t, y, linewidth=0.8, label="friction_use")
    top = max(peak * HEADROOM, FRICTION_MIN_TOP)
    if top >= FRICTION_LIMIT:
        ax.axhline(FRICTION_LIMIT, color="red", linestyle=":", linewidth=0.8, label="friction limit")
        top = max(top, FRICTION_LIMIT * 1.05)
    ax.set_ylim(0.0, top)
    ax.set_ylabel("friction use [1]")
    gauge = ax.inset_axes((1.01, 0.0, 0.018, 0.5), gid="friction gauge")
    gauge.bar([0.0], [peak], width=1.0, color="C0")
    gauge.axhline(FRICTION_LIMIT, color="red", linewidth=1.5)
    gauge.set_ylim(0.0, FRICTION_LIMIT * 1.05)
    gauge.set_xticks([])
    gauge.set_yticks([0.0, FRICTION_LIMIT], ["0", "limit"], fontsize=7)
    gauge.yaxis.tick_right()
    gauge.set_title(f"peak\n{peak:.3f}", fontsize=7)


def at_least(ax: Axes, span: float) -> None:
    """Widen the y axis about its middle to `span` if it is narrower."""
    lo, hi = ax.get_ylim()
    if hi - lo < span:
        middle = 0.5 * (lo + hi)
        ax.set_ylim(middle - 0.5 * span, middle + 0.5 * span)


def path_limits(x: np.ndarray, y: np.ndarray) -> tuple[tuple[float, float], tuple[float, float]]:
    """(x limits, y limits) of an x-y path: its extent plus a margin, at least MIN_PATH_SPAN each."""
    if not len(x):
        return (-0.5 * MIN_PATH_SPAN, 0.5 * MIN_PATH_SPAN), (-0.5 * MIN_PATH_SPAN, 0.5 * MIN_PATH_SPAN)
    pad = PATH_MARGIN * max(float(np.ptp(x)), float(np.ptp(y)), MIN_PATH_SPAN)
    limits = []
    for values in (x, y):
        lo, hi = float(values.min()) - pad, float(values.max()) + pad
        if hi - lo < MIN_PATH_SPAN:
            middle = 0.5 * (lo + hi)
            lo, hi = middle - 0.5 * MIN_PATH_SPAN, middle + 0.5 * MIN_PATH_SPAN
        limits.append((lo, hi))
    return limits[0], limits[1]


def path_aspect(x: np.ndarray, y: np.ndarray) -> float:
    """Height over width of the x-y path's limits, which the panel's box takes (report.py sizes
    the panel by it, so the box fills its slot)."""
    (x0, x1), (y0, y1) = path_limits(x, y)
    return (y1 - y0) / (x1 - x0)


def fit_path(ax: Axes, x: np.ndarray, y: np.ndarray) -> None:
    """Equal scale on both axes, fitted to the path (path_limits): the panel's box takes the
    path's shape, where "datalim" would pad the path out to the box with empty ground."""
    xlim, ylim = path_limits(x, y)
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal", adjustable="box")


def legend_outside(ax: Axes) -> None:
    """The panel's legend right of it, where it covers no curve."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**LEGEND)
