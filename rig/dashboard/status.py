"""The status line: simulated time, real-time factor, lateness, bus load, the controller's
state, the rig's, and the active faults, problems in colour.

It is drawn on a canvas (text glyphs of one source named `status`), not written as HTML:
a Bokeh Div whose text changes makes the browser lay the whole page out again, every
plot included, which at ten updates a second was most of what the page cost.
"""

from __future__ import annotations

import math

from bokeh.models import ColumnDataSource, Range1d
from bokeh.plotting import figure

from rig.dashboard.feed import Status

GREY, DARK, GOOD, WARN, BAD = "#777777", "#222222", "#2ca02c", "#ff7f0e", "#d62728"
CONTROLLER_COLOURS = {"armed": GOOD, "stale input": WARN}  # anything else (safe, lost) is BAD
# about one character's width of the label's and of the value's font [px]: each item is placed
# after the one before it (a canvas has no text flow)
LABEL_PX, VALUE_PX, GAP_PX = 7.0, 8.6, 26.0


class StatusLine:
    """The line's canvas and its source; `show` redraws it only when a value changed."""

    def __init__(self) -> None:
        self.source = ColumnDataSource({c: [] for c in ("label", "value", "colour", "at", "value_at")}, name="status")
        p = figure(
            height=34,
            sizing_mode="stretch_width",
            x_range=Range1d(0, 1),
            y_range=Range1d(0, 1),
            tools="",
            toolbar_location=None,
            min_border=0,
            background_fill_color="#f4f6f8",
            outline_line_color=None,
            name="status-line",
            x_axis_location=None,  # no axes: each would be measured again at every paint
            y_axis_location=None,
        )
        p.grid.visible = False
        common = {"source": self.source, "text_baseline": "middle"}
        p.text(0, 0.5, text="label", x_offset="at", text_color=GREY, text_font_size="13px", **common)
        p.text(0, 0.5, text="value", x_offset="value_at", text_color="colour", text_font_size="14px",
               text_font_style="bold", **common)  # fmt: skip
        self.figure = p
        self._shown: tuple | None = None

    def show(self, s: Status | None, rig: str, waiting: str = "") -> None:
        """The line for status `s` of a rig in state `rig`; `waiting` alone when there is no rig yet."""
        items = [("", waiting, GREY)] if s is None else status_items(s, rig)
        shown = tuple(items)
        if shown == self._shown:
            return
        self._shown = shown
        at, value_at, x = [], [], 10.0
        for label, value, _ in items:
            at.append(x)
            value_at.append(x + LABEL_PX * (len(label) + 1) if label else x)
            x = value_at[-1] + VALUE_PX * len(value) + GAP_PX
        self.source.data = {
            "label": [i[0] for i in items],
            "value": [i[1] for i in items],
            "colour": [i[2] for i in items],
            "at": at,
            "value_at": value_at,
        }


def status_items(s: Status, rig: str) -> list[tuple[str, str, str]]:
    """(label, value, colour) of each item, in the line's order."""
    load = "-" if s.bus_load is None or math.isnan(s.bus_load) else f"{100 * s.bus_load:.1f} %"
    return [
        ("simulated time", f"{s.t:.2f} s", DARK),
        ("real-time factor", "-" if s.rtf is None else f"{s.rtf:.2f}", DARK),
        ("lateness", s.lateness, DARK),
        ("bus load", load, DARK),
        ("controller", s.controller, CONTROLLER_COLOURS.get(s.controller, BAD)),
        ("rig", rig, BAD if rig == "ended" else DARK),
        ("faults", ", ".join(s.faults) if s.faults else "none", BAD if s.faults else DARK),
        *([("events lost", str(s.events_lost), WARN)] if s.events_lost else []),
    ]
