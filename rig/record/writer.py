"""The run record: one folder per run that is readable however the run ended
(rig.record.reader reads it back).

    scenario.toml   the resolved scenario (load it again to repeat the run)
    bus.blf         every CAN frame with its timestamp (.asc / .mf4 by log_format), and a
                    marker per fault event (`marker`)
    plant.csv       time, every FMU input, every output: one row per step
    controller.csv  an in-process controller's internals, one row per sample (`controller`)
    events.jsonl    {"time", "source", "name", "details"} per line
    summary.json    written at the end (layout below)
    report.png      written at the end (rig.record.report), unless report=False

plant.csv follows the FMI cross-check CSV conventions (comma separated, a
header of variable names, Booleans as 0/1, floats at repr precision) and is
flushed at least once per simulated second, events.jsonl at every event, so a
crash or Ctrl-C leaves both readable up to the last second. The block work (plant.csv
blocks, controller.csv rows, the bus log) runs on a writer thread in real time and inline in
lockstep (rig.record.worker): the same bytes either way. Used as a context
manager, the record is closed (summary and report written, files closed) on
any exit, with status "error" or "interrupted" when an exception ends the run.

A write that fails (a full disk) raises a RecordError naming the file and the system's
reason, which ends the run; the file is cut back to what its reader parses (rig.record.files:
plant.csv, controller.csv and events.jsonl to their last whole line, the BLF to its last whole
object), the other files are closed as usual, and summary.json and report.png are written
under a temporary name and renamed, so they are whole or absent. A summary that cannot be
written at all is said on stderr (the caller still gets it from `close`).

summary.json layout (the master's `close(summary)` dict is merged over it):
    status        "completed" | "error" | "interrupted"
    error         message of the exception that ended the run, or null
    scenario, folder, started_utc, wall_time [s], sim_time [s] (last plant row)
    rows, frames, events   how many of each were recorded
    metrics       Metrics.summary() when a Metrics was given, else null
    realtime      slot for the master: lateness statistics in realtime mode
    faults        slot for the master: watchdog / drive error events seen
    close_error   present only when closing a file failed (it is cut back to whole rows)
    report_error  present only when report.png could not be drawn or written
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from contextlib import ExitStack
from datetime import UTC, datetime
from pathlib import Path
from types import TracebackType
from typing import Any

import can
import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

from can_dbc.mf4 import load_mf4
from rig.errors import RecordError, RecordFolderInUse
from rig.record.files import LineFile, cut_bus_log, replace_file, write_error
from rig.record.metrics import Metrics
from rig.record.worker import RecordWorker
from rig.scenario import Scenario, scenario_to_toml

LOG_FORMATS = ("blf", "asc", "mf4")
FLUSH_PERIOD = 1.0  # simulated seconds between flushes of plant.csv
ROWS_PER_WRITE = 1000  # plant.csv rows buffered between writes
_ROWS_ONLY = pacsv.WriteOptions(include_header=False, quoting_style="none")


def run_folder(scenario_name: str, root: Path = Path("runs")) -> Path:
    """A new folder name `root/<UTC YYYYmmdd-HHMMSS>-<scenario>`, suffixed -2, -3... if taken."""
    stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
    base = root / f"{stamp}-{re.sub(r'[^A-Za-z0-9_.-]+', '-', scenario_name)}"
    folder, n = base, 1
    while folder.exists():
        n += 1
        folder = base.with_name(f"{base.name}-{n}")
    return folder


def claim_folder(folder: Path) -> Path:
    """`folder`, made if need be, once it is known to be empty and writable: a run that cannot write
    its record must not start (run_scenario asks before it opens anything)."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RecordError(f"record folder {folder} cannot be made: {e.strerror or e}") from None
    if any(folder.iterdir()):
        raise RecordFolderInUse(f"record folder {folder} is not empty: a run record needs a folder of its own")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise RecordError(f"record folder {folder} is not writable")
    return folder


