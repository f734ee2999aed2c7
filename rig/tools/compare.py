"""`wiprig compare`: every controller on the same scenarios, one Markdown table and one figure.

Each (scenario, controller) pair is a full rig run over the bus, recorded under
DIR/runs/<scenario>--<controller>/, then scored from its record alone (plant.csv,
and scenario.toml for the references), so the figures mean the same for every law
(a law's own internals differ). A run that falls, stops with an error or cannot
even start is a row of the table, not a crash: comparing controllers is mostly
about the ones that fail. So is a run whose drives never armed (their heartbeats in the bus
log never said CLOSED_LOOP_CONTROL): such a robot may stay up, untouched, but no controller
balanced it, and its row says "never armed", not "stayed up".

A scenario's `[controller] params` belong to the scenario's own controller; another
law runs with TUNINGS (its rig tuning, where its defaults cannot run at 200 Hz) and
the scenario's `model` (what the controller believes of the plant), if any.

The runs are a fixed list of `Job`s handed to a `RunMap`: `in_order` runs them in this process
one after the other (the default: a handful of runs do not pay for a cluster's start); the
campaign engine's `rig.campaign.engine.runner` runs the same jobs on Dask (`--workers`,
`--scheduler`), through the code that runs a campaign's cases. This module cannot import that
one (tools sit below campaigns), so the command line hands it in. Each job runs on its own
in-process bus channel (`on_own_bus`), so that jobs sharing a worker process never share a bus.
"""

from __future__ import annotations

import hashlib
import math
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, TypeVar

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from controllers.laws import LAWS
from rig.loop.run import SETTLING_TIME, run_scenario
from rig.record.reader import RunReader
from rig.record.report import distance
from rig.scenario import Scenario, load_scenario

SCENARIOS = ("default", "li-zhang-2010", "dao-2019")
TILT_BAND = 0.02  # rad: the tilt settling time is when |alpha| enters this band for good
# Law parameters for a law run on a scenario written for another: Li & Zhang's published gains
# diverge at 200 Hz (controllers/li_zhang.py, "Sampling"), so it runs its AT_200HZ retune.
TUNINGS: dict[str, dict[str, Any]] = {"li-zhang": {"Kp": [200.0, 30.0], "Lambda1": [5.0, 1.0], "boundary_layer": 0.2}}
PLANT_COLUMNS = (
    "time",
    "alpha",
    "theta",
    "v",
    "phi_L",
    "phi_R",
    "tau_L",
    "tau_R",
    "friction_use",
    "slipping",
    "fallen",
)


@dataclass
class Score:
    """One run's row. Tilt figures span the whole run (a paper's initial lean counts); tracking
    errors are RMS after SETTLING_TIME, as in summary.json, and None (not measured) for a run
    that ends by then. `never_armed`: the drives ("left", "right") that never armed."""

    scenario: str
    controller: str
    status: str
    folder: Path | None = None
    error: str | None = None
    fall_time: float | None = None
    figures: dict[str, float | None] = field(default_factory=dict)
    never_armed: list[str] = field(default_factory=list)

    @property
    def fell(self) -> bool:
        return self.fall_time is not None


# (key, Markdown header, format) of the figures, in table order
FIGURES = (
    ("tilt_max", "max tilt [rad]", ".4f"),
    ("tilt_rms", "RMS tilt [rad]", ".4f"),
    ("tilt_settling", f"tilt settling [s] (tilt under {TILT_BAND} rad)", ".2f"),
    ("heading_rms", "RMS heading err [rad]", ".4f"),
    ("velocity_rms", "RMS velocity err [m/s]", ".4f"),
    ("position_rms", "RMS position err [m]", ".4f"),
    ("effort", "effort [N^2 m^2 s]", ".1f"),
    ("torque_peak", "peak torque [N m]", ".2f"),
    ("friction_peak", "peak friction use", ".3f"),
    ("slip_events", "slip events", ".0f"),
)


def settling_time(t: np.ndarray, y: np.ndarray, band: float) -> float:
    """The first time after which |y| stays under band: 0 if it always does, inf if it ends outside."""
    outside = np.flatnonzero(np.abs(y) >= band)
    if len(outside) == 0:
        return 0.0
    last = outside[-1]
    return math.inf if last == len(t) - 1 else float(t[last + 1])


