"""The time plots: tilt, heading, velocity (each with its reference), wheel torques (commanded
and delivered), friction use and bus load on the run's tab, the controller's internals on
their own, each group on one time axis with the events marked on it.

Each plot draws from a named ColumnDataSource (`plant`, `bus`, `commanded`,
`controller/<name>`, `event-marks`, `fault-windows`); a `Lane` fills one from a feed's
buffer, and the browser's tests read them by name. `PLOTS` lists every plot's lines (which
column, label, colour), so what the page shows is read here in one place.
"""

from __future__ import annotations

import html
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from bokeh.layouts import column, row
from bokeh.models import ColumnDataSource, DataRange1d, Div, Range1d, Spacer
from bokeh.models.layouts import Column
from bokeh.models.ranges import Range
from bokeh.models.renderers import GlyphRenderer
from bokeh.plotting import figure

from rig.dashboard.buffers import Columns, Rolling, stride_for
from rig.dashboard.events import COLOURS, MARKED, fault_windows, kind
from rig.dashboard.frames import frame, keeps
from rig.dashboard.signals import BUS_COLUMNS, PLANT_COLUMNS, RunSetup, bus_view, plant_view

MAX_POINTS = 1000  # points per line over a window, whatever the rate: the server decimates to it
LEFT, RIGHT = "#1f77b4", "#ff7f0e"  # left and right wheel, in every plot
SIGNAL, REFERENCE = "#1f77b4", "#555555"
PLOT_HEIGHT, INTERNALS_HEIGHT = 150, 130
INTERNALS_PER_ROW = 3
MARKS_WINDOWS = 2  # the events marked on a time axis: those of the last two windows


def rollover(rows: int) -> int:
    """The rows a browser's source keeps for a window of `rows`: a window, a twentieth more and
    ten (the rate it comes from wobbles), so that every row it holds is on screen. Each row held
    costs the browser at every update (its glyphs' data, spatial index and mapping)."""
    return rows + rows // 20 + 10


@dataclass(frozen=True)
class Line:
    column: str
    label: str
    colour: str = SIGNAL
    dash: str = "solid"


@dataclass(frozen=True)
class Plot:
    name: str
    y_label: str
    source: str  # "plant" or "bus"
    lines: tuple[Line, ...]
    min_span: float  # the y axis spans at least this much: noise around a constant is not a signal
    step: bool = False  # a value per period, drawn as steps (the bus load of the second before t)
    include: tuple[float, ...] = ()  # values the y axis always shows (friction use: 0, and 1, sliding)


PLOTS = (
    Plot(
        "tilt",
        "tilt [deg]",
        "plant",
        (Line("alpha", "tilt alpha"), Line("alpha_ref", "reference (upright)", REFERENCE, "dashed")),
        1.0,
    ),
    Plot(
        "heading",
        "heading [deg]",
        "plant",
        (Line("theta", "heading theta"), Line("theta_ref", "reference", REFERENCE, "dashed")),
        2.0,
    ),
    Plot(
        "velocity",
        "velocity [m/s]",
        "plant",
        (Line("v", "speed v"), Line("v_ref", "reference", REFERENCE, "dashed")),
        0.2,
    ),
    Plot(
        "torque",
        "wheel torque [N m]",
        "plant",
        (Line("tau_L", "left, delivered", LEFT), Line("tau_R", "right, delivered", RIGHT)),
        0.5,
    ),
    Plot(
        "friction",
        "friction use [1]",
        "plant",
        (Line("friction_use", "|F_lat| / (mu_static F_normal); 1: sliding", "#2ca02c"),),
        1.0,
        include=(0.0, 1.0),
    ),
    Plot(
        "bus", "bus load [%]", "bus", (Line("load", "worst 100 ms window of each period", "#17becf"),), 10.0, step=True
    ),
)
COMMANDED = (Line("tau_L", "left, commanded", LEFT, "dashed"), Line("tau_R", "right, commanded", RIGHT, "dashed"))
"""The torque plot's other lines: the controller's own tau_L and tau_R (controller/<name>)."""


def empty(columns: Sequence[str]) -> dict[str, np.ndarray]:
    return {c: np.empty(0) for c in columns}


