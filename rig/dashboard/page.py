"""One browser tab: its layout and the tick that brings it up to date.

Every TICK_MS the page reads its feed (a live rig, or a replay) up to its time `t_end` (the
rig's newest sample live; the time slider in a replay) and sends the browser only what
changed, and only for the tab in view (the run, or the controller's internals): the rows
that came since the last update, decimated on the server to about MAX_POINTS a window
(`plots.Lane`), the status line and the robot when they changed, and the event log and the
marks at most every EVENTS_PERIOD (what an update costs the browser: docs/dashboard.md). The
browser's copies are bounded too (a source rolls over at a window's rows), so a tab left
open for an hour holds a window, not the hour.

Flow control: the browser acknowledges each update once it has applied it (`ticks`, below),
and the page sends no new one before that (or ACK_TIMEOUT): a slow tab gets fewer, larger
updates instead of a queue that grows, and never holds up the rig or another tab, each of
which is served on its own. A tick held back for an acknowledgement is made up as soon as the
acknowledgement comes, not a whole TICK_MS later: a tab that was late once is not shown a tick
older data for it. The page reads its widgets (rig picked, window, tab, replay
time) and writes nothing anywhere but to its own browser: it is read-only.
"""

from __future__ import annotations

import html
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from bokeh.document import Document
from bokeh.layouts import column, row
from bokeh.models import (
    ColumnDataSource,
    CustomJS,
    DataTable,
    Div,
    HTMLTemplateFormatter,
    NumberFormatter,
    RadioButtonGroup,
    Slider,
    TableColumn,
    TabPanel,
    Tabs,
    Toggle,
)

from rig.dashboard.events import COLOURS, LOGGED, describe, kind
from rig.dashboard.feed import MAX_WINDOW, Feed
from rig.dashboard.plots import InternalsPlots, TimeAxis, TimePlots
from rig.dashboard.robot import Extent, RobotPicture
from rig.dashboard.signals import RunSetup
from rig.dashboard.status import StatusLine
from rig.dashboard.template import PAGE

TICK_MS = 100
DEFAULT_WINDOW = 10.0  # s
LOG_ROWS = 200  # events the log shows, newest first
SPEEDS = (0.25, 1.0, 4.0)  # replay speeds offered
RIG_COLUMNS = ("rig", "scenario", "controller", "mode", "state")
RUN_TAB = 0  # the tabs: the run's (0), the controller's internals (1)
NO_INTERNALS = "<i>none yet: the controller publishes them (controller/&lt;name&gt;) once it runs</i>"
EVENTS_PERIOD = 1.0  # s: the event log and the marks are sent at most this often (and on a fresh start)
PATH_STRIDE = 10  # the top view's frame is fitted to every 10th row of its path
ACK_TIMEOUT = 2.0  # s without the browser's acknowledgement before the next update goes anyway
ACK_JS = "ticks.tags = [ticks.data.sent[0]]"  # run by the browser once it has applied an update


def table(source: ColumnDataSource, **kwargs: Any) -> DataTable:
    """A DataTable that shows its source's new rows even when their number did not change
    (Bokeh's table redraws when its view's indices change, which a same-length update does not)."""
    t = DataTable(source=source, **kwargs)
    source.js_on_change("data", CustomJS(args={"view": t.view}, code="view.change.emit()"))
    return t