def score_record(folder: Path) -> dict[str, float | None]:
    """The table's figures from a record's plant.csv; its resolved scenario gives the references and r."""
    record = RunReader(folder)
    p = record.plant.read(PLANT_COLUMNS)
    scenario = record.scenario
    t = p["time"]
    if len(t) < 2:
        return {}
    dt = np.diff(t, prepend=t[0])  # each sample over the time since the previous one, as rig.metrics
    ref = scenario.references_at(t)
    late = t >= SETTLING_TIME

    def rms(x: np.ndarray, mask: np.ndarray | None = None) -> float | None:
        """RMS over the samples in `mask` (all when None); None when there are none."""
        w = dt if mask is None else dt * mask
        return math.sqrt(float(np.sum(w * x**2) / np.sum(w))) if np.sum(w) > 0 else None

    heading = np.remainder(p["theta"] - ref[:, 2] + math.pi, 2 * math.pi) - math.pi
    slipping = p["slipping"] > 0.5
    fallen = p["fallen"] > 0.5
    return {
        "tilt_max": float(np.max(np.abs(p["alpha"]))),
        "tilt_rms": rms(p["alpha"]),
        "tilt_settling": math.inf if fallen.any() else settling_time(t, p["alpha"], TILT_BAND),
        "heading_rms": rms(heading, late),
        "velocity_rms": rms(p["v"] - ref[:, 1], late),
        "position_rms": rms(distance(p, scenario) - ref[:, 0], late),
        "effort": float(np.sum(dt * (p["tau_L"] ** 2 + p["tau_R"] ** 2))),
        "torque_peak": float(max(np.max(np.abs(p["tau_L"])), np.max(np.abs(p["tau_R"])))),
        "friction_peak": float(np.max(p["friction_use"])),
        "slip_events": float(np.count_nonzero(slipping[1:] & ~slipping[:-1]) + slipping[0]),
    }


def with_controller(
    scenario: Scenario, name: str, duration: float | None = None, faults: Sequence[Any] = ()
) -> Scenario:
    """`scenario` run by `name`: its own params if it is the scenario's controller, else TUNINGS
    plus the scenario's model; telemetry off (a comparison publishes nothing); `faults` (rig.faults
    entries) added to the scenario's own."""
    doc = scenario.model_dump()
    params = doc["controller"]["params"]
    if name != scenario.controller.name:
        params = {**TUNINGS.get(name, {}), **({"model": params["model"]} if "model" in params else {})}
    doc["controller"] |= {"name": name, "params": params}
    doc["rig"] |= {"telemetry": False, **({"duration": duration} if duration else {})}
    doc["fault"] = [*doc["fault"], *(f.model_dump() for f in faults)]
    return Scenario.model_validate(doc)


def run_and_score(
    base: Scenario,
    name: str,
    folder: Path,
    duration: float | None = None,
    faults: Sequence[Any] = (),
    report: bool = True,
) -> Score:
    """One rig run of `base` by controller `name` (with `faults`), recorded in `folder` and scored.
    A run that falls, fails or cannot even start is a Score, not an exception: comparing
    controllers is mostly about the ones that fail."""
    score = Score(base.name, name, "error", folder)
    try:
        scenario = with_controller(base, name, duration, faults)
        result = run_scenario(scenario, controller=name, out=folder, report=report)
        metrics = result.summary.get("metrics") or {}
        score.status, score.error = result.summary["status"], result.summary.get("error")
        score.fall_time = metrics.get("fall_time")
        score.figures = score_record(folder)
        score.never_armed = RunReader(folder).drives_never_armed()
    except Exception as e:  # noqa: BLE001 - a law that cannot start (bad params, no design) is a result
        score.error = f"{type(e).__name__}: {e}"
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "error.txt").write_text(traceback.format_exc())
        if (folder / "plant.csv").is_file():
            score.figures = score_record(folder)
    return score


def on_own_bus(scenario: Scenario, tag: str) -> Scenario:
    """`scenario` on the in-process bus channel `<tag>-bus`, which no other run shares (a name
    ending in digits would not do: python-can's BLF writer reads them as a channel number)."""
    doc = scenario.model_dump()
    doc["bus"]["channel"] = f"{tag}-bus"
    return Scenario.model_validate(doc)


@dataclass(frozen=True)
class Job:
    """One run of a tool: `scenario` by `controller` (with `faults`), recorded in `folder`."""

    scenario: Scenario
    controller: str
    folder: Path
    duration: float | None = None
    faults: tuple[Any, ...] = ()
    report: bool = True


