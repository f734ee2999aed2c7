"""Where the run record's writes run: on a thread of their own in real time, at once in lockstep.

A real-time step has a millisecond; the record's block work does not fit in one: formatting a
thousand plant.csv rows, and compressing a 128 kB container of the bus log (python-can's
BLFWriter, zlib). In lockstep that work only costs throughput and runs where it is asked for,
so a failed write ends the run at the call that failed. In real time it is handed to a writer
thread (`background=True`): Arrow's CSV writer, zlib and the file writes release the GIL, so
it runs beside the loop on another core, and what stays on the loop is a row assignment per
step and the hand-over of the step's bus log objects.

The jobs run in the order they were given, each exactly as it would have run inline, so the
files are byte for byte those of an inline record. A job that fails keeps its error (the
file's own writer has cut it back to whole rows, rig.record.files); the next `submit` or
`check` on the loop raises it, so a full disk ends a real-time run as it ends a lockstep one.
`close` runs what is left and stops the thread, even through Ctrl-C, so the files it leaves
are whole.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from typing import Any

Job = tuple[Callable[..., None], tuple[Any, ...]]  # a write and its arguments
_STOP = None  # the queue's last item


class RecordWorker:
    """Runs the record's write jobs in order: on the caller's thread, or with `background` on a
    writer thread of its own."""

    def __init__(self, background: bool) -> None:
        self.background = background
        self.error: BaseException | None = None  # the first job's failure, raised by check()
        self._batch: list[Job] = []  # the loop's jobs since the last hand_over
        self._queue: queue.SimpleQueue[list[Job] | None] = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        if background:
            self._thread = threading.Thread(target=self._work, name="record-writer", daemon=True)
            self._thread.start()

    def submit(self, write: Callable[..., None], *args: Any) -> None:
        """A job from the loop's thread, after raising an earlier job's failure. Inline it runs
        now and raises what it raises; in the background it goes with the batch that the next
        `hand_over` gives the thread."""
        self.check()
        if self.background:
            self._batch.append((write, args))
        else:
            write(*args)

    def post(self, write: Callable[..., None], *args: Any) -> None:
        """A job from any thread (the controller's), queued at once; it never raises here: a
        failure is raised on the loop by the next `submit` or `check`, so that it ends the run
        instead of the controller's thread."""
        if not self.background:
            try:
                write(*args)
            except Exception as e:  # noqa: BLE001 - kept for the loop to raise
                self._fail(e)
            return
        self._queue.put([(write, args)])

    def hand_over(self) -> None:
        """Give the thread the loop's batch (once a step: one wake-up of the writer, not one a frame)."""
        if self._batch:
            batch, self._batch = self._batch, []
            self._queue.put(batch)

    def check(self) -> None:
        if self.error is not None:
            raise self.error

    def close(self) -> None:
        """Run every job given so far, then stop the thread. A Ctrl-C while it finishes is
        raised after it has: files closed under a writer still writing would be cut anywhere."""
        if self._thread is None:
            return
        self.hand_over()
        self._queue.put(_STOP)
        interrupted: KeyboardInterrupt | None = None
        while self._thread.is_alive():
            try:
                self._thread.join()
            except KeyboardInterrupt as e:
                interrupted = e
        self._thread = None
        if interrupted is not None:
            raise interrupted

    def _work(self) -> None:
        while (batch := self._queue.get()) is not _STOP:
            for write, args in batch:
                try:
                    write(*args)
                except Exception as e:  # noqa: BLE001 - raised on the loop's thread by check()
                    self._fail(e)

    def _fail(self, e: BaseException) -> None:
        if self.error is None:
            self.error = e
