"""The results table: one row per case, streamed to results.csv, gathered into results.parquet.

results.csv is appended to a row at a time and flushed as each case finishes, so whatever ends
the campaign (Ctrl-C, a lost client, a power cut short of the last line) leaves every finished
case on disk; it is also what `--resume` reads back, by key. results.parquet is written at the
end from the CSV, typed (pyarrow) and sorted by case_id, for whatever studies the table.

The columns, in order: case_id, controller, one per varied key (named by the key), faults (the
texts joined by "; ", "" for none), seed, status (the run's: completed, error, bus_lost, ...),
fell, fall_time, the figures (`wiprig compare`'s scoring of the record, `SCORED`, then summary.json's
`FROM_SUMMARY`: the tilt after the settling time, slip time, bus load), error ("" for none),
wall_time [s], worker (host:pid) and key.
"""

from __future__ import annotations

import csv
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, TextIO

import pyarrow as pa
import pyarrow.csv

from rig.campaign.design import Case
from rig.campaign.spec import CampaignError, CampaignSpec

SCORED = {
    "tilt_max": "tilt_max",
    "tilt_rms": "tilt_rms",
    "heading_rms": "heading_rms",
    "velocity_rms": "velocity_rms",
    "settling_time": "tilt_settling",  # s until |tilt| stays under compare.TILT_BAND; inf: never
    "torque_peak": "torque_peak",
    "control_effort": "effort",
    "friction_peak": "friction_peak",
    "slip_events": "slip_events",
}
"""Row column -> the figure of `rig.tools.compare.score_record` it holds."""

FROM_SUMMARY = {
    "tilt_max_settled": ("tilt", "max"),  # after rig.loop.run.SETTLING_TIME (2 s): a paper's initial lean left out
    "tilt_rms_settled": ("tilt", "rms"),
    "slip_time": ("slip", "time"),
    "bus_load_worst": ("bus", "load_worst"),
}
"""Row column -> where it is in summary.json's metrics."""

_TYPES = {float: pa.float64(), int: pa.int64(), str: pa.string(), bool: pa.bool_()}


def columns(spec: CampaignSpec) -> dict[str, type]:
    """The table's columns and their types, in order."""
    return {
        "case_id": str,
        "controller": str,
        **{key: law.value_type() for key, law in spec.vary.items()},
        "faults": str,
        "seed": int,
        "status": str,
        "fell": bool,
        "fall_time": float,
        **dict.fromkeys(SCORED, float),
        "slip_events": int,  # a count: it keeps its place among SCORED, as an int
        **dict.fromkeys(FROM_SUMMARY, float),
        "error": str,
        "wall_time": float,
        "worker": str,
        "key": str,
    }


def result_row(
    case: Case,
    status: str,
    *,
    error: str | None = None,
    fall_time: float | None = None,
    figures: Mapping[str, float | None] | None = None,
    metrics: Mapping[str, Any] | None = None,
    wall_time: float = 0.0,
    worker: str = "",
) -> dict[str, Any]:
    """A case's row: what the run scored (`figures`, compare's) and summarised (`metrics`);
    a figure that was not measured is empty (None)."""
    figures, metrics = figures or {}, metrics or {}
    row: dict[str, Any] = {
        "case_id": case.case_id,
        "controller": case.controller,
        **case.values,
        "faults": "; ".join(case.faults),
        "seed": case.seed,
        "status": status,
        "fell": fall_time is not None,
        "fall_time": fall_time,
    }
    row |= {column: figures.get(figure) for column, figure in SCORED.items()}
    if row["slip_events"] is not None:
        row["slip_events"] = int(row["slip_events"])
    for column, (part, name) in FROM_SUMMARY.items():
        row[column] = (metrics.get(part) or {}).get(name)
    return row | {"error": error or "", "wall_time": wall_time, "worker": worker, "key": case.key}


def outcome(row: Mapping[str, Any]) -> str:
    """A typed row's outcome: "fell" (whatever the status: a fall is a fall), "up" (completed) or
    "error" (a run that ended otherwise, which says nothing about the controller either way)."""
    return "fell" if row["fell"] else "up" if row["status"] == "completed" else "error"


class ResultsCsv:
    """OUT/results.csv, one line per finished case, flushed as it is written. Opened on a resumed
    campaign, it keeps the complete rows already there (a line cut short when the campaign was
    stopped is dropped: that case runs again) and `keys` says which cases they are. `fell` and
    `errors` count the rows with a fall and with a run that did not complete."""

    def __init__(self, path: Path, names: list[str], resume: bool = False) -> None:
        self.path = path
        self.names = names
        kept = list(self._complete_rows()) if resume and path.is_file() else []
        self.keys: set[str] = set()
        self.fell = self.errors = 0
        for row in kept:
            self._count(row)
        self._file: TextIO = path.open("w", newline="")
        self._writer = csv.DictWriter(self._file, names)
        self._writer.writeheader()
        self._writer.writerows(kept)
        self._file.flush()

    def _complete_rows(self) -> Iterator[dict[str, str]]:
        with self.path.open(newline="") as f:
            reader = csv.DictReader(f)
            if reader.fieldnames != self.names:
                raise CampaignError(f"{self.path}: its columns are not this campaign's: it cannot be resumed")
            for row in reader:
                if None not in row.values() and None not in row:  # a short or a long line is a torn one
                    yield row

    def add(self, row: Mapping[str, Any]) -> bool:
        """Write a finished case's row; False (nothing written) when the case is there already."""
        if row["key"] in self.keys:
            return False
        self._count(row)
        self._writer.writerow(row)
        self._file.flush()
        return True

    def _count(self, row: Mapping[str, Any]) -> None:
        """Count a row, typed or as read back from the file ("True")."""
        self.keys.add(row["key"])
        self.fell += str(row["fell"]) == "True"
        self.errors += row["status"] != "completed"

    def close(self) -> None:
        self._file.close()


def read_table(path: Path, spec: CampaignSpec) -> pa.Table:
    """results.csv as a typed table, sorted by case_id (an empty figure is null, "" stays "")."""
    types = {name: _TYPES[kind] for name, kind in columns(spec).items()}
    return pyarrow.csv.read_csv(path, convert_options=pyarrow.csv.ConvertOptions(column_types=types)).sort_by("case_id")