def column(values: np.ndarray) -> pa.Array:
    """A float64 Arrow array over a contiguous numpy column, sharing its memory. Built from its
    buffer rather than with `pa.array`, which imports pandas to ask whether the column is one of
    its types: 0.3 s at the first block of every run process, 8 s in the emulated vcan guest."""
    return pa.Array.from_buffers(pa.float64(), len(values), [None, pa.py_buffer(np.ascontiguousarray(values))])


class RunRecord:
    """Writes one run's folder. `columns` are the plant.csv columns after `time` (FMU
    inputs then outputs, as the master passes their values to `plant_row`). `background`
    puts the block writes on a writer thread (default: in real-time mode only)."""

    def __init__(
        self,
        folder: Path,
        scenario: Scenario,
        columns: Sequence[str],
        log_format: str | None = None,
        metrics: Metrics | None = None,
        report: bool = True,
        background: bool | None = None,
    ) -> None:
        log_format = log_format or scenario.bus.log_format
        if log_format not in LOG_FORMATS:
            raise ValueError(f"log_format {log_format!r}: one of {LOG_FORMATS}")
        self.folder = claim_folder(Path(folder))
        self.scenario = scenario
        self.metrics = metrics
        self.report = report  # report.png at the end (a batch of runs, e.g. the fault matrix, may skip it)
        self.columns = list(columns)
        self._block = self._new_block()  # buffered rows, time first: one block per write
        self._n = 0  # rows in the block
        self.rows = self.frames = self.events = 0
        self.sim_time: float | None = None
        self._flushed_at = 0.0
        self._started_utc = datetime.now(UTC).isoformat(timespec="seconds")
        self._started = time.monotonic()
        self._summary: dict[str, Any] | None = None
        self._bus_log_error: RecordError | None = None  # the failed write that ended the bus log
        self._close_problems: list[str] = []  # each file whose close failed, for close_error
        self._worker = RecordWorker(scenario.rig.mode == "realtime" if background is None else background)

        with ExitStack() as files:  # on a failure here, what was opened is closed again
            files.callback(self._worker.close)
            # The bus log first: its writer is the one that can be missing (mf4 needs asammdf).
            self.bus_log_path = self.folder / f"bus.{log_format}"
            if log_format == "mf4":
                load_mf4()
            try:
                self._bus_log = can.Logger(str(self.bus_log_path))
                # its header on disk now: a disk that fills before the first container still
                # leaves a log that a reader opens
                self._bus_log.file.flush()
            except OSError as e:
                raise write_error(self.bus_log_path, e) from None
            files.callback(self._closing, self._close_bus_log)
            if scenario.rig.mode == "lockstep" and hasattr(self._bus_log, "log_event"):
                # BLF and ASC writers time everything from their first object; a marker at t = 0
                # makes the logged timestamps the simulated time itself.
                self._bus_log.log_event("wiprig run start", 0.0)
            try:
                (self.folder / "scenario.toml").write_text(scenario_to_toml(scenario))
            except OSError as e:
                raise write_error(self.folder / "scenario.toml", e) from None
            self._csv = LineFile(self.folder / "plant.csv", ",".join(["time", *self.columns]) + "\n")
            files.callback(self._closing, self._csv.close)
            files.callback(self._closing, self._write_rest)  # closing writes what is still buffered, first
            self._events = LineFile(self.folder / "events.jsonl")
            files.callback(self._closing, self._events.close)
            self._files = files.pop_all()
        self._controller_columns: list[str] = []
        self._controller_csv: LineFile | None = None

    # -- streaming -------------------------------------------------------------------------------

    def plant_row(self, t: float, values: Sequence[float]) -> None:
        """One row (Booleans as 0/1), once a step: it also hands the step's bus log objects to
        the writer thread. Rows go into a preallocated block (one row assignment a step, no
        conversion of a thousand lists at once) that is written at least once per simulated
        second: Arrow's C++ CSV writer formats floats (shortest round-trip, as repr) at a
        quarter of the cost of Python's per-value repr, and releases the GIL while it does."""
        if len(values) != len(self.columns):
            raise ValueError(f"plant_row: {len(values)} values for {len(self.columns)} columns")
        block, n = self._block, self._n
        block[n, 0] = t
        block[n, 1:] = values
        self._n = n + 1
        self.rows += 1
        self.sim_time = t
        if self._n == ROWS_PER_WRITE or t - self._flushed_at >= FLUSH_PERIOD:
            self._block, self._n = self._new_block(), 0
            self._worker.submit(self._write_block, block[: n + 1])
            self._flushed_at = t
        self._worker.hand_over()
        self._worker.check()  # a write that failed on the writer thread, or controller.csv's: after the
        # row is counted, as an inline write fails, so that sim_time is the step the run ended on

    def _new_block(self) -> np.ndarray:
        """Column-major, so that each column is one contiguous array for Arrow."""
        return np.empty((ROWS_PER_WRITE, 1 + len(self.columns)), order="F")

    def _write_block(self, block: np.ndarray) -> None:
        table = pa.Table.from_arrays(
            [column(block[:, i]) for i in range(block.shape[1])], names=["time", *self.columns]
        )
        sink = pa.BufferOutputStream()
        pacsv.write_csv(table, sink, write_options=_ROWS_ONLY)
        self._csv.write(memoryview(sink.getvalue()), flush=True)

    def _write_rest(self) -> None:
        """At close, once the worker has stopped: the rows still in the block."""
        if self._n:
            block, self._n = self._block[: self._n], 0
            self._write_block(block)

    def controller(self, t: float, name: str, values: Mapping[str, float]) -> None:
        """The in-process controller's internals, streamed to controller.csv (columns from the
        first sample: a law reports the same quantities every time). The row is formatted here,
        on the controller's thread, and written by the worker. A failed write does not raise
        here, where it would end a real-time run's controller thread and leave the run going:
        the next plant row raises it."""
        if not self._controller_columns:
            self._controller_columns = list(values)
        cells = (repr(float(values[c])) if c in values else "" for c in self._controller_columns)
        row = f"{float(t)!r},{','.join(cells)}\n".encode()
        self._worker.post(self._write_controller_row, row, t - self._flushed_at >= FLUSH_PERIOD)

    def _write_controller_row(self, row: bytes, flush: bool) -> None:
        if self._controller_csv is None:
            header = ",".join(["time", *self._controller_columns]) + "\n"
            self._controller_csv = LineFile(self.folder / "controller.csv", header)
            self._files.callback(self._closing, self._controller_csv.close)
        self._controller_csv.write(row, flush=flush)

    def frame(self, msg: can.Message) -> None:
        """A frame for the bus log. It is not copied: a frame is not changed once logged (a
        fault that changes one makes a new one)."""
        self._worker.submit(self._log_frame, msg)
        self.frames += 1

    def _log_frame(self, msg: can.Message) -> None:
        self._write_bus_log(self._bus_log.on_message_received, msg)

    def marker(self, t: float, text: str) -> None:
        """A marker in the bus log at t (BLF: a global marker, ASC: a comment line; MF4 has none),
        so that a trace viewer shows the faults among the frames. ASCII only (python-can's BLF
        writer encodes it so)."""
        if hasattr(self._bus_log, "log_event"):
            self._worker.submit(self._log_marker, t, text.encode("ascii", "replace").decode())

    def _log_marker(self, t: float, text: str) -> None:
        self._write_bus_log(self._bus_log.log_event, text, t)

    def event(self, t: float, source: str, name: str, **details: Any) -> None:
        line = {"time": t, "source": source, "name": name, "details": details}
        self._events.write((json.dumps(line, default=_jsonable) + "\n").encode(), flush=True)
        self.events += 1

    def _write_bus_log(self, write: Callable[..., None], *args: Any) -> None:
        """A bus log write: one that fails ends the log, cut back to its last whole object. (A
        call, not a context manager: it runs for every frame.)"""
        if self._bus_log_error is not None:
            raise self._bus_log_error
        try:
            write(*args)
        except OSError as e:
            self._bus_log_error = write_error(self.bus_log_path, e)
            self._abandon_bus_log()
            raise self._bus_log_error from e

    def _closing(self, close: Callable[[], None]) -> None:
        """One file's close, as the ExitStack calls it: a failure is kept for close_error instead
        of raised, so that every other file still closes and the summary names each that failed."""
        try:
            close()
        except Exception as e:  # noqa: BLE001 - whatever stops a file closing, the others close and it is named
            self._close_problems.append(_message(e))

    def _close_bus_log(self) -> None:
        if self._bus_log_error is None:  # else it was closed and cut when its write failed
            self._write_bus_log(self._bus_log.stop)  # BLF: the last container, then the header

    def _abandon_bus_log(self) -> None:
        """Close the bus log's file without the writer's last writes, and cut it to whole objects."""
        with contextlib.suppress(OSError):  # what it still buffers may reach the disk, or not: cut after it
            self._bus_log.file.close()
        cut_bus_log(self.bus_log_path)

    # -- ending ----------------------------------------------------------------------------------

    def close(self, summary: dict[str, Any] | None = None) -> dict[str, Any]:
        """Close the files, write summary.json and report.png; later calls return the first summary."""
        if self._summary is not None:
            return self._summary
        try:
            self._worker.close()  # the writes it was given, first: then the files close whole
        finally:
            self._files.close()
        self._summary = {
            "status": "completed",
            "error": None,
            "scenario": self.scenario.name,
            "folder": str(self.folder),
            "started_utc": self._started_utc,
            "wall_time": time.monotonic() - self._started,
            "sim_time": self.sim_time,
            "rows": self.rows,
            "frames": self.frames,
            "events": self.events,
            "metrics": self.metrics.summary() if self.metrics else None,
            "realtime": None,
            "faults": None,
            **(summary or {}),
        }
        if self._close_problems:
            self._summary["close_error"] = "; ".join(self._close_problems)
        self._write_summary()
        if not self.report:
            return self._summary
        try:
            # imported here: matplotlib is a third of the rig's start-up, and most runs in a
            # batch or a test (report=False) never draw
            from rig.record.report import write_report

            write_report(self.folder, self.scenario, self.metrics)
        except Exception as e:  # noqa: BLE001 - the record must survive a broken plot: say why it is missing
            self._summary["report_error"] = _message(e)
            self._write_summary()
        return self._summary

    def __enter__(self) -> RunRecord:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        if exc is None:
            self.close()
        else:
            status = "interrupted" if isinstance(exc, KeyboardInterrupt) else "error"
            self.close({"status": status, "error": f"{type(exc).__name__}: {exc}"})

    def _write_summary(self) -> None:
        """summary.json, whole or not at all; when not at all (a full disk), stderr says so, since
        the summary is the one file that says what happened to the run."""
        text = json.dumps(self._summary, indent=2, default=_jsonable) + "\n"
        path = self.folder / "summary.json"
        try:
            replace_file(path, lambda partial: partial.write_text(text))
        except RecordError as e:
            print(
                f"wiprig: {e}; the run ended {self._summary['status']}"
                + (f": {self._summary['error']}" if self._summary.get("error") else ""),
                file=sys.stderr,
            )


def _message(e: Exception) -> str:
    """An exception as one line: a RecordError's message already names the file and the reason."""
    return str(e) if isinstance(e, RecordError) else f"{type(e).__name__}: {e}"


def _jsonable(obj: Any) -> Any:
    """NumPy scalars and arrays as plain numbers and lists; anything else as its str()."""
    return obj.tolist() if hasattr(obj, "tolist") else str(obj)
