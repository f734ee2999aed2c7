"""Real-time hygiene (`wiprig run --rt`, `[rig] realtime = {...}`): what a real-time run asks of
the machine for its loop thread, each request granted or refused, none of them fatal.

    priority     SCHED_FIFO at `priority` (os.sched_setscheduler): the loop preempts every
                 normal thread on its CPU and has no timer slack
    affinity     the loop's thread on `cpus` (os.sched_setaffinity; default the machine's last
                 CPU, where an isolcpus= core usually is)
    lock_memory  mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT) through libc: what the run
                 touches stays in RAM (no major fault, no swap-out inside a step). ONFAULT
                 because a plain MCL_FUTURE also faults in every mapping made later, and
                 pyarrow's allocator (mimalloc) reserves 1 GiB at its first CSV block: that was
                 measured as a 2 s stall and 1.1 GB of RSS
    freeze_gc    gc.collect(), gc.freeze(), gc.disable() once set-up is done: no collection
                 inside a step (a generation-2 pass over the rig's objects takes milliseconds)
    pacing       clock_nanosleep on absolute deadlines and a spin of the last `spin_us`
                 (rig.loop.pacing.AbsolutePacer); time.sleep where libc is not reachable

The scheduler and the affinity are per thread on Linux and are set on the thread that runs
the loop, after the controller's thread has started, so the controller and the record's writer
keep the normal policy and may run on the other CPUs. Everything is put back when the run ends
(the bench and the tests run many runs in one process); the objects the collector finds then
are reported, as garbage a long run with `freeze_gc` would have accumulated.

A refused request (not permitted: no CAP_SYS_NICE / rtprio limit, a memlock limit too small, a
CPU that is not there) is reported on stderr at once and in summary.json (`realtime.hygiene`);
docs/realtime.md says what to set on a host so that none is.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import sys
from collections.abc import Callable
from contextlib import ExitStack
from typing import Any

from rig.loop.pacing import AbsolutePacer, sleep_until
from rig.scenario import RealtimeTable

_MCL_CURRENT, _MCL_FUTURE, _MCL_ONFAULT = 1, 2, 4  # <sys/mman.h> (ONFAULT: Linux 4.4)


class RealtimeHygiene:
    """A context manager around the real-time loop: applies `settings` (None: nothing asked, the
    default pacing) on entry, restores on exit; `pace` is the deadline sleep to use meanwhile."""

    def __init__(self, settings: RealtimeTable | None) -> None:
        self.settings = settings
        self.granted: dict[str, Any] = {}
        self.refused: dict[str, str] = {}
        self.pace: Callable[[float], None] = sleep_until
        self.garbage_after: int | None = None  # objects gc found after a run with freeze_gc
        self._undo = ExitStack()

    def __enter__(self) -> RealtimeHygiene:
        s = self.settings
        if s is None:
            return self
        self._ask("priority", lambda: self._fifo(s.priority))
        self._ask("affinity", lambda: self._affinity(s.cpus or [(os.cpu_count() or 1) - 1]))
        if s.lock_memory:
            self._ask("lock_memory", self._lock_memory)
        if s.freeze_gc:
            self._ask("freeze_gc", self._freeze_gc)
        pacer = AbsolutePacer(spin=s.spin_us * 1e-6)
        self.pace = pacer
        self.granted["pacing"] = (
            f"clock_nanosleep(TIMER_ABSTIME), then a {s.spin_us:g} us spin"
            if pacer.absolute
            else f"time.sleep (no clock_nanosleep here), then a {s.spin_us:g} us spin"
        )
        return self

    def __exit__(self, *exc: object) -> None:
        self._undo.close()

    def report(self) -> dict[str, Any] | None:
        """summary.json's `realtime.hygiene`: what was asked, granted and refused (with why)."""
        if self.settings is None:
            return None
        return {
            "requested": self.settings.model_dump(),
            "granted": self.granted,
            "refused": self.refused,
            "garbage_after_run": self.garbage_after,
        }

    # -- the requests -------------------------------------------------------------------------------

    def _ask(self, name: str, request: Callable[[], Any]) -> None:
        try:
            self.granted[name] = request()
        except OSError as e:
            self.refused[name] = f"{e.strerror or e} (errno {e.errno})" if e.errno else str(e)
            print(f"wiprig: real time: {name} refused: {self.refused[name]} (docs/realtime.md)", file=sys.stderr)

    def _fifo(self, priority: int) -> str:
        policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        self._undo.callback(os.sched_setscheduler, 0, policy, param)
        return f"SCHED_FIFO {priority}"

    def _affinity(self, cpus: list[int]) -> list[int]:
        before = os.sched_getaffinity(0)
        os.sched_setaffinity(0, cpus)
        self._undo.callback(os.sched_setaffinity, 0, before)
        return sorted(os.sched_getaffinity(0))

    def _lock_memory(self) -> str:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE | _MCL_ONFAULT) != 0:
            errno = ctypes.get_errno()
            raise OSError(errno, os.strerror(errno))
        self._undo.callback(libc.munlockall)  # every lock of the process: a library's (Zenoh's few pages) too
        return "mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT)"

    def _freeze_gc(self) -> str:
        enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        self._undo.callback(self._thaw_gc, enabled)
        return "collected, frozen and disabled for the run"

    def _thaw_gc(self, enabled: bool) -> None:
        gc.unfreeze()
        if enabled:
            gc.enable()
        self.garbage_after = gc.collect()
