"""`Rolling`: the bounded columns of numbers that the feeds fill and the pages read.

A live feed appends one row per telemetry sample on a Zenoh thread while every open page
reads from the Bokeh server's thread, so a buffer is locked, bounded (the last `capacity`
rows: memory stays flat however long the rig runs) and numbers its rows from 0 since it was
made, so that a page can ask for "the rows since the one I had" and send only those. A replay
builds one buffer from a whole record (`Rolling.from_columns`) and is read the same way.

Rows are kept in time order (a new run starts a new buffer), so a time window is two
binary searches. The storage is twice the capacity: rows are appended at the end and, when
it is full, the last `capacity` rows are copied back to the front, so the live rows are
always one contiguous slice (amortised O(1) per row, no modulo arithmetic on reads).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

Columns = dict[str, np.ndarray]
SAME_TIME = 1e-9  # s: a rig's simulated time is a sum of steps, so 6 s is 6.000000000000336: the same time


def number(value: Any) -> float:
    """A telemetry value as a float: booleans as 0/1, null (a NaN on the wire) and text as NaN."""
    if isinstance(value, bool):
        return float(value)
    if isinstance(value, (int, float)):
        return float(value)
    return math.nan


class Rolling:
    """The last `capacity` rows of named float columns, the first of which is the time `t`."""

    def __init__(self, columns: Iterable[str], capacity: int) -> None:
        names = list(columns)
        if not names or names[0] != "t":
            raise ValueError(f"the first column must be t, not {names[:1]}")
        self.capacity = capacity
        self._names = names
        self._index = {name: i for i, name in enumerate(names)}
        self._data = np.empty((len(names), 2 * capacity))
        self._start = self._end = 0  # the live rows are self._data[:, _start:_end]
        self._first_row = 0  # the number of the row at _start
        self._lock = threading.Lock()

    @classmethod
    def from_columns(cls, columns: Mapping[str, np.ndarray]) -> Rolling:
        """A full buffer holding these columns (all of one length, "t" first and sorted)."""
        buffer = cls(columns, max(len(columns["t"]), 1))
        rows = len(columns["t"])
        buffer._data[:, :rows] = np.vstack([np.asarray(c, dtype=float) for c in columns.values()])
        buffer._end = rows
        return buffer

    @property
    def columns(self) -> list[str]:
        return list(self._names)

    @property
    def rows(self) -> int:
        """How many rows were ever appended (the number the next row gets)."""
        return self._first_row + self._end - self._start

    def add_columns(self, names: Iterable[str]) -> None:
        """New columns (a controller's field that shows up late), NaN in the rows before."""
        with self._lock:
            new = [n for n in names if n not in self._index]
            if not new:
                return
            self._data = np.vstack([self._data, np.full((len(new), self._data.shape[1]), math.nan)])
            for name in new:
                self._index[name] = len(self._names)
                self._names.append(name)

    def append(self, values: Mapping[str, Any]) -> None:
        """One row: the values of the buffer's columns (a missing one is NaN, others are ignored)."""
        row = [number(values.get(name)) for name in self._names]
        with self._lock:
            if self._end == self._data.shape[1]:
                keep = self._end - self._start
                self._data[:, :keep] = self._data[:, self._start : self._end]
                self._start, self._end = 0, keep
            if len(row) != self._data.shape[0]:  # a column was added since the row was built
                row += [math.nan] * (self._data.shape[0] - len(row))
            self._data[:, self._end] = row
            self._end += 1
            if self._end - self._start > self.capacity:
                self._start += 1
                self._first_row += 1

    def read(
        self, since: int = 0, t_from: float = -math.inf, t_to: float = math.inf, stride: int = 1
    ) -> tuple[int, Columns]:
        """The rows numbered `since` or later with t_from <= t <= t_to, keeping the rows whose
        number is a multiple of `stride` (so that reads one after another decimate alike).
        Returns the number to give as `since` next time (one past the last row up to t_to)
        and the columns (copies)."""
        with self._lock:
            t = self._data[0, self._start : self._end]
            lo = max(since - self._first_row, int(np.searchsorted(t, t_from - SAME_TIME, "left")), 0)
            hi = max(int(np.searchsorted(t, t_to + SAME_TIME, "right")), lo)
            lo += -(self._first_row + lo) % stride
            block = self._data[:, self._start + lo : self._start + hi : stride].copy() if lo < hi else None
            names = list(self._names)
            nxt = self._first_row + hi
        if block is None:
            return nxt, {name: np.empty(0) for name in names}
        return nxt, dict(zip(names, block, strict=True))

    def latest(self, t_to: float = math.inf) -> dict[str, float] | None:
        """The last row with t <= t_to, as {column: value}; None before the first."""
        with self._lock:
            t = self._data[0, self._start : self._end]
            i = int(np.searchsorted(t, t_to + SAME_TIME, "right")) - 1
            if i < 0:
                return None
            return dict(zip(self._names, self._data[:, self._start + i].tolist(), strict=True))

    def rate(self) -> float | None:
        """Rows per second of t over what the buffer holds; None with fewer than two rows."""
        with self._lock:
            n = self._end - self._start
            if n < 2:
                return None
            span = self._data[0, self._end - 1] - self._data[0, self._start]
        return (n - 1) / span if span > 0 else None


def stride_for(rate: float | None, window: float, max_points: int) -> int:
    """Every how many rows a page keeps, so that a window holds about `max_points` of them
    (rounded, not ceiled: a rate that wobbles around a whole ratio must not flip the stride)."""
    if rate is None:
        return 1
    return max(1, round(rate * window / max_points))
