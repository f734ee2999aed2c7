"""Real-time pacing: waiting for a step's absolute deadline, and the lateness it was started with.

Deadlines are absolute times on `time.perf_counter`'s clock (CLOCK_MONOTONIC on Linux), so a
late step never shifts the ones after it. Two ways to wait for one:

- `sleep_until` (every real-time run): `time.sleep` to a margin before the deadline, then a spin.
  `time.sleep` takes a relative duration and overshoots it by the kernel's timer slack (50 us for
  a normal thread) and the wake-up, hence the margin of a few hundred microseconds.
- `AbsolutePacer` (`--rt`): `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)` through ctypes to
  `spin` before the deadline, then a spin of those last tens of microseconds. A SCHED_FIFO thread
  has no timer slack, so the margin can be that small; without libc's clock_nanosleep it falls
  back to `time.sleep` to the deadline minus the spin.

The spin holds the GIL; it is short, and the threads that want the GIL meanwhile (the
controller's, the record's writer) run while the loop sleeps.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

SLEEP_MARGIN = 2e-4  # s before the deadline where time.sleep stops and the spin starts
SPIN = 50e-6  # s: what AbsolutePacer spins before a deadline
_TIMER_ABSTIME = 1  # <time.h>
_EINTR = 4


@dataclass
class Lateness:
    """Per-step lateness of the real-time loop [s]."""

    values: list[float] = field(default_factory=list)
    overruns: int = 0
    skipped_steps: int = 0

    def percentiles(self, last: int | None = None) -> dict[str, float]:
        """p50, p99 and maximum [us] of the whole run, or of its `last` steps (the timing key's
        period); zeros before the first step."""
        a = np.asarray(self.values[-last:] if last else self.values) if self.values else np.zeros(1)
        p50, p99 = np.percentile(a, (50, 99))  # one call: it sorts once (and a real-time step waits for it)
        return {"p50_us": float(p50 * 1e6), "p99_us": float(p99 * 1e6), "max_us": float(a.max() * 1e6)}

    def summary(self, step: float) -> dict[str, Any]:
        return {
            "steps": len(self.values),
            **self.percentiles(),
            "overruns": self.overruns,
            "skipped_steps": self.skipped_steps,
            "step_us": step * 1e6,
        }


def sleep_until(deadline: float) -> None:
    """Sleep most of the way, then spin: time.sleep alone overshoots by ~50-100 us."""
    while (remaining := deadline - time.perf_counter()) > 0:
        if remaining > SLEEP_MARGIN + 1e-4:
            time.sleep(remaining - SLEEP_MARGIN)


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def _clock_nanosleep() -> Callable[..., int] | None:
    """libc's clock_nanosleep, or None where ctypes cannot reach it (no libc) or where perf_counter
    is not CLOCK_MONOTONIC (its deadlines would be on another clock)."""
    if time.get_clock_info("perf_counter").implementation != "clock_gettime(CLOCK_MONOTONIC)":
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        function = libc.clock_nanosleep
    except (OSError, AttributeError):
        return None
    function.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec), ctypes.POINTER(_Timespec)]
    function.restype = ctypes.c_int
    return function


class AbsolutePacer:
    """Sleeps to `deadline - spin` on the absolute clock, then spins to the deadline. `absolute`
    says whether clock_nanosleep was reachable (else it sleeps with time.sleep)."""

    def __init__(self, spin: float = SPIN) -> None:
        self.spin = spin
        self._nanosleep = _clock_nanosleep()
        self.absolute = self._nanosleep is not None
        self._wake = _Timespec()

    def __call__(self, deadline: float) -> None:
        wake = deadline - self.spin
        if wake > time.perf_counter():
            if self._nanosleep is None:
                time.sleep(wake - time.perf_counter())
            else:
                seconds = int(wake)
                self._wake.tv_sec, self._wake.tv_nsec = seconds, int((wake - seconds) * 1e9)
                while self._nanosleep(time.CLOCK_MONOTONIC, _TIMER_ABSTIME, ctypes.byref(self._wake), None) == _EINTR:
                    pass  # a signal: the deadline is absolute, so sleep on to it
        while time.perf_counter() < deadline:
            pass
