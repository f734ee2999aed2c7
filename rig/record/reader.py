"""A run record read back: the one reader behind the report, the pytest run assertions and
`wiprig compare`, so that every part of the rig sees a record the same way.

    record = RunReader(folder)
    record.summary                                  summary.json
    record.scenario                                 scenario.toml: the resolved scenario, as run
    record.plant.read(["time", "alpha"])            plant.csv columns by name, every row
    for block in record.plant.blocks(columns, 20_000): ...   or a block of rows at a time
    record.controller                               controller.csv (a law's internals), or None
    record.events                                   events.jsonl, one dict per event
    record.frames                                   the bus log's data frames, decoded (any drive profile)
    record.drives_never_armed()                     drives that never armed (summary.json's counts)

A record is readable however its run ended (rig.record.writer says how it is written): a
last CSV line cut short by a crash is not a row, and a record without summary.json is one
whose run has not closed. plant.csv holds every FMU input and output at every step (about
0.4 MB per simulated second at 1 kHz), so what only reduces it (the report) reads it in
blocks: memory stays flat whatever the run's length.
"""

from __future__ import annotations

import functools
import itertools
import json
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np

from can_dbc.codec import rig_database
from can_dbc.mf4 import load_mf4
from rig.devices.decoders import FrameDecoder
from rig.devices.profiles import PROFILES
from rig.scenario import Scenario, load_scenario

SIDE_NAMES = {"L": "left", "R": "right"}  # summary.json's drive keys (the master's) as the DBC's sides

Stream = list[tuple[float, dict[str, float]]]  # one message's decoded frames: (time, signal values)


class RecordCsv:
    """One of a record's CSV files (plant.csv, controller.csv): a header of column names, then
    rows of numbers. Its rows are counted once, on first use, and only whole lines count: the
    writer ends every row with a newline, so a line without one was cut short by a crash."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        with open(self.path, "rb") as f:
            self.header: list[str] = f.readline().decode().rstrip("\n").split(",")

    @functools.cached_property
    def rows(self) -> int:
        with open(self.path, "rb") as f:
            f.readline()
            return sum(chunk.count(b"\n") for chunk in iter(lambda: f.read(1 << 20), b""))

    def read(self, columns: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        """The named columns (all when None), every row."""
        columns, usecols = self._columns(columns)
        if self.rows == 0:
            return {c: np.empty(0) for c in columns}
        data = np.loadtxt(self.path, delimiter=",", skiprows=1, max_rows=self.rows, usecols=usecols, ndmin=2)
        return {c: data[:, i] for i, c in enumerate(columns)}

    def blocks(self, columns: Sequence[str], block_rows: int) -> Iterator[dict[str, np.ndarray]]:
        """The named columns `block_rows` rows at a time (the last block may hold fewer), parsing
        no row ahead of its block: one block in memory, whatever the file's length."""
        columns, usecols = self._columns(columns)
        with open(self.path, "rb") as f:
            f.readline()
            for first in range(0, self.rows, block_rows):
                lines = itertools.islice(f, min(block_rows, self.rows - first))
                data = np.loadtxt(lines, delimiter=",", usecols=usecols, ndmin=2)
                yield {c: data[:, i] for i, c in enumerate(columns)}

    def _columns(self, columns: Sequence[str] | None) -> tuple[list[str], list[int]]:
        """(names, their indices in the header); every name must be a column."""
        names = self.header if columns is None else list(columns)
        missing = [c for c in names if c not in self.header]
        if missing:
            raise ValueError(f"{self.path}: no column(s) {missing}")
        return names, [self.header.index(c) for c in names]


def read_csv(path: Path, columns: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """The named columns (all when None) of a record CSV, every whole row."""
    return RecordCsv(path).read(columns)


class RunReader:
    """The files of one run folder, each read on first use and kept (a record is read after its
    run, so it does not change under the reader)."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)

    @functools.cached_property
    def summary(self) -> dict[str, Any]:
        """summary.json; {"status": "running"} while there is none (it is written when the run closes)."""
        path = self.folder / "summary.json"
        return json.loads(path.read_text()) if path.is_file() else {"status": "running"}

    @functools.cached_property
    def scenario(self) -> Scenario:
        return load_scenario(self.folder / "scenario.toml")

    @functools.cached_property
    def plant(self) -> RecordCsv:
        return RecordCsv(self.folder / "plant.csv")

    @functools.cached_property
    def controller(self) -> RecordCsv | None:
        """controller.csv, which only a run with an in-process controller has."""
        path = self.folder / "controller.csv"
        return RecordCsv(path) if path.is_file() else None

    @functools.cached_property
    def events(self) -> list[dict[str, Any]]:
        """events.jsonl, one dict per whole line; none in a folder without it (a bare plant.csv)."""
        path = self.folder / "events.jsonl"
        lines = path.read_text().splitlines() if path.is_file() else []
        return [json.loads(line) for line in lines if line.strip()]

    @functools.cached_property
    def frames(self) -> dict[str, Stream]:
        """The bus log's data frames by name, in time order: what the rig's DBC files describe
        (the IMU, ODrive drives) by message name, a value-table signal as its number, not its
        label; the frames of another drive profile by its description file (`drive_decoder`).
        Error and remote frames carry no signals, and a frame nothing describes or a malformed
        one is left out: the summary's bus figures count those."""
        db = rig_database()
        decode_drive = self.drive_decoder()
        out: dict[str, Stream] = {}
        log = next(self.folder.glob("bus.*"), None)
        if log is None:
            raise FileNotFoundError(f"no bus log (bus.blf, .asc or .mf4) in {self.folder}")
        if log.suffix == ".mf4":
            load_mf4()
        for msg in can.LogReader(str(log)):
            if msg.is_error_frame or msg.is_remote_frame:
                continue
            try:
                m = db.message_by_id(msg.arbitration_id)
            except KeyError:
                decoded = decode_drive(msg) if decode_drive is not None else None
                if decoded is not None:
                    out.setdefault(decoded[0], []).append((msg.timestamp, decoded[1]))
                continue
            try:
                values = m.decode(msg.data, decode_choices=False)
            except (ValueError, cantools.database.DecodeError):
                continue
            out.setdefault(m.name, []).append((msg.timestamp, values))
        return out

    def drive_decoder(self) -> FrameDecoder | None:
        """The decoder of the run's drive profile for the frames the DBC does not describe
        (rig.devices.profiles: MIT's by can_dbc.mit, CiA 402's by the EDS); None for ODrive,
        whose frames the DBC describes, and for a folder without scenario.toml."""
        if not (self.folder / "scenario.toml").is_file():
            return None
        drives = self.scenario.drives.model_dump()
        make = PROFILES[drives["profile"]].decoder
        return None if make is None else make(drives)

    def drives_never_armed(self) -> list[str]:
        """The sides ("left", "right") whose drive never armed (entered closed-loop control, the
        only state in which it applies torque), by the drives' own counts in summary.json. A
        controller that never arms the drives leaves a robot that may well stay up (an upright
        pendulum with no torque), which is not a controller that balanced it."""
        drives = self.summary.get("drives") or {}
        return [SIDE_NAMES[side] for side, drive in drives.items() if not drive["counters"].get("arms")]
