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
from rig.devices.cia402 import CIA402_DRIVE_NODES
from rig.devices.mit import MIT_DRIVE_NODES
from rig.record.reader import SIDE_NAMES, RunReader, Stream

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
        """`name` is a frame's name as the record reader gives it (a DBC message, CiA402_L_TPDO1,
        MIT_L_reply); a drive frame's name alone (Get_Encoder_Estimates, TPDO1, reply) means both drives."""
        drives = {f"Axis{node}" for node in AXIS.values()} | {*CIA402_DRIVE_NODES.values(), *MIT_DRIVE_NODES.values()}
        names = [n for n in self.frames if n == name or (n.endswith("_" + name) and n[: -len(name) - 1] in drives)]
        if not names:
            raise self.fail(f"frame {name} never appeared on the bus")
        return FrameRequirement(self, name, {n: self.frames[n] for n in names})

    def drive(self, side: str) -> DriveRequirement:
        """`side`: "left" or "right", a drive of the run's profile (scenario.toml's drives.profile)."""
        if side not in SIDE_LETTERS:
            raise KeyError(f"no drive {side!r}; the drives are {sorted(SIDE_LETTERS)}")
        has_scenario = (self.folder / "scenario.toml").is_file()
        return DriveRequirement(self, side, self.record.scenario.drives.profile if has_scenario else "odrive")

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


def _odrive_idle(run: Run, side: str, after: float) -> float | None:
    """The first Heartbeat at or after `after` whose Axis_State is IDLE."""
    name = f"Axis{AXIS[side]}_Heartbeat"
    idle = rig_database().choice(name, "Axis_State", "IDLE")
    return next((t for t, v in run.frames.get(name, []) if t >= after and v["Axis_State"] == idle), None)


def _cia402_idle(run: Run, side: str, after: float) -> float | None:
    """The first statusword (TPDO 1) at or after `after` that is not OPERATION ENABLED, or the
    first EMCY with an error (a fault: a drive whose master fell silent sends no more TPDOs,
    since they go out on the master's SYNC, but its RPDO deadline raises one)."""
    node = CIA402_DRIVE_NODES[SIDE_LETTERS[side]]
    times = [t for t, v in run.frames.get(f"{node}_TPDO1", []) if t >= after and v["Statusword"] & 0x6F != 0x27]
    times += [t for t, v in run.frames.get(f"{node}_EMCY", []) if t >= after and v["code"]]
    return min(times, default=None)


def _mit_idle(run: Run, side: str, after: float) -> float | None:
    """The first plant step at or after `after` with no torque at all from the motor: its
    watchdog's zero command (a commanded 0 N m is half a 12-bit step off zero), or rest. The
    motor sends nothing of its own, so a silent master leaves nothing on the bus to tell it by."""
    t, tau = run.signals["time"], run.signals[f"tau_{SIDE_LETTERS[side]}"]
    zero = np.flatnonzero((t >= after) & (tau == 0.0))
    return float(t[zero[0]]) if len(zero) else None


SIDE_LETTERS = {name: letter for letter, name in SIDE_NAMES.items()}  # "left" -> "L"
IDLE = {  # drive profile -> (what idle is, the first time at or after `after` the side's drive was)
    "odrive": ("IDLE", _odrive_idle),
    "cia402": ("out of OPERATION ENABLED", _cia402_idle),
    "mit": ("without torque", _mit_idle),
}


@dataclass(frozen=True)
class DriveRequirement:
    run: Run
    side: str
    profile: str

    def is_idle_within(self, delay: float, after: float) -> None:
        """The drive stops giving torque no later than `delay` after `after`, by what its
        profile shows of it: ODrive a Heartbeat in IDLE, CiA 402 a statusword out of OPERATION
        ENABLED or a fault's EMCY, an MIT motor no torque on its wheel (plant.csv)."""
        what, first_idle = IDLE[self.profile]
        first = first_idle(self.run, self.side, after)
        if first is None or first - after > delay:
            seen = "never" if first is None else f"only at t = {first:.3f} s"
            raise self.run.fail(
                f"the {self.side} drive ({self.profile}) must be {what} within {delay * 1e3:g} ms "
                f"after t = {after:g} s, but was {seen}"
            )
