"""A run's summary figures, accumulated step by step so memory stays flat however long the run.

Fed every plant step (`plant_step`) and every CAN frame (`frame`) by the master;
`summary()` gives the figures for `summary.json`, `bus_load_series()` the bus
load per window for the report (one float per 100 ms: 10 000 for 1000 s).

Integrals use each sample's value over the time since the previous sample
(t_k - t_(k-1)), which is exact for the zero-order-held inputs and, for outputs
sampled every step, within one step of the continuous integral.

Bus load: classic CAN frame lengths with worst-case bit stuffing (`frame_bits`),
summed per window of `window` seconds aligned to t = 0, divided by what the
bitrate can carry in a window.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from can_dbc.timing import frame_bits

_frame_bits = functools.cache(frame_bits)  # a handful of distinct frames, looked up per frame


@dataclass
class _Stat:
    """Peak of |x| and the integral of x^2 dt (RMS = sqrt(integral / duration))."""

    peak: float = 0.0
    square_integral: float = 0.0
    duration: float = 0.0

    def add(self, x: np.ndarray, dt: np.ndarray) -> None:
        if len(x):
            self.peak = max(self.peak, float(np.abs(x).max()))
            self.square_integral += float(np.dot(x * x, dt))
            self.duration += float(dt.sum())

    def as_dict(self) -> dict[str, float]:
        rms = math.sqrt(self.square_integral / self.duration) if self.duration > 0 else abs(self.peak)
        return {"max": self.peak, "rms": rms}


@dataclass
class _IdStats:
    count: int = 0
    first: float = 0.0
    last: float = 0.0
    bits: int = 0


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """To [-pi, pi): a heading error of a full turn is no heading error."""
    return (a + math.pi) % (2 * math.pi) - math.pi


BLOCK = 1000  # samples (plant steps or frames) buffered before they are folded in with numpy


class Metrics:
    """Accumulates the run's figures; the tracking ones (tilt, heading and velocity error)
    only after `settling_time`, the others over the whole run. A run that is not longer than
    the settling time has no tracking figures: the summary gives them as None (null in
    summary.json), never as a 0 that reads like a perfect run.

    Samples are written into preallocated arrays and folded into the figures a block at a time
    with numpy: per sample that is one row assignment instead of a dozen Python float operations,
    at 1 kHz plus every frame a large part of a lockstep step. The arrays are filled as the
    samples come, so a fold is numpy on arrays (a fraction of a millisecond), not the conversion
    of a thousand tuples that stalled a real-time step for milliseconds. Every reader folds first."""

    # Plant signals read by plant_step: FMU input and output names.
    SIGNALS = ("alpha", "theta", "v", "tau_L", "tau_R", "friction_use", "slipping", "fallen")

    def __init__(self, bitrate: float, settling_time: float = 0.0, window: float = 0.1) -> None:
        self.bitrate = bitrate
        self.settling_time = settling_time
        self.window = window
        self._t: float | None = None
        self.tilt, self.heading_error, self.velocity_error = _Stat(), _Stat(), _Stat()
        self.torque = {"tau_L": _Stat(), "tau_R": _Stat()}
        self.friction_use_peak = 0.0
        self._fall_time: float | None = None
        self.slip_events = 0
        self.slip_time = 0.0
        self._slipping = False
        self._steps = np.empty((BLOCK, len(self.SIGNALS) + 3))  # rows (t, *SIGNALS, v_ref, theta_ref) not yet folded
        self._n_steps = 0
        # The first block is half as long: the folds then fall half a second off the whole seconds,
        # where the rig's bus snapshot folds the frames, and never add to that real-time step.
        self._fold_at = BLOCK // 2
        # bus: frames not yet folded
        self._frame_t = np.empty(BLOCK)
        self._frame_bits = np.empty(BLOCK, dtype=np.int64)
        self._frame_ids = np.empty(BLOCK, dtype=np.int64)  # -1 for an error frame
        self._n_frames = 0
        self._last_frame_t = 0.0
        self._window_index = 0
        self._window_bits = 0
        self._loads: list[float] = []  # closed windows
        self.bits = 0
        self._frame_count = 0
        self.error_frames = 0
        self._ids: dict[int, _IdStats] = {}

    # -- feeding ---------------------------------------------------------------------------------

    def plant_step(self, t: float, plant: Mapping[str, float], v_ref: float, theta_ref: float) -> None:
        """One plant sample: `plant` maps at least SIGNALS to values (booleans as bool or 0/1)."""
        self._steps[self._n_steps] = (
            t,
            plant["alpha"],
            plant["theta"],
            plant["v"],
            plant["tau_L"],
            plant["tau_R"],
            plant["friction_use"],
            plant["slipping"],
            plant["fallen"],
            v_ref,
            theta_ref,
        )
        self._n_steps += 1
        if self._n_steps == self._fold_at:
            self._fold_steps()
            self._fold_at = BLOCK

    def frame(
        self,
        t: float,
        arbitration_id: int,
        dlc: int,
        is_remote: bool = False,
        is_error: bool = False,
        is_extended_id: bool = False,
    ) -> None:
        """One frame on the bus at time t (run time: simulated in lockstep). A frame earlier than
        the current window (out of order) counts in the current window."""
        n = self._n_frames
        self._frame_t[n] = t
        self._frame_bits[n] = _frame_bits(dlc, is_remote, is_error, is_extended_id)
        self._frame_ids[n] = -1 if is_error else arbitration_id
        self._n_frames = n + 1
        if self._n_frames == BLOCK:
            self._fold_frames()

    def _fold_steps(self) -> None:
        if not self._n_steps:
            return
        a = self._steps[: self._n_steps]
        self._n_steps = 0
        t, alpha, theta, v, tau_L, tau_R, friction_use, slipping, fallen, v_ref, theta_ref = a.T
        # each sample's value over the time since the previous sample; the first sample has none
        dt = np.diff(t, prepend=t[0] if self._t is None else self._t)
        self._t = float(t[-1])
        settled = t >= self.settling_time
        self.tilt.add(alpha[settled], dt[settled])
        self.heading_error.add(wrap_angle(theta[settled] - theta_ref[settled]), dt[settled])
        self.velocity_error.add(v[settled] - v_ref[settled], dt[settled])
        self.torque["tau_L"].add(tau_L, dt)
        self.torque["tau_R"].add(tau_R, dt)
        self.friction_use_peak = max(self.friction_use_peak, float(friction_use.max()))
        slip = slipping != 0
        self.slip_time += float(dt[slip].sum())
        self.slip_events += int(np.count_nonzero(slip & ~np.concatenate(([self._slipping], slip[:-1]))))
        self._slipping = bool(slip[-1])
        if self._fall_time is None and fallen.any():
            self._fall_time = float(t[np.argmax(fallen != 0)])

    def _fold_frames(self) -> None:
        n, self._n_frames = self._n_frames, 0
        if not n:
            return
        t, bits, ids = self._frame_t[:n], self._frame_bits[:n], self._frame_ids[:n]
        # The nudge puts a frame at k * window (k * 0.1 is not exact in binary) in window k; a frame
        # earlier than the latest window seen counts in that window.
        index = np.maximum(np.floor(t / self.window + 1e-9).astype(np.int64), self._window_index)
        index = np.maximum.accumulate(index)
        per_window = np.bincount(index - self._window_index, weights=bits)
        per_window[0] += self._window_bits
        self._loads += (per_window[:-1] / self._capacity).tolist()
        self._window_index += len(per_window) - 1
        self._window_bits = int(per_window[-1])
        self.bits += int(bits.sum())
        self._frame_count += len(t)
        self._last_frame_t = max(self._last_frame_t, float(t.max()))
        errors = ids < 0
        self.error_frames += int(errors.sum())
        t, bits, ids = t[~errors], bits[~errors], ids[~errors]
        for can_id in np.unique(ids).tolist():
            mine = ids == can_id
            at = t[mine]
            stats = self._ids.setdefault(can_id, _IdStats(first=float(at[0])))
            stats.count += len(at)
            stats.last = float(at[-1])
            stats.bits += int(bits[mine].sum())

    def _fold(self) -> None:
        self._fold_steps()
        self._fold_frames()

    @property
    def fall_time(self) -> float | None:
        self._fold_steps()
        return self._fall_time

    @property
    def frames(self) -> int:
        self._fold_frames()
        return self._frame_count

    # -- results ---------------------------------------------------------------------------------

    @property
    def end_time(self) -> float:
        self._fold()
        return max(self._t or 0.0, self._last_frame_t)

    def bus_load_series(self) -> tuple[np.ndarray, np.ndarray]:
        """(window start times [s], bus load per window [fraction of the bitrate]) for the windows
        that end by end_time: a last, partial window would understate the load, so it is left out
        (its frames still count in the mean)."""
        n = max(math.floor(self.end_time / self.window + 1e-9), 0)
        loads = [*self._loads, self._window_bits / self._capacity][:n]
        loads += [0.0] * (n - len(loads))
        return np.arange(n) * self.window, np.array(loads)

    def bus_snapshot(self, span: float = 1.0) -> dict:
        """The bus since the previous snapshot (load over the last `span` s of closed windows), cheap
        enough to publish every second; the docs/telemetry-schema/bus.schema.json fields. Only the
        frames are folded for it: the steps' fold is work of another real-time step."""
        self._fold_frames()
        recent = self._loads[-max(1, round(span / self.window)) :]
        last = getattr(self, "_snapshot", {"frames": 0, "errors": 0, "ids": {}})
        ids = {i: s.count for i, s in self._ids.items()}
        snap = {
            "load": max(recent) if recent else None,
            "load_mean": sum(recent) / len(recent) if recent else None,
            "period_s": span,
            "frames": self.frames - last["frames"],
            "errors": self.error_frames - last["errors"],
            "ids": {f"0x{i:03X}": {"frames": n - last["ids"].get(i, 0)} for i, n in sorted(ids.items())},
        }
        self._snapshot = {"frames": self.frames, "errors": self.error_frames, "ids": ids}
        return snap

    def summary(self) -> dict:
        self._fold()
        starts, loads = self.bus_load_series()
        worst = int(np.argmax(loads)) if len(loads) else None
        duration = self.end_time
        settled = duration > self.settling_time  # the same test as the CLI's "n/a"
        return {
            "duration": duration,
            "settling_time": self.settling_time,
            "fell": self.fall_time is not None,
            "fall_time": self._fall_time,
            "tilt": self.tilt.as_dict() if settled else None,
            "heading_error": self.heading_error.as_dict() if settled else None,
            "velocity_error": self.velocity_error.as_dict() if settled else None,
            "torque_peak": {name: s.peak for name, s in self.torque.items()},
            "control_effort": {name: s.square_integral for name, s in self.torque.items()},
            "friction_use_peak": self.friction_use_peak,
            "slip": {"events": self.slip_events, "time": self.slip_time},
            "bus": {
                "bitrate": self.bitrate,
                "window": self.window,
                "frame_bits": "worst-case stuffed classic CAN: 44 + 8n + floor((34 + 8n - 1) / 4) + 3 (standard ID)",
                "load_worst": None if worst is None else float(loads[worst]),
                "load_worst_at": None if worst is None else float(starts[worst]),
                "load_mean": self.bits / (self.bitrate * duration) if duration > 0 else 0.0,
                "frames": self.frames,
                "error_frames": self.error_frames,
                "bits": self.bits,
                "per_id": {
                    f"0x{can_id:03X}": {
                        "count": s.count,
                        "period": (s.last - s.first) / (s.count - 1) if s.count > 1 else None,
                        "bits": s.bits,
                    }
                    for can_id, s in sorted(self._ids.items())
                },
            },
        }

    # -- bus windows -------------------------------------------------------------------------------

    @property
    def _capacity(self) -> float:
        return self.bitrate * self.window
