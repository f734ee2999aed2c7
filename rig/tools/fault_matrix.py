"""`wiprig fault-matrix`: every controller against every fault of a fault set, one Markdown table.

Each controller runs the scenario without a fault (its baseline) and once per fault,
in lockstep with the scenario's seeds: a faulted run is the baseline exactly up to the fault's
start, so every difference in its figures is the fault's doing. The runs and their scores are
`wiprig compare`'s (rig/tools/compare.py): recorded under DIR/runs/<fault>--<controller>/ and
scored from plant.csv, as one list of jobs through a `RunMap` (in this process by default, or on
Dask through the campaign engine: `--workers`, `--scheduler`). A cell says whether the robot
survived or fell, and which figure grew most over that controller's baseline, with its value and
the ratio.

The standard set (rig/faults/sets/standard.toml) holds one representative instance of each fault
kind; a matrix runs those that work with its scenario's drive profile. `fault_set` reads any
file of scenario-style `[[fault]]` tables.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from controllers.laws import LAWS, ControllerError, law_names
from rig.faults import FaultError, format_fault, parse_fault, validate_fault
from rig.scenario import Scenario, load_scenario
from rig.tools.compare import FIGURES, Job, RunMap, Score, in_order, outcome, run_jobs

STANDARD_FAULTS = Path(__file__).resolve().parents[1] / "faults" / "sets" / "standard.toml"
DURATION = 8.0  # [s] of every run: the standard faults start at 3 s
BASELINE = "(no fault)"
UNCHANGED = 1e-9  # a relative change below this is no change (the baseline is repeated exactly)
_FORMATS = {key: fmt for key, _, fmt in FIGURES}


def fault_set(path: str | Path = STANDARD_FAULTS, profile: str | None = None) -> list[Any]:
    """The `[[fault]]` tables of a TOML file, validated as a scenario's; errors name the file and
    the entry. With `profile`, only those that work with that `drives.profile`."""
    path = Path(path)
    if not path.is_file():
        raise FaultError(f"fault set {path}: no such file")
    try:
        doc = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise FaultError(f"fault set {path}: not valid TOML: {e}") from None
    extra = sorted(set(doc) - {"fault"})
    if extra or not isinstance(doc.get("fault"), list) or not doc["fault"]:
        raise FaultError(f"fault set {path}: expected [[fault]] tables only" + (f", not {extra}" if extra else ""))
    faults = [validate_fault(table, f"fault set {path}: fault {i}") for i, table in enumerate(doc["fault"])]
    return [f for f in faults if profile is None or f.profile_refusal(profile) is None]


@dataclass
class Degradation:
    """The figure that grew most over the baseline: ratio inf when it was 0 (or finite) before."""

    figure: str
    value: float
    baseline: float
    ratio: float

    def __str__(self) -> str:
        if math.isinf(self.ratio):  # from 0 (or to never): the values say it, at any scale
            return f"{self.figure} {_number(self.baseline, '.3g')} -> {_number(self.value, '.3g')}"
        change = f"+{100 * (self.ratio - 1):.2g} %" if self.ratio < 1.1 else f"x{self.ratio:.3g}"
        return f"{self.figure} {_number(self.value, _FORMATS[self.figure])} ({change})"


def worst_degradation(figures: Mapping[str, float | None], baseline: Mapping[str, float | None]) -> Degradation | None:
    """The figure with the largest ratio to its baseline value (every figure is worse when larger);
    None when no figure grew. A figure that was 0 and is not, or that became infinite (a tilt that
    never settles again), has an infinite ratio; among those the first in FIGURES' order wins. A
    figure not measured in either run (None: a tracking error of a run that ended before it was
    counted) is not compared."""
    worst: Degradation | None = None
    for key, _, _ in FIGURES:
        value, base = figures.get(key), baseline.get(key)
        if value is None or base is None or value <= base * (1 + UNCHANGED) + 1e-12:
            continue
        ratio = math.inf if base <= 0 or math.isinf(value) else value / base
        if worst is None or ratio > worst.ratio:
            worst = Degradation(key, value, base, ratio)
    return worst


def cell(score: Score, baseline: Score | None) -> str:
    text = outcome(score, up="survived")
    if baseline is not None and score.figures and baseline.figures:
        worst = worst_degradation(score.figures, baseline.figures)
        text += f"; {worst}" if worst else "; no figure worse"
    return text.replace("|", "/").replace("\n", " ")


@dataclass
class Matrix:
    scenario: Scenario
    duration: float
    faults: list[str]  # the labels (format_fault), in row order
    controllers: list[str]
    baselines: dict[str, Score]  # controller -> its fault-free run
    cells: dict[tuple[str, str], Score]  # (fault label, controller) -> run

    def markdown(self) -> str:
        s = self.scenario
        header = ["fault", *self.controllers]
        lines = [
            f"Fault matrix: scenario `{s.name}`, {self.duration:g} s per run, lockstep, rig.seed {s.rig.seed}, "
            f"fault_seed {s.fault_seed}. Each cell: survived or fell, then the figure that grew most over the "
            "controller's fault-free run (first row): its value and the ratio to the fault-free value "
            "(`+n %` under x1.1, `a -> b` from 0 or to never). Figures as in `wiprig compare` (rig/compare.py): "
            + ", ".join(f"{key} = {h}" for key, h, _ in FIGURES)
            + ".",
            "",
            "| " + " | ".join(header) + " |",
            "|" + "|".join("---" for _ in header) + "|",
            "| " + " | ".join([BASELINE, *(cell(self.baselines[c], None) for c in self.controllers)]) + " |",
        ]
        for label in self.faults:
            cells = [cell(self.cells[label, c], self.baselines[c]) for c in self.controllers]
            lines.append("| " + " | ".join([f"`{label}`", *cells]) + " |")
        return "\n".join(lines) + "\n"


def fault_matrix(
    scenario: str | Path = "default",
    controllers: Sequence[str] = tuple(LAWS),
    faults: Sequence[Any] | None = None,
    out: Path = Path("fault-matrix"),
    duration: float = DURATION,
    progress: bool = False,
    run_map: RunMap = in_order,
    fault_file: str | Path = STANDARD_FAULTS,
) -> Matrix:
    """Run every controller without a fault and with each fault (`faults`: rig.faults entries or
    their command-line strings; default: the set in `fault_file`, the standard one unless given,
    less the kinds made for another drive profile than the scenario's), through `run_map`; write
    out/fault-matrix.md and the records under out/runs/ (without report.png: a matrix is a few
    hundred runs)."""
    out = Path(out).resolve()  # a worker elsewhere writes where this process means
    base = load_scenario(scenario, ["rig.mode='lockstep'", f"rig.duration={duration!r}"])
    if faults is None:
        entries = fault_set(fault_file, profile=base.drives.profile)
    else:
        entries = [parse_fault(f) if isinstance(f, str) else f for f in faults]
    unknown = [c for c in controllers if c not in law_names() and ":" not in c]
    if unknown or not controllers:
        raise ControllerError(f"controllers {unknown or list(controllers)}: choose from {list(LAWS)}")
    if not entries:
        raise FaultError("fault matrix: no faults to run")
    labels = [format_fault(f) for f in entries]
    for label, f in zip(labels, entries, strict=True):
        if f.t_start >= duration:
            raise FaultError(f"fault {label!r} starts at {f.t_start:g} s, not within the {duration:g} s runs")
    if len(set(labels)) != len(labels):
        raise FaultError(f"fault matrix: a fault is given twice: {sorted(x for x in labels if labels.count(x) > 1)}")
    jobs, row_of = [], {}
    for label, f in [(BASELINE, None), *zip(labels, entries, strict=True)]:  # the baselines first
        for name in controllers:
            folder = out / "runs" / f"{'no-fault' if f is None else _slug(label)}--{name}"
            jobs.append(Job(base, name, folder, faults=() if f is None else (f,), report=False))
            row_of[folder] = label
    shown = (lambda s: f"{row_of[s.folder]} / {s.controller}: {cell(s, None)}") if progress else None
    matrix = Matrix(base, duration, labels, list(controllers), {}, {})
    for job, score in zip(jobs, run_jobs(jobs, run_map, shown), strict=True):
        if row_of[job.folder] == BASELINE:
            matrix.baselines[job.controller] = score
        else:
            matrix.cells[row_of[job.folder], job.controller] = score
    out.mkdir(parents=True, exist_ok=True)
    (out / "fault-matrix.md").write_text(matrix.markdown())
    return matrix


def _number(value: float, fmt: str) -> str:
    return "never" if math.isinf(value) else format(value, fmt)


def _slug(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=+-]+", "_", label)