class Lane:
    """One buffer drawn through one source: each update the rows since the last (streamed, the
    oldest rolling out past a window of rows: `rollover`), or the whole window again when the
    page starts over (another rig, a new run, another window, a jump in a replay).

    The rollover never goes down while a lane streams: BokehJS does not shorten a typed-array
    column that is longer than a stream's rollover (it overwrites all but its last rows), so a
    rollover of 1510 after one of 1511 left the browser's last row stale for good, and the rows
    behind it shifted into the middle of the line at each stream, while the server's copy (and
    the page's acknowledgements) went on. The rate the rollover comes from wobbles (a dropped
    sample, or the rounding of a sum of steps, moves rate * window across a whole number)."""

    def __init__(self, source: ColumnDataSource, view: Callable[[Columns], Mapping[str, Any]]) -> None:
        self.source = source
        self.view = view
        self._buffer: Rolling | None = None
        self._key: tuple[int, int] = (0, 0)
        self._next = 0
        self._rollover = 0

    def show(self, buffer: Rolling, t_end: float, window: float, fresh: bool) -> None:
        rate = buffer.rate()
        stride = stride_for(rate, window, MAX_POINTS)
        key = (stride, len(buffer.columns))
        rows = MAX_POINTS if rate is None else math.ceil(rate * window / stride)
        if fresh or buffer is not self._buffer or key != self._key:
            self._buffer, self._key, self._rollover = buffer, key, 0
            self._next, cols = buffer.read(t_from=t_end - window, t_to=t_end, stride=stride)
            self.source.data = dict(self.view(cols))
            return
        self._next, cols = buffer.read(since=self._next, t_to=t_end, stride=stride)
        self._rollover = max(self._rollover, rollover(rows))
        if len(cols["t"]):
            self.source.stream(dict(self.view(cols)), rollover=self._rollover)

    def shown(self, t_end: float, window: float) -> Mapping[str, Any]:
        """The columns over the window ending at t_end, as they were sent (empty before the first show)."""
        if self._buffer is None:
            return {}
        _, cols = self._buffer.read(t_from=t_end - window, t_to=t_end, stride=self._key[0])
        return self.view(cols)


class TimeAxis:
    """The time axis of a group of plots (a rolling window, moved by the page), with the
    events marked on it: fault windows shaded, the other marked events as thin lines."""

    def __init__(self, suffix: str = "") -> None:
        self.x_range = Range1d(0.0, 10.0)
        self.marks = ColumnDataSource({"t": [], "colour": [], "name": []}, name=f"event-marks{suffix}")
        self.faults = ColumnDataSource({"start": [], "end": [], "fault": []}, name=f"fault-windows{suffix}")
        self._shown: tuple[Any, ...] = ()  # the marks as last sent
        self._windows: dict[str, list[Any]] = {}  # the fault windows as last sent
        self._drawn: list[tuple[GlyphRenderer, ColumnDataSource]] = []  # the strips and spans, and what they draw

    def figure(
        self, y_label: str, height: int, name: str, y_range: Range | None = None, time_labels: bool = True
    ) -> figure:
        """A plot on this axis (its y range auto, in the browser, unless given); with `time_labels`
        False, its time grid without the axis itself (the plots above the bottom one of a stack: an
        axis is measured again at every paint)."""
        p = figure(
            height=height,
            x_range=self.x_range,
            y_range=y_range or DataRange1d(),
            sizing_mode="stretch_width",
            tools="",
            toolbar_location=None,
            name=name,
            min_border_left=70,
            x_axis_location="below" if time_labels else None,
        )
        p.yaxis.axis_label = y_label
        p.yaxis.axis_label_text_font_size = "11px"
        p.yaxis.major_label_text_font_size = "10px"
        if time_labels:
            p.xaxis.major_label_text_font_size = "10px"
        strips = p.vstrip(x0="start", x1="end", source=self.faults, fill_color=COLOURS["fault"], fill_alpha=0.12,
                          line_alpha=0)  # fmt: skip
        spans = p.vspan(x="t", source=self.marks, line_color="colour", line_width=1.2, line_alpha=0.8)
        self._drawn += [(strips, self.faults), (spans, self.marks)]
        self._hide_empty()
        return p

    def _hide_empty(self) -> None:
        """Strips and spans with nothing to draw are hidden: the browser paints every visible
        renderer of a plot at each update, empty or not, and restyles it first (docs/dashboard.md)."""
        for renderer, source in self._drawn:
            shown = len(next(iter(source.data.values()), ())) > 0
            if renderer.visible != shown:
                renderer.visible = shown

    def follow(self, t_end: float, window: float) -> None:
        """The window ending at t_end (from 0 until the run is a window long)."""
        start = max(t_end - window, 0.0)
        if (start, start + window) != (self.x_range.start, self.x_range.end):
            self.x_range.update(start=start, end=start + window)

    def show_events(self, events: Sequence[Mapping[str, Any]], t_end: float, window: float) -> None:
        """Every fault's window, and the marks of the last MARKS_WINDOWS windows: each plot draws
        every mark it is sent at every paint, and a page sends the marks at most once a second."""
        windows = fault_windows(events, t_end)
        marked = [e for e in events if kind(e) in MARKED and e["t"] >= t_end - MARKS_WINDOWS * window]
        shown = (len(marked), marked[-1]["t"] if marked else None)
        if shown != self._shown:
            self._shown = shown
            self.marks.data = {
                "t": [e["t"] for e in marked],
                "colour": [COLOURS[kind(e)] for e in marked],
                "name": [e["name"] for e in marked],
            }
        if windows != self._windows:
            self._windows = windows
            self.faults.data = windows
        self._hide_empty()


