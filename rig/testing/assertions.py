"""The run assertions behind the pytest plugin (rig.testing.plugin): a finished run as a
test sees it, and requirements on it that read like requirements.

    run.signal("alpha").after(2.0).stays_within(0.05)
    run.frame("Get_Encoder_Estimates").arrives_every(0.005, tolerance=0.05)
    run.drive("left").is_idle_within(0.15, after=3.0)

The record is read with rig.record.reader, as the report and `wiprig compare` read it.
A failing requirement says what was required, what happened, when, and where the
record is, so the failure is readable without opening the files.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from can_dbc.codec import rig_database
from rig.record.reader import RunReader, Stream

AXIS = rig_database().drive_nodes()  # {"left": 8, "right": 9}, from the DBC


class RequirementError(AssertionError):
    pass


class Run:
    """Signals by FMU name, frames by DBC message name, events and the summary of one record."""

    def __init__(self, folder: Path, shown_as: Path | None = None) -> None:
        """`shown_as`: the folder a failure message names, where it differs from where the record
        is read (the pytest plugin keeps a failed test's record under --rig-records)."""
        self.record = RunReader(folder)
        self.folder = self.record.folder
        self.shown_as = Path(shown_as) if shown_as is not None else self.folder
        self.summary: dict[str, Any] = self.record.summary

    @functools.cached_property
    def signals(self) -> dict[str, np.ndarray]:
        """Every column of plant.csv."""
        return self.record.plant.read()

    @property
    def frames(self) -> dict[str, Stream]:
        """Decoded data frames by message name, in time order (RunReader.frames)."""
        return self.record.frames

    @property
    def events(self) -> list[dict[str, Any]]:
        return self.record.events

    def signal(self, name: str) -> SignalRequirement:
        if name not in self.signals:
            raise KeyError(f"no signal {name!r} in {self.record.plant.path}; there are {sorted(self.signals)}")
        return SignalRequirement(self, name, self.signals["time"], self.signals[name])

    def frame(self, name: str) -> FrameRequirement:
        """`name` is a DBC message name; a drive command name alone (Get_Encoder_Estimates) means both axes."""
        names = [n for n in self.frames if n == name or n.split("_", 1)[-1] == name]
        if not names:
            raise self.fail(f"frame {name} never appeared on the bus")
        return FrameRequirement(self, name, {n: self.frames[n] for n in names})

    def drive(self, side: str) -> DriveRequirement:
        return DriveRequirement(self, side, self.frames.get(f"Axis{AXIS[side]}_Heartbeat", []))

    def fail(self, what: str) -> RequirementError:
        return RequirementError(f"{what} (record: {self.shown_as})")


@dataclass(frozen=True)
class SignalRequirement:
    run: Run
    name: str
    t: np.ndarray
    y: np.ndarray
    window: tuple[float, float] = (-np.inf, np.inf)

    def after(self, t0: float) -> SignalRequirement:
        return SignalRequirement(self.run, self.name, self.t, self.y, (t0, self.window[1]))

    def between(self, t0: float, t1: float) -> SignalRequirement:
        return SignalRequirement(self.run, self.name, self.t, self.y, (t0, t1))

    def stays_within(self, bound: float, around: float = 0.0) -> None:
        """|signal - around| <= bound over the window."""
        t, y = self._windowed()
        err = np.abs(y - around)
        if len(err) and err.max() > bound:
            i = int(np.argmax(err))
            raise self.run.fail(
                f"{self.name} must stay within {around:g} +/- {bound:g} {self._when()}, "
                f"but was {y[i]:.6g} at t = {t[i]:.3f} s"
            )

    def tracks(self, reference: np.ndarray | float, bound: float) -> None:
        """|signal - reference| <= bound over the window (reference sampled like the signal, or a constant)."""
        t, y = self._windowed()
        ref = np.broadcast_to(np.asarray(reference, dtype=float), self.y.shape)[self._mask()]
        err = np.abs(y - ref)
        if len(err) and err.max() > bound:
            i = int(np.argmax(err))
            raise self.run.fail(
                f"{self.name} must track its reference within {bound:g} {self._when()}, "
                f"but was {y[i]:.6g} against {ref[i]:.6g} at t = {t[i]:.3f} s"
            )

    def _mask(self) -> np.ndarray:
        return (self.t >= self.window[0]) & (self.t <= self.window[1])

    def _windowed(self) -> tuple[np.ndarray, np.ndarray]:
        m = self._mask()
        return self.t[m], self.y[m]

    def _when(self) -> str:
        t0, t1 = self.window
        if np.isfinite(t0) and np.isfinite(t1):
            return f"between {t0:g} s and {t1:g} s"
        return f"after {t0:g} s" if np.isfinite(t0) else "over the whole run"


@dataclass(frozen=True)
class FrameRequirement:
    run: Run
    name: str
    streams: dict[str, Stream]

    def arrives_every(self, period: float, tolerance: float = 0.05) -> None:
        """Every interval between consecutive frames within period * (1 +/- tolerance)."""
        for name, frames in self.streams.items():
            times = np.array([t for t, _ in frames])
            gaps = np.diff(times)
            bad = np.flatnonzero(np.abs(gaps - period) > tolerance * period)
            if len(gaps) == 0 or len(bad):
                i = int(bad[0]) if len(bad) else 0
                got = f"{gaps[i] * 1e3:.3f} ms after the frame at t = {times[i]:.4f} s" if len(gaps) else "one frame"
                raise self.run.fail(
                    f"frame {name} must arrive every {period * 1e3:g} ms +/- {tolerance:.0%}, but came {got}"
                )


@dataclass(frozen=True)
class DriveRequirement:
    run: Run
    side: str
    heartbeats: Stream

    def is_idle_within(self, delay: float, after: float) -> None:
        """The drive reports IDLE (Heartbeat Axis_State 1) no later than `delay` after `after`."""
        idle = rig_database().choice(f"Axis{AXIS[self.side]}_Heartbeat", "Axis_State", "IDLE")
        late = [(t, v) for t, v in self.heartbeats if t >= after]
        first = next((t for t, v in late if v["Axis_State"] == idle), None)
        if first is None or first - after > delay:
            seen = "never" if first is None else f"only at t = {first:.3f} s"
            raise self.run.fail(
                f"the {self.side} drive must be IDLE within {delay * 1e3:g} ms after t = {after:g} s, but was {seen}"
            )