def run_job(job: Job) -> Score:
    """A job's run and score (the task a RunMap runs), on a bus channel of its folder's own."""
    tag = "run-" + hashlib.sha256(str(job.folder).encode()).hexdigest()[:16]
    return run_and_score(
        on_own_bus(job.scenario, tag), job.controller, job.folder, job.duration, job.faults, job.report
    )


def job_failed(job: Job, why: str) -> Score:
    """The row of a job whose task never returned (its worker died): an error, as any failed run."""
    return Score(job.scenario.name, job.controller, "error", job.folder, error=why)


Item = TypeVar("Item")
Result = TypeVar("Result")


class RunMap(Protocol):
    """How a list of runs is carried out: `task(item)` for every item, each yielded with its result
    as it finishes (in any order); an item whose task raised or never returned gets `failed(item,
    why)`. `in_order` here; `rig.campaign.engine.runner` on Dask."""

    def __call__(
        self, task: Callable[[Item], Result], items: Sequence[Item], failed: Callable[[Item, str], Result]
    ) -> Iterator[tuple[Item, Result]]: ...


def in_order(
    task: Callable[[Item], Result], items: Sequence[Item], failed: Callable[[Item, str], Result]
) -> Iterator[tuple[Item, Result]]:
    """The RunMap of this process: each task in turn."""
    for item in items:
        try:
            result = task(item)
        except Exception as e:  # noqa: BLE001 - as on a cluster: a task that raised is its item's failed result
            result = failed(item, f"{type(e).__name__}: {e}")
        yield item, result


def run_jobs(jobs: Sequence[Job], run_map: RunMap, progress: Callable[[Score], str] | None = None) -> list[Score]:
    """Every job's score, in the jobs' order whatever order they finish in; `progress(score)`,
    when given, is printed as each finishes."""
    scores: dict[Path, Score] = {}
    for job, score in run_map(run_job, jobs, job_failed):
        if progress is not None:
            print(progress(score), flush=True)
        scores[job.folder] = score
    return [scores[job.folder] for job in jobs]


def compare(
    scenarios: Sequence[str] = SCENARIOS,
    controllers: Sequence[str] = tuple(LAWS),
    out: Path = Path("compare"),
    duration: float | None = None,
    progress: bool = False,
    run_map: RunMap = in_order,
) -> list[Score]:
    """Run every controller on every scenario (through `run_map`); write out/compare.md,
    out/compare.png, out/runs/."""
    out = Path(out).resolve()  # a worker elsewhere writes where this process means
    bases = [load_scenario(name) for name in scenarios]
    jobs = [Job(base, name, out / "runs" / f"{base.name}--{name}", duration) for base in bases for name in controllers]
    scores = run_jobs(jobs, run_map, (lambda s: f"{s.scenario} / {s.controller}: {outcome(s)}") if progress else None)
    out.mkdir(parents=True, exist_ok=True)
    (out / "compare.md").write_text(markdown_table(scores))
    plot_scores(scores, out / "compare.png")
    return scores


def outcome(score: Score, up: str = "stayed up") -> str:
    """`up`, fell at T s, or the status and error of a run that did not complete; "never armed
    the drives" in place of `up` (and after a fall) when the drives never armed."""
    unarmed = ""
    if score.never_armed:
        unarmed = "never armed the " + ("drives" if len(score.never_armed) > 1 else f"{score.never_armed[0]} drive")
    if score.fell:
        return f"fell at {score.fall_time:.2f} s" + (f" ({unarmed})" if unarmed else "")
    if score.status != "completed":
        return f"{score.status}: {score.error}"
    return unarmed or up


def _cell(value: float | None, fmt: str) -> str:
    """A figure as the table shows it: "-" when it was not measured."""
    if value is None:
        return "-"
    return "never" if math.isinf(value) else format(value, fmt)


def markdown_table(scores: Sequence[Score]) -> str:
    """One row per run; a failed run keeps its row with what could be measured."""
    header = ["scenario", "controller", "outcome", *(h for _, h, _ in FIGURES)]
    lines = [
        (
            f"Tilt over the whole run; tracking errors RMS after {SETTLING_TIME:g} s (-: the run ended by then); "
            "position error s - s_ref (s from the wheel angles, as the controllers estimate it); "
            "effort = integral of tau_L^2 + tau_R^2."
        ),
        "",
        "| " + " | ".join(header) + " |",
        "|" + "|".join("---" for _ in header) + "|",
    ]
    for s in scores:
        cells = [s.scenario, s.controller, outcome(s).replace("|", "/")]
        cells += [_cell(s.figures.get(key), fmt) for key, _, fmt in FIGURES]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