class Page:
    """The widgets, plots and picture of one tab, and its tick."""

    def __init__(self, doc: Document, feeds: Callable[[], Mapping[str, Feed]], where: str, replay: bool) -> None:
        self._feeds = feeds
        self._replay = replay
        self._feed: Feed | None = None
        self._seen: tuple = ()  # (feed, run, setup, window, tab) of the last update: a change starts over
        self._t_end = 0.0
        self._picked: str | None = None
        self._rows: list[dict] = []  # the rig list as last sent
        self._log_key: tuple = ()  # the event log as last sent
        self._events_at = -EVENTS_PERIOD  # when the events (log and marks) were last looked at
        self._events_state = ""  # the rig's state then: its end is logged at once
        self._last_update = self._sent_at = time.monotonic()
        self._sent = 0  # updates sent; the browser acknowledges each one in `ticks.tags`
        self._held = False  # a tick found the last update unacknowledged
        self.ticks = ColumnDataSource({"sent": [0]}, name="ticks", tags=[0])
        self.ticks.js_on_change("data", CustomJS(args={"ticks": self.ticks}, code=ACK_JS))
        self.ticks.on_change("tags", self._acknowledged)

        self.status = StatusLine()
        self.plots = TimePlots(lambda: self._feed.setup if self._feed else RunSetup())
        self.robot = RobotPicture(self.plots.sources["plant"])
        self.internals_axis = TimeAxis("-internals")
        self.internals: dict[str, InternalsPlots] = {}
        self.internals_box = column(Div(text=NO_INTERNALS, name="no-internals"), sizing_mode="stretch_width")
        self.rigs = ColumnDataSource({c: [] for c in RIG_COLUMNS}, name="rigs")
        self.log = ColumnDataSource(
            {c: [] for c in ("t", "kind", "colour", "source", "name", "details")}, name="event-log"
        )
        self.window = Slider(
            start=2, end=MAX_WINDOW, step=1, value=DEFAULT_WINDOW, title="window [s]", width=220, name="window"
        )
        self.time = Slider(
            start=0,
            end=1,
            step=0.01,
            value=0,
            title="replay time [s]",
            sizing_mode="stretch_width",
            name="replay-time",
            visible=replay,
        )
        self.play = Toggle(label="▶ play / ❚❚ pause", active=False, width=150, name="play", visible=replay)
        self.speed = RadioButtonGroup(labels=[f"x{s:g}" for s in SPEEDS], active=1, name="speed", visible=replay)
        self.tabs = Tabs(
            tabs=[
                TabPanel(child=self._run_tab(), title="run"),
                TabPanel(child=self.internals_box, title="controller internals"),
            ],
            sizing_mode="stretch_width",
            name="tabs",
        )
        title = Div(
            text=f"<b style='font-size:18px'>wiprig dashboard</b> &nbsp; "
            f"<span style='color:#666'>{html.escape(where)}</span>",
            sizing_mode="stretch_width",
        )
        rig_list = table(
            source=self.rigs,
            columns=[TableColumn(field=c, title=c) for c in RIG_COLUMNS],
            height=80,
            index_position=None,
            reorderable=False,
            sizing_mode="stretch_width",
            name="rig-list",
        )
        controls = row(self.window, self.play, self.speed, self.time, sizing_mode="stretch_width")
        doc.add_root(column(title, rig_list, controls, self.status.figure, self.tabs, sizing_mode="stretch_width"))
        doc.add_root(self.ticks)  # drawn by nothing: a root of its own, so that it is synced
        doc.title = "wiprig dashboard"
        doc.template = PAGE
        doc.add_periodic_callback(self.tick, TICK_MS)

    def _run_tab(self) -> row:
        """The plots, and beside them the robot from the side and from above, and the event log."""
        coloured = HTMLTemplateFormatter(template="<b style='color:<%= colour %>'><%= value %></b>")
        columns = [
            TableColumn(field="t", title="t [s]", formatter=NumberFormatter(format="0.000"), width=60),
            TableColumn(field="kind", title="kind", formatter=coloured, width=100),
            *(TableColumn(field=c, title=c, width=w) for c, w in (("source", 80), ("name", 110), ("details", 245))),
        ]
        log = table(
            source=self.log,
            columns=columns,
            height=300,
            width=420,
            index_position=None,
            reorderable=False,
            name="events",
        )
        side = column(self.robot.side_view, self.robot.top_view, Div(text="<b>events</b>"), log, width=430)
        return row(self.plots.layout, side, sizing_mode="stretch_width")

    # -- the tick --------------------------------------------------------------------------------

    def tick(self) -> None:
        """Bring the page up to date, unless the browser has not applied the last update yet."""
        now = time.monotonic()
        acked = self.ticks.tags[0] if self.ticks.tags else 0
        self._held = acked != self._sent and now - self._sent_at < ACK_TIMEOUT
        if self._held:
            return  # a slow tab: its next update brings the rows of the ticks it missed
        elapsed, self._last_update = now - self._last_update, now
        self._update(elapsed)
        self._sent, self._sent_at = self._sent + 1, now
        self.ticks.data = {"sent": [self._sent]}

    def _acknowledged(self, _attr: str, _old: Any, _new: Any) -> None:
        """The browser has applied the last update: a tick held back for it is made up now."""
        if self._held:
            self._held = False
            self.ticks.document.add_next_tick_callback(self.tick)

    def _update(self, elapsed: float) -> None:
        feed = self._pick(dict(self._feeds()))
        if feed is None:
            self.status.show(None, "", "waiting for a rig (its liveliness token wiprig/<rig>/alive)")
            return
        window, tab = float(self.window.value), self.tabs.active
        t_end = self._clock(feed, elapsed)
        seen = (feed, feed.run, feed.setup, window, tab)
        fresh = seen != self._seen or t_end < self._t_end or t_end - self._t_end > window
        self._feed, self._seen, self._t_end = feed, seen, t_end
        self.status.show(feed.status(t_end), feed.state)
        if tab == RUN_TAB:
            self._show_run(feed, t_end, window, fresh)
        else:
            self._show_internals(feed, t_end, window, fresh)
        self._show_events(feed, t_end, window, fresh)

    def _show_events(self, feed: Feed, t_end: float, window: float, fresh: bool) -> None:
        """The event log and the marks on the time axis, at most every EVENTS_PERIOD: on a loaded
        machine a real-time controller's input goes stale and comes back twice a second, and a
        new table and new marks at every update cost the browser more than the plots did. A
        fresh start, and the rig's state changing (its end), are shown at once."""
        now = time.monotonic()
        if not fresh and feed.state == self._events_state and now - self._events_at < EVENTS_PERIOD:
            return
        self._events_at, self._events_state = now, feed.state
        events = feed.events.upto(t_end)
        if self.tabs.active == RUN_TAB:
            self.plots.axis.show_events(events, t_end, window)
            self._show_log(feed, events)
        else:
            self.internals_axis.show_events(events, t_end, window)

    def _pick(self, feeds: Mapping[str, Feed]) -> Feed | None:
        """The rig picked in the list: the one clicked, else the first running one, else the first."""
        names = sorted(feeds)
        rows = [feeds[name].row() for name in names]
        if rows != self._rows:
            self._rows = rows
            self.rigs.data = {c: [r[c] for r in rows] for c in RIG_COLUMNS}
        clicked = [names[i] for i in self.rigs.selected.indices if i < len(names)]
        if clicked:
            self._picked = clicked[0]
        if self._picked not in feeds:
            running = [name for name in names if feeds[name].state == "running"]
            self._picked = (running or names or [None])[0]
        wanted = [names.index(self._picked)] if self._picked in names else []
        if self.rigs.selected.indices != wanted:
            self.rigs.selected.indices = wanted
        return feeds.get(self._picked) if self._picked else None

    def _clock(self, feed: Feed, elapsed: float) -> float:
        """Live: the rig's newest sample. Replay: the time slider, moved on while playing."""
        end = feed.end_time()
        if not self._replay:
            return end
        if self.time.end != end:
            self.time.update(end=end, value=min(DEFAULT_WINDOW, end))
        if self.play.active:
            speed = SPEEDS[self.speed.active if self.speed.active is not None else 1]
            value = min(self.time.value + elapsed * speed, end)
            self.time.value = value
            if value >= end:
                self.play.active = False
        return float(self.time.value)

    def _show_run(self, feed: Feed, t_end: float, window: float, fresh: bool) -> None:
        self.plots.plant.show(feed.plant, t_end, window, fresh)
        self.plots.bus.show(feed.bus, t_end, window, fresh)
        commanding = [b for b in feed.controllers.values() if {"tau_L", "tau_R"} <= set(b.columns)]
        if commanding:
            self.plots.commanded.show(commanding[0], t_end, window, fresh)
        self.plots.axis.follow(t_end, window)
        self.plots.frame_y(t_end, window)
        self.robot.show(feed.plant.latest(t_end), feed.setup, self._path(feed, t_end, window))

    @staticmethod
    def _path(feed: Feed, t_end: float, window: float) -> Extent | None:
        """The x, y extent of the path the top view shows (the plant source's rows: a window), from
        every PATH_STRIDE-th row."""
        _, cols = feed.plant.read(t_from=t_end - window, t_to=t_end, stride=PATH_STRIDE)
        x, y = cols["x"], cols["y"]
        if not len(x) or not (np.isfinite(x).all() and np.isfinite(y).all()):
            return None
        return float(x.min()), float(x.max()), float(y.min()), float(y.max())

    def _show_log(self, feed: Feed, events: list[dict]) -> None:
        key = (id(feed.events), len(events), events[-1]["t"] if events else None)
        if key == self._log_key:
            return
        self._log_key = key
        newest = [e for e in reversed(events) if kind(e) in LOGGED][:LOG_ROWS]
        self.log.data = {
            "t": [e["t"] for e in newest],
            "kind": [kind(e) for e in newest],
            "colour": [COLOURS[kind(e)] for e in newest],
            "source": [e["source"] for e in newest],
            "name": [e["name"] for e in newest],
            "details": [describe(e["details"]) for e in newest],
        }

    def _show_internals(self, feed: Feed, t_end: float, window: float, fresh: bool) -> None:
        """A group of plots per controller of this feed; those of other feeds hidden."""
        for name, plots in self.internals.items():
            plots.layout.visible = name in feed.controllers
        for name, buffer in list(feed.controllers.items()):
            plots = self.internals.get(name)
            if plots is None:
                plots = self.internals[name] = InternalsPlots(name, self.internals_axis)
                groups = [c for c in self.internals_box.children if c.name != "no-internals"]
                self.internals_box.children = [*groups, Div(text=f"<b>controller/{name}</b>"), plots.layout]
            plots.lane.show(buffer, t_end, window, fresh)
            plots.show_fields(buffer.columns)
        self.internals_axis.follow(t_end, window)
