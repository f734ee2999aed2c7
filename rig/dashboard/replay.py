"""The replay side: a finished run's record, read once through `RunReader`, as a `Feed`.

The page reads a replay as it reads a live rig, with a clock of its own (the time slider,
play and pause) in place of the rig's newest sample. What the record holds differs from the
telemetry in three ways, each made alike here:

- plant.csv has every step (1 kHz); it is read in blocks and kept at the telemetry's rate
  (`RATE_HZ`), so memory stays flat whatever the record's length and the page shows what it
  would have shown live;
- the bus load is not in the record as a series: it is counted again from the bus log's frames
  with the rig's own `Metrics` (per 100 ms window, worst-case bit stuffing, as the summary's);
- timing is the whole run's (summary.json: its real-time factor and lateness p99).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from can_dbc.codec import rig_database
from rig.dashboard import DashboardError
from rig.dashboard.buffers import Rolling
from rig.dashboard.events import EventLog
from rig.dashboard.feed import Feed, lateness_text
from rig.dashboard.signals import PLANT_COLUMNS, RunSetup
from rig.errors import ScenarioError
from rig.record.metrics import Metrics
from rig.record.reader import RunReader

RATE_HZ = 100.0  # plant rows kept per simulated second: the telemetry's default plant rate
BLOCK_ROWS = 20_000


class Replay(Feed):
    """A run record as a feed: every buffer full from the start, nothing appended later."""

    def __init__(self, folder: Path) -> None:
        folder = Path(folder)
        if not (folder / "plant.csv").is_file() or not (folder / "scenario.toml").is_file():
            raise DashboardError(
                f"--replay {folder}: not a run record (no plant.csv and scenario.toml; "
                "a record is the folder `wiprig run` writes, runs/<time>-<scenario>/)"
            )
        super().__init__(folder.name)
        self.reader = reader = RunReader(folder)
        self.summary = reader.summary
        self.state = f"record ({self.summary.get('status', '?')})"
        try:
            self.setup = RunSetup.from_document(reader.scenario.model_dump())
            step, bitrate = reader.scenario.rig.step, reader.scenario.bus.bitrate
        except ScenarioError:  # a law this machine does not have: names from the summary, no references
            self.setup = RunSetup(scenario=str(self.summary.get("scenario", "?")))
            step, bitrate = 0.001, 1_000_000
        try:
            self.plant = Rolling.from_columns(self._plant(reader, step))
        except ValueError as e:  # a plant.csv without the FMU's columns
            raise DashboardError(f"--replay {folder}: {e}") from None
        self.bus = Rolling.from_columns(self._bus_load(reader, bitrate))
        self.events = EventLog(({**e, "t": e["time"]} for e in reader.events), maxlen=None)
        if reader.controller is not None:
            name = str((self.summary.get("controller") or {}).get("name") or self.setup.controller)
            columns = reader.controller.read()
            self.controllers = {name: Rolling.from_columns({"t": columns.pop("time"), **columns})}

    @staticmethod
    def _plant(reader: RunReader, step: float) -> dict[str, np.ndarray]:
        """plant.csv's PLANT_COLUMNS at RATE_HZ, a block of rows at a time."""
        stride = max(1, round(1.0 / (RATE_HZ * step)))
        names = ["time", *PLANT_COLUMNS[1:]]
        kept: list[dict[str, np.ndarray]] = []
        first = 0  # the row number of the block's first row
        for block in reader.plant.blocks(names, BLOCK_ROWS):
            offset = -first % stride
            kept.append({name: column[offset::stride] for name, column in block.items()})
            first += len(block["time"])
        columns = {name: np.concatenate([b[name] for b in kept]) if kept else np.empty(0) for name in names}
        return {"t": columns.pop("time"), **columns}

    @staticmethod
    def _bus_load(reader: RunReader, bitrate: float) -> dict[str, np.ndarray]:
        """The bus load per 100 ms window, counted from the bus log's frames, each window at its end."""
        metrics = Metrics(bitrate)
        db = rig_database()
        try:
            streams = reader.frames
        except FileNotFoundError:  # a record without its bus log
            streams = {}
        messages = {name: db.message(name) for name in streams}
        in_time_order = sorted((t, name) for name, frames in streams.items() for t, _ in frames)
        for t, name in in_time_order:  # Metrics counts a frame in the window it is fed in
            m = messages[name]
            metrics.frame(t, m.frame_id, m.length, is_extended_id=m.is_extended_frame)
        starts, loads = metrics.bus_load_series()
        return {"t": starts + metrics.window, "load": loads, "errors": np.zeros(len(loads))}

    def timing(self, t: float) -> tuple[float | None, str]:
        realtime = self.summary.get("realtime") or {}
        return self.summary.get("real_time_factor"), lateness_text(realtime.get("p99_us"))
