"""The real-time loop's instrument: how long each step took and, for the longest, what ran in it.

A real-time step that stalls for tens of milliseconds makes the next tens of steps late, and
lateness alone does not say why. `StepProbe` times every step, in wall and in the loop
thread's CPU time (four clock reads into preallocated arrays: cheap enough to stay on in every
real-time run; a step whose CPU time is far below its wall time was not running: the machine
preempted it, or another thread held the GIL) and, with `sample=True`,
names what ran in the long ones: a watcher thread looks at the loop thread's Python stack
(`sys._current_frames`, the interpreter's own sampling hook) whenever the step in progress has
run longer than `threshold`, and the garbage collector's callbacks say when a collection ran
inside a step. The longest steps then read as "step 1998, 21 ms: RunRecord._write_rows x18,
gc gen 2 x1", which is how a stall is found in minutes instead of by bisecting the step.

The watcher only wakes every `period` and takes the GIL for a few microseconds when it does;
it is meant for the bench and for diagnosis (`wiprig bench` turns it on), not every run.
"""

from __future__ import annotations

import gc
import sys
import threading
import time
from collections import Counter, defaultdict
from types import FrameType
from typing import Any

import numpy as np

SAMPLE_PERIOD = 0.5e-3  # s between looks at the loop thread
SAMPLE_AFTER = 1.0e-3  # s: a step running longer than this is sampled (one period: it makes the next one late)
STACK_DEPTH = 3  # innermost project frames named per sample
LONGEST = 5  # steps listed in the summary
_PROJECT = ("rig", "controllers", "can_dbc")  # the frames worth naming; a library frame is named through its caller


class StepProbe:
    """Step durations of one real-time run (`begin`/`end` around each step), and with `sample`
    the names of what ran in the steps that took longer than `threshold`."""

    def __init__(self, n_steps: int, sample: bool = False, threshold: float = SAMPLE_AFTER) -> None:
        self.durations = np.full(n_steps, np.nan)  # by step, in the loop's order (as Lateness.values); NaN: not run
        self.cpu = np.full(n_steps, np.nan)  # the loop thread's CPU time in each step
        self.times = np.full(n_steps, np.nan)  # the simulated time each step started at
        self._next = 0  # the step that begin() starts
        self.threshold = threshold
        self._current: tuple[int, float] | None = None  # (step, wall start) of the step running
        self._cpu_start = 0.0
        self._ran: defaultdict[int, Counter[str]] = defaultdict(Counter)  # step -> what ran -> samples
        self._gc_start: tuple[int | None, float] | None = None
        self._loop_thread = threading.get_ident()
        self._stop = threading.Event()
        self._watcher: threading.Thread | None = None
        if sample:
            self._watcher = threading.Thread(target=self._watch, name="step-probe", daemon=True)

    def __enter__(self) -> StepProbe:
        """Start sampling (from the loop's thread: that is the thread it watches)."""
        if self._watcher is not None:
            self._loop_thread = threading.get_ident()
            gc.callbacks.append(self._on_gc)
            self._watcher.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._watcher is not None:
            self._stop.set()
            self._watcher.join()
            gc.callbacks.remove(self._on_gc)

    def begin(self, t: float) -> None:
        """A step starts, at simulated time t."""
        self.times[self._next] = t
        self._cpu_start = time.thread_time()
        self._current = (self._next, time.perf_counter())

    def end(self) -> None:
        k, start = self._current
        self.durations[k] = time.perf_counter() - start
        self.cpu[k] = time.thread_time() - self._cpu_start
        self._current = None
        self._next += 1

    # -- what ran ---------------------------------------------------------------------------------

    def _watch(self) -> None:
        while not self._stop.wait(SAMPLE_PERIOD):
            current = self._current
            if current is None or time.perf_counter() - current[1] < self.threshold:
                continue
            frame = sys._current_frames().get(self._loop_thread)  # sys: the documented sampling hook
            if frame is not None and self._current is current:
                self._ran[current[0]][where(frame)] += 1

    def _on_gc(self, phase: str, info: dict[str, int]) -> None:
        """gc.callbacks: a collection inside a step is named with its generation and length."""
        current = self._current
        if phase == "start":
            self._gc_start = (current[0] if current else None, time.perf_counter())
        elif self._gc_start is not None:
            k, start = self._gc_start
            if k is not None:
                self._ran[k][f"gc gen {info['generation']} ({(time.perf_counter() - start) * 1e3:.1f} ms)"] += 1
            self._gc_start = None

    # -- results ----------------------------------------------------------------------------------

    def summary(self, lateness: list[float] | None = None, longest: int = LONGEST) -> dict[str, Any]:
        """Step duration percentiles [us] and the `longest` steps, longest first: their index,
        simulated time, duration, the loop thread's CPU time in them, the lateness of the step
        after them (the stall's toll) and, when sampled, what ran in them (`where` -> samples;
        none in a long step whose thread was not running: nothing of the rig's ran)."""
        ran = ~np.isnan(self.durations)
        d = self.durations[ran]
        if not len(d):
            return {"p50_us": 0.0, "p99_us": 0.0, "max_us": 0.0, "longest": []}
        index = np.flatnonzero(ran)
        order = index[np.argsort(d, kind="stable")[::-1][:longest]]
        late = lateness or []
        steps = [
            {
                "step": int(k),
                "time": float(self.times[k]),
                "duration_us": float(self.durations[k] * 1e6),
                "cpu_us": float(self.cpu[k] * 1e6),
                "next_lateness_us": float(late[k + 1] * 1e6) if k + 1 < len(late) else None,
                "ran": dict(self._ran[int(k)].most_common()),
            }
            for k in order
        ]
        return {
            "p50_us": float(np.percentile(d, 50) * 1e6),
            "p99_us": float(np.percentile(d, 99) * 1e6),
            "max_us": float(d.max() * 1e6),
            "sampled": self._watcher is not None,
            "longest": steps,
        }


def where(frame: FrameType | None) -> str:
    """The innermost project frames of a stack, innermost first: `RunRecord._write_rows <
    RunRecord.plant_row < Master._step` (a library call is named through the project's caller,
    with the library's innermost function in brackets)."""
    names: list[str] = []
    library: str | None = None
    while frame is not None and len(names) < STACK_DEPTH:
        module = frame.f_globals.get("__name__", "")
        name = frame.f_code.co_qualname
        if module.split(".")[0] in _PROJECT:
            names.append(name if library is None or names else f"{name} [{library}]")
        elif library is None and not names:
            library = f"{module}.{name}"
        frame = frame.f_back
    return " < ".join(names) if names else library or "?"