PLOTTED = (
    "tilt_max",
    "tilt_settling",
    "heading_rms",
    "position_rms",
    "effort",
    "torque_peak",
    "friction_peak",
    "velocity_rms",
)
NEGLIGIBLE = 1e-12  # a figure at or under this (SI units) is a zero with round-off: below any figure's resolution
_MARK = 0.03  # height of a panel's marks (0, n/a, x), in axes coordinates: on its bottom edge
LOG_FOOT = 4.0  # a log panel's axis starts this factor under its smallest bar


def plot_scores(scores: Sequence[Score], path: Path) -> Path:
    """compare.png: `draw_scores`, saved."""
    draw_scores(scores).savefig(path, dpi=100)
    return path


def draw_scores(scores: Sequence[Score]) -> Figure:
    """Small multiples, one per figure (each axes labelled with its key): bars grouped by scenario,
    one colour per controller, log scale (the laws differ by orders of magnitude). What a log
    axis cannot draw is marked on the panel's bottom edge instead of faked as a tiny bar: "0"
    for a zero, "n/a" for a figure not measured (a tracking error of a run that ended before it
    was counted), x for a fall, a failed run or a tilt that never settled."""
    scenarios = list(dict.fromkeys(s.scenario for s in scores))
    controllers = list(dict.fromkeys(s.controller for s in scores))
    by_pair = {(s.scenario, s.controller): s for s in scores}
    fig = Figure(figsize=(12, 2.6 * math.ceil(len(PLOTTED) / 2)), layout="constrained")
    FigureCanvasAgg(fig)
    fig.suptitle(
        "controllers compared on the rig (log scale; on a panel's bottom edge, 0: zero, "
        "n/a: not measured, x: fell, failed or never settled)"
    )
    axes = fig.subplots(math.ceil(len(PLOTTED) / 2), 2).ravel()
    width = 0.8 / max(len(controllers), 1)
    headers = {key: h for key, h, _ in FIGURES}
    for ax, key in zip(axes, PLOTTED, strict=False):  # the grid's last row may have one more
        ax.set_label(key)
        edge = ax.get_xaxis_transform()  # x in data, y in axes coordinates: the bottom edge is y = 0
        for j, name in enumerate(controllers):
            bars: list[tuple[float, float]] = []
            for i, scenario in enumerate(scenarios):
                s = by_pair.get((scenario, name))
                x = i + (j - (len(controllers) - 1) / 2) * width
                value = s.figures.get(key) if s else None
                if s is None or s.fell or s.status != "completed" or (value is not None and math.isinf(value)):
                    ax.plot([x], [_MARK], "x", color=f"C{j}", markersize=8, markeredgewidth=2, transform=edge)
                elif value is None or value <= NEGLIGIBLE:
                    ax.text(
                        x,
                        _MARK,
                        "n/a" if value is None else "0",
                        color=f"C{j}",
                        transform=edge,
                        ha="center",
                        va="center",
                        fontsize=8,
                        fontweight="bold",
                    )
                else:
                    bars.append((x, value))
            ax.bar([x for x, _ in bars], [v for _, v in bars], width, label=name, color=f"C{j}")
        heights = [bar.get_height() for bar in ax.patches]
        if heights:  # the axis starts under the smallest bar, so that it shows and the marks stay clear
            ax.set_yscale("log")
            ax.set_ylim(bottom=min(heights) / LOG_FOOT)
        else:  # nothing a log axis could draw: a plain axis under the marks
            ax.set_yticks([])
        ax.set_xlim(-0.5, len(scenarios) - 0.5)  # the outer groups' marks, which no bar widens the axis for
        ax.set_xticks(range(len(scenarios)), scenarios, fontsize=8)
        ax.set_title(headers[key], fontsize=9)
        ax.grid(True, axis="y", linewidth=0.3)
    for ax in axes[len(PLOTTED) :]:
        ax.set_visible(False)
    fig.legend(*axes[0].get_legend_handles_labels(), loc="outside lower center", ncols=len(controllers), fontsize=8)
    return fig
