"""Axis ranges the server sets, and moves seldom.

A range that follows its data at every update (Bokeh's `DataRange1d`, computed in the browser)
gives its axis new tick labels at nearly every update of a rolling window, and the browser
measures the labels and lays the plot out again each time: the top view's auto-ranging cost
about a quarter of an update (docs/dashboard.md). A frame here is kept while what it shows is
inside it and fills a fair part of it; else a new one is taken around the data, of a round
size (1, 2 or 5 times a power of ten), so its tick labels are round too.
"""

from __future__ import annotations

import math

USE, FILL = 0.7, 0.2  # a new frame: the data spans 70 % of it; kept while the data spans 20 % or more
MARGIN = 0.05  # of a frame's size, kept behind data that moves on


def round_up(x: float) -> float:
    """The next of 1, 2, 5 times a power of ten at or above x (x > 0): round frame sizes."""
    decade = 10 ** math.floor(math.log10(x))
    return next(m * decade for m in (1, 2, 5, 10) if m * decade >= x * (1 - 1e-9))


def keeps(lo: float, hi: float, start: float, end: float, min_span: float = 0.0) -> bool:
    """Whether a frame from start to end still does for data from lo to hi: the data inside it
    and spanning more than FILL of it (or, when the data spans less than min_span, min_span
    does: noise around a constant is not a signal). Data that is not a number keeps any frame."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return True
    return start <= lo and hi <= end and max(hi - lo, min_span) > FILL * (end - start)


def frame(lo: float, hi: float, min_span: float = 0.0, old: tuple[float, float] | None = None) -> tuple[float, float]:
    """A new frame (start, end) for data from lo to hi, its size a round number at or above the
    span (at least min_span) over USE: centred on the data, unless the data left the `old` frame
    through one side only (a heading that ramps, a robot driving off), where the new one has the
    data at its other side, its room ahead of the data, so it is kept for longer."""
    span = max(hi - lo, min_span)
    size = round_up(span / USE) if span > 0 else 1.0  # a single value, no floor: a frame of 1 around it
    margin = MARGIN * size
    if old is not None and hi > old[1] and lo >= old[0]:
        return lo - margin, lo - margin + size
    if old is not None and lo < old[0] and hi <= old[1]:
        return hi + margin - size, hi + margin
    centre = (lo + hi) / 2
    return centre - size / 2, centre + size / 2