class TimePlots:
    """The run's plots, their sources and lanes; `commanded` is the torque plot's dashed lines."""

    def __init__(self, setup: Callable[[], RunSetup]) -> None:
        self.axis = TimeAxis()
        self.sources = {
            "plant": ColumnDataSource(plant_view(empty(PLANT_COLUMNS), RunSetup()), name="plant"),
            "bus": ColumnDataSource(bus_view(empty(BUS_COLUMNS)), name="bus"),
            "commanded": ColumnDataSource(empty(("t", "tau_L", "tau_R")), name="commanded"),
        }
        self.plant = Lane(self.sources["plant"], lambda cols: plant_view(cols, setup()))
        self.bus = Lane(self.sources["bus"], bus_view)
        self.commanded = Lane(self.sources["commanded"], lambda cols: {c: cols[c] for c in ("t", "tau_L", "tau_R")})
        self.y_ranges = {plot.name: Range1d(*frame(0.0, 0.0, plot.min_span)) for plot in PLOTS}
        self.figures = {plot.name: self._draw(plot) for plot in PLOTS}
        self.figures["bus"].xaxis.axis_label = "simulated time [s]"
        self.figures["friction"].line(x=[-1e9, 1e9], y=[1.0, 1.0], color="#2ca02c", line_dash="dotted")
        self.key = Div(text=key_html(), sizing_mode="stretch_width", name="plot-key")
        self.layout = column(self.key, *self.figures.values(), sizing_mode="stretch_width")

    def _draw(self, plot: Plot) -> figure:
        p = self.axis.figure(
            plot.y_label, PLOT_HEIGHT, f"plot-{plot.name}", self.y_ranges[plot.name], time_labels=plot is PLOTS[-1]
        )
        for line in lines_of(plot):
            source = self.sources[source_of(plot, line)]
            style = {"color": line.colour, "line_dash": line.dash, "line_width": 1.5}
            if plot.step:
                p.step("t", line.column, source=source, mode="before", **style)
            else:
                p.line("t", line.column, source=source, **style)
        return p

    def frame_y(self, t_end: float, window: float) -> None:
        """Each plot's y range, set here (rig.dashboard.frames): around what its lines show over
        the window, moved only when that leaves it or shrinks to a small part of it."""
        shown = {"plant": self.plant, "bus": self.bus, "commanded": self.commanded}
        cols = {name: lane.shown(t_end, window) for name, lane in shown.items()}
        for plot in PLOTS:
            values = [np.asarray(plot.include, dtype=float)]
            values += [cols[source_of(plot, line)].get(line.column, np.empty(0)) for line in lines_of(plot)]
            finite = np.concatenate(values)
            finite = finite[np.isfinite(finite)]
            if not len(finite):
                continue
            lo, hi, y = float(finite.min()), float(finite.max()), self.y_ranges[plot.name]
            if not keeps(lo, hi, y.start, y.end, plot.min_span):
                start, end = frame(lo, hi, plot.min_span, old=(y.start, y.end))
                y.update(start=start, end=end)


def lines_of(plot: Plot) -> tuple[Line, ...]:
    return plot.lines + (COMMANDED if plot.name == "torque" else ())


def source_of(plot: Plot, line: Line) -> str:
    """The name of the source a plot's line draws from."""
    return "commanded" if line in COMMANDED else plot.source


def key_html() -> str:
    """What each plot's lines are, as a static line of HTML above the plots, drawn once: a Bokeh
    legend on each plot is measured again at every paint (docs/dashboard.md)."""

    def sample(line: Line) -> str:
        stroke = f"border-top:2px {line.dash} {line.colour}"  # Bokeh's dash names are CSS border styles
        swatch = f"<span style='display:inline-block;width:20px;vertical-align:middle;{stroke}'></span>"
        return f"<span style='white-space:nowrap'>{swatch} {html.escape(line.label)}</span>"

    groups = [f"<b>{plot.name}</b> " + " &ensp;".join(sample(line) for line in lines_of(plot)) for plot in PLOTS]
    return "<div style='font-size:11px;line-height:17px;color:#333'>" + " &emsp; ".join(groups) + "</div>"


class InternalsPlots:
    """`controller/<name>`: one small plot per numeric field, added as the fields show up."""

    def __init__(self, name: str, axis: TimeAxis) -> None:
        self.name = name
        self.source = ColumnDataSource({"t": np.empty(0)}, name=f"controller/{name}")
        self.lane = Lane(self.source, dict)
        self.fields: list[str] = []
        self._axis = axis
        self._figures: list[figure] = []
        self.layout: Column = column(sizing_mode="stretch_width")

    def show_fields(self, fields: Sequence[str]) -> None:
        """A plot for each field not drawn yet (the lane has put it in the source already)."""
        new = [f for f in fields if f != "t" and f not in self.fields]
        for field in new:
            p = self._axis.figure(field, INTERNALS_HEIGHT, f"internal-{self.name}-{field}")
            p.line("t", field, source=self.source, color=SIGNAL, line_width=1.4)
            self._figures.append(p)
            self.fields.append(field)
        if new:
            per_row = INTERNALS_PER_ROW
            rows = [self._figures[i : i + per_row] for i in range(0, len(self._figures), per_row)]
            rows[-1] = rows[-1] + [Spacer(sizing_mode="stretch_width") for _ in range(per_row - len(rows[-1]))]
            self.layout.children = [row(*r, sizing_mode="stretch_width") for r in rows]
