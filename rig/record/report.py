"""report.png: a run at a glance, drawn from the run folder's plant.csv, controller.csv,
events.jsonl, summary.json and the metrics.

Every run has the COMMON_PANELS: six from plant.csv and the metrics (tilt, heading, speed,
torque, friction, bus load) and the events strip from events.jsonl. When the record has a
controller.csv (an in-process controller's internals), the panels listed for that law in
CONTROLLER_PANELS follow, so a paper's controller is shown as the paper shows it (Li & Zhang's
Figs. 2-8, Dao's phase switch). The panel lists are data: a law gets its figures by adding an
entry, not code. A real-time run ends with its lateness. Every time panel shares one time axis
and shows the injected faults' windows (rig.record.panels draws those, the events, the lateness,
and keeps scales and legends readable). The panels drawn are named in the PNG's own text chunks
(`report_panels`) and, in the figure `draw_report` returns, as each axes' label: that is how a
test knows what the figure holds.

Drawn with matplotlib's Agg canvas directly (no pyplot), so it needs no display
and leaves the caller's matplotlib backend alone. The record is read with
rig.record.reader, plant.csv a block of rows at a time, each signal reduced on
the way to a min/max envelope of at most MAX_POINTS points (which keeps every
peak that plain subsampling could drop), so drawing a 1000 s run takes no more
memory than a 10 s one.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from rig.record.files import replace_file
from rig.record.metrics import Metrics
from rig.record.panels import (
    MIN_SPAN,
    at_least,
    draw_events,
    draw_friction,
    draw_lateness,
    fault_legend,
    fault_windows,
    fit_path,
    legend_outside,
    path_aspect,
    shade_faults,
)
from rig.record.reader import RecordCsv, RunReader
from rig.scenario import Scenario

MAX_POINTS = 5000
BLOCK_ROWS = 20_000  # plant.csv rows parsed at a time: a few MB, whatever the run's length
COLUMNS = ("time", "alpha", "theta", "v", "tau_L", "tau_R", "friction_use")
# plant.csv columns the derived signals need; a record without them just draws fewer lines
OPTIONAL_COLUMNS = ("x", "y", "phi_L", "phi_R", "F_lat")
LOAD_BUDGET = 0.5  # worst-case bus load the message set must stay under (can-message-set.md)
PANEL_HEIGHT = 2.3  # inches per panel, on average: the figure is this times the panels tall
PANELS_KEY, CONTROLLER_KEY = "wiprig panels", "wiprig controller"  # report.png text chunks
DEG = math.degrees(1.0)


def _bucket(rows: int, max_points: int) -> int:
    """Rows per envelope bucket: 1 (every row kept) when the rows fit in max_points."""
    return 1 if rows <= max_points else math.ceil(rows / (max_points // 2))


def _reduce(t: np.ndarray, y: np.ndarray, bucket: int) -> tuple[np.ndarray, np.ndarray]:
    if bucket == 1:
        return t, y
    starts = np.arange(0, len(t), bucket)
    lo, hi = np.minimum.reduceat(y, starts), np.maximum.reduceat(y, starts)
    return np.repeat(t[starts], 2), np.column_stack([lo, hi]).ravel()


def envelope(t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) reduced to each bucket's minimum and maximum, at most max_points points."""
    return _reduce(t, y, _bucket(len(t), max_points))


@dataclass
class Reduced:
    """Signals of plant.csv as drawn: min/max envelopes against time, and for x-y plots the first
    sample of every bucket."""

    envelopes: dict[str, tuple[np.ndarray, np.ndarray]]
    samples: dict[str, np.ndarray]

    def __getitem__(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        return self.envelopes[name]


def reduce_plant(
    path: Path,
    scenario: Scenario,
    columns: Sequence[str],
    derived: Sequence[str] = (),
    max_points: int = MAX_POINTS,
    block_rows: int = BLOCK_ROWS,
) -> Reduced:
    """`columns` of plant.csv and the DERIVED signals `derived`, read and reduced a block of rows at
    a time. Blocks hold whole buckets, so the envelope is the one of the whole series; each block
    after the first starts with the previous one's last row, for the rates' backward difference.
    A derived signal whose inputs the record lacks is left out."""
    plant = RecordCsv(path)
    columns = ["time", *(c for c in columns if c != "time")]
    bucket = _bucket(plant.rows, max_points)
    names = [*columns, *derived]
    pieces: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {n: [] for n in names}
    samples: dict[str, list[np.ndarray]] = {n: [] for n in names}
    previous: dict[str, np.ndarray] | None = None
    for block in plant.blocks(columns, bucket * max(1, block_rows // bucket)):
        overlap = previous is not None
        values = dict(block) if previous is None else {c: np.concatenate([previous[c], block[c]]) for c in columns}
        previous = {c: y[-1:].copy() for c, y in block.items()}  # copies: a view would keep the whole block alive
        for name in derived:
            if name in pieces:
                try:
                    values[name] = DERIVED[name](values, scenario)
                except KeyError:  # the record lacks an input of this signal
                    del pieces[name], samples[name]
        t = values["time"][overlap:]
        for name in pieces:
            y = values[name][overlap:]
            pieces[name].append(_reduce(t, y, bucket))
            samples[name].append(y[::bucket].copy())
    empty = (np.empty(0), np.empty(0))
    return Reduced(
        envelopes={n: tuple(np.concatenate(a) for a in zip(*p)) if p else empty for n, p in pieces.items()},  # type: ignore[misc]
        samples={n: np.concatenate(p) if p else np.empty(0) for n, p in samples.items()},
    )


# -- signals derived from plant.csv and the scenario --------------------------------------------


def distance(plant: Mapping[str, np.ndarray], scenario: Scenario) -> np.ndarray:
    """s as the controller's estimator has it: r times the absolute wheel angle (encoder + tilt)."""
    r = scenario.plant.r_wheel
    return 0.5 * r * (plant["phi_L"] + plant["phi_R"]) + r * plant["alpha"]


def _rate(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Backward-difference rate, the first sample's set to 0 (no step before the run)."""
    return np.concatenate([[0.0], np.diff(y) / np.diff(t)]) if len(t) > 1 else np.zeros_like(y)


def _refs(p: dict[str, np.ndarray], s: Scenario) -> np.ndarray:
    """The references at p's times (s.references_at), computed once per block."""
    if "_references" not in p:
        p["_references"] = s.references_at(p["time"])
    return p["_references"]


Derived = Callable[[dict[str, np.ndarray], Scenario], np.ndarray]
DERIVED: dict[str, Derived] = {
    "theta_ref": lambda p, s: _refs(p, s)[:, 2],
    "v_ref": lambda p, s: _refs(p, s)[:, 1],
    "heading_error": lambda p, s: np.remainder(p["theta"] - _refs(p, s)[:, 2] + math.pi, 2 * math.pi) - math.pi,
    "position_error": lambda p, s: distance(p, s) - _refs(p, s)[:, 0],
    "tau_L_rate": lambda p, s: _rate(p["time"], p["tau_L"]),
    "tau_R_rate": lambda p, s: _rate(p["time"], p["tau_R"]),
}


# -- panels as data -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Line:
    """One curve: a column of plant.csv ("plant"), of controller.csv ("controller") or a DERIVED signal."""

    column: str
    source: Literal["plant", "controller", "derived"] = "plant"
    label: str | None = None
    scale: float = 1.0
    style: str = "-"


@dataclass(frozen=True)
class Panel:
    """One axes. xy: the first line is plotted against the second's values, not time (a trajectory)."""

    name: str
    ylabel: str
    lines: tuple[Line, ...]
    xy: bool = False


def _c(column: str, label: str | None = None, scale: float = 1.0, style: str = "-") -> Line:
    return Line(column, "controller", label, scale, style)


def _d(column: str, label: str | None = None, scale: float = 1.0, style: str = "-") -> Line:
    return Line(column, "derived", label, scale, style)


TRAJECTORY = Panel("trajectory", "y [m]", (Line("x"), Line("y")), xy=True)

# Per law (its `name`): the panels after the six common ones. Li & Zhang: the paper's Figs. 2-8
# (2 heading and 5 velocity and 6 torques are common panels); Dao: the switch from (35) to the
# backstepping input, which the torque rate shows to be smooth, and this project's LeanPlan if on.
CONTROLLER_PANELS: dict[str, tuple[Panel, ...]] = {
    "li_zhang": (
        Panel(
            "heading_error",
            "heading error [deg] (Fig. 3)",
            (_d("heading_error", "theta - theta_d", DEG), _c("e_theta", "law's e_theta", DEG, "--")),
        ),
        Panel(
            "tilt_error",
            "tilt error [deg] (Fig. 4)",
            (
                Line("alpha", label="alpha - alpha_d (plant)", scale=DEG),
                _c("e_alpha", "law's e_alpha (measured)", DEG, "--"),
            ),
        ),
        Panel(
            "force_error",
            "force [N] (Fig. 7)",
            (
                _c("lambda_e", "lambda_e (law)"),
                _c("F_lat_model", "lateral force (law's model)", style="--"),
                Line("F_lat", label="F_lat (plant)", style=":"),
            ),
        ),
        Panel("force_loop", "force loop output [N]", (_c("tau_b", "tau_b (54), projected out"),)),
        Panel("adaptation", "adaptive c_i [1]", tuple(_c(f"c{i}", f"c{i}") for i in range(1, 7))),
        TRAJECTORY,
    ),
    "dao": (
        Panel(
            "position_error",
            "position error [m]",
            (
                _d("position_error", "s - s_ref"),
                _c("x_e", "law's x_e = x - x_d", 1.0, "--"),
                _c("x_d", "LeanPlan's x_d - s_ref", 1.0, ":"),
            ),
        ),
        Panel(
            "planned_lean",
            "tilt [deg]",
            (Line("alpha", label="alpha", scale=DEG), _c("alpha_d", "LeanPlan's alpha_d (0: no plan)", DEG, "--")),
        ),
        Panel(
            "torque_rate",
            "torque rate [N m/s]",
            (_d("tau_L_rate", "d tau_L/dt"), _d("tau_R_rate", "d tau_R/dt", style="--")),
        ),
        Panel(
            "virtual_input",
            "virtual input u [m/s^2]",
            (
                _c("u", "u applied"),
                _c("u_lyap", "u (35)", style=":"),
                _c("u_bar", "u_bar (36)", style=":"),
                _c("u3", "u3 (37)", style="--"),
            ),
        ),
        Panel("phase", "phase [1]", (_c("phase", "1: (35), 2: (36)-(37)"),)),
        TRAJECTORY,
    ),
    "lqr": (
        Panel("position_error", "position error [m]", (_d("position_error", "s - s_ref"),)),
        TRAJECTORY,
    ),
    "pid": (
        Panel(
            "tilt_setpoint",
            "tilt [deg]",
            (Line("alpha", label="alpha", scale=DEG), _c("alpha_sp", "set-point", DEG, "--")),
        ),
        TRAJECTORY,
    ),
}
COMMON_PANELS = ("tilt", "heading", "speed", "torque", "friction", "bus", "events")
LATENESS_PANEL = "lateness"  # the last panel of a real-time run
PANEL_WEIGHT = {"events": 1.3, "lateness": 0.9}  # heights, in panels (others: 1; an x-y path: by its shape)
TRAJECTORY_WIDTH = 9.0  # inches: about the width an x-y panel's box gets in the 12 in figure


def write_report(folder: Path, scenario: Scenario, metrics: Metrics | None) -> Path:
    """Draw `folder/report.png` (whole or not at all: a failed write raises RecordError and leaves
    no half-written picture)."""
    fig, names, law = draw_report(folder, scenario, metrics)
    path = Path(folder) / "report.png"
    metadata = {PANELS_KEY: " ".join(names), CONTROLLER_KEY: law}
    replace_file(path, lambda partial: fig.savefig(partial, format="png", dpi=100, metadata=metadata))
    return path


def draw_report(folder: Path, scenario: Scenario, metrics: Metrics | None) -> tuple[Figure, list[str], str]:
    """(the figure, its panels' names, the law) of the record in `folder`. Each axes carries its
    panel's name as its label (`Axes.get_label`); the status (and error) in the title come from
    `folder/summary.json`, the fault windows from its faults, the events strip from events.jsonl."""
    record = RunReader(folder)
    header = record.plant.header  # the columns to ask for
    summary = record.summary
    law = (summary.get("controller") or {}).get("name") or scenario.controller.name.replace("-", "_")
    internals = record.controller.read() if record.controller is not None else None
    panels = CONTROLLER_PANELS.get(law, ()) if internals is not None else ()
    lines = [line for p in panels for line in p.lines]
    columns = [
        *COLUMNS,
        *(c for c in OPTIONAL_COLUMNS if c in header),
        *(x.column for x in lines if x.source == "plant" and x.column in header),
    ]
    derived = [x.column for x in lines if x.source == "derived"]
    plant = reduce_plant(record.plant.path, scenario, list(dict.fromkeys(columns)), list(dict.fromkeys(derived)))

    realtime = scenario.rig.mode == "realtime"
    names = [*COMMON_PANELS, *(p.name for p in panels), *([LATENESS_PANEL] if realtime else [])]
    height = PANEL_HEIGHT * len(names)  # the panels share it by their weights
    fig = Figure(figsize=(12, height), layout="constrained")
    FigureCanvasAgg(fig)
    title = f"{scenario.name}: {summary.get('status', '?')}" + (f" ({law})" if internals is not None else "")
    if summary.get("error"):
        title += f" ({summary['error'][:80]})"
    if metrics and metrics.fall_time is not None:
        title += f", fell at {metrics.fall_time:.3f} s"
    fig.suptitle(title, fontsize=14)
    rows = fig.subplots(len(names), 1, height_ratios=_weights(names, panels, plant, height))
    axes = dict(zip(names, rows, strict=True))
    for name, ax in axes.items():
        ax.set_label(name)
    xy = {p.name for p in panels if p.xy}
    time_axes = [ax for name, ax in axes.items() if name not in xy and name != LATENESS_PANEL]
    for ax in time_axes[1:]:
        ax.sharex(time_axes[0])

    te, _ = plant["alpha"]
    t_end = float(te[-1]) if len(te) else 0.0
    _draw_common(axes, plant, scenario, metrics)
    draw_friction(axes["friction"], *plant["friction_use"])
    draw_events(axes["events"], record.events, t_end)
    if realtime:
        draw_lateness(axes[LATENESS_PANEL], summary.get("realtime"), scenario.rig.overrun)
    for panel in panels:
        _draw_panel(axes[panel.name], panel, plant, internals or {})
    time_axes[-1].set_xlabel("time [s]")
    for ax in time_axes[:-1]:
        ax.tick_params(labelbottom=False)  # one time axis, under the last time panel

    for name in MIN_SPAN:
        at_least(axes[name], MIN_SPAN[name])
    windows = fault_windows(summary, t_end)
    fault_legend(time_axes[0], windows)
    for ax in time_axes:
        shade_faults(ax, windows)
        if metrics and metrics.fall_time is not None:
            ax.axvline(metrics.fall_time, color="black", linewidth=0.8)
        ax.grid(True, linewidth=0.3)
    if t_end > 0:
        time_axes[0].set_xlim(0.0, t_end)
    for ax in axes.values():
        legend_outside(ax)
    return fig, names, law


def _weights(names: Sequence[str], panels: Sequence[Panel], plant: Reduced, height: float) -> list[float]:
    """Each panel's share of the figure's height: PANEL_WEIGHT's, and for an x-y path the share that
    makes its box (equal scale, fitted to the path) as tall as the path's shape wants, within reason."""
    weights = [PANEL_WEIGHT.get(n, 1.0) for n in names]
    for panel in panels:
        if panel.xy and all(line.column in plant.samples for line in panel.lines):
            i = names.index(panel.name)
            aspect = path_aspect(*(plant.samples[line.column] for line in panel.lines))
            tall = min(max(aspect * TRAJECTORY_WIDTH, 0.6 * PANEL_HEIGHT), 2.5 * PANEL_HEIGHT)  # inches
            weights[i] = (sum(weights) - weights[i]) * tall / (height - tall)
    return weights


def _draw_common(axes: Mapping[str, Axes], plant: Reduced, scenario: Scenario, metrics: Metrics | None) -> None:
    """The panels every run has, apart from friction and events: tilt, heading, speed, torque, bus."""

    def plot(ax: Axes, name: str, scale: float = 1.0) -> np.ndarray:
        te, ye = plant[name]
        ax.plot(te, ye * scale, linewidth=0.8, label=name)
        return te

    te = plot(axes["tilt"], "alpha", DEG)
    axes["tilt"].set_ylabel("tilt [deg]")
    reference = scenario.references_at(te)
    plot(axes["heading"], "theta", DEG)
    axes["heading"].plot(te, np.degrees(reference[:, 2]), "--", linewidth=0.8, label="reference")
    axes["heading"].set_ylabel("heading [deg]")
    plot(axes["speed"], "v")
    axes["speed"].plot(te, reference[:, 1], "--", linewidth=0.8, label="reference")
    axes["speed"].set_ylabel("speed [m/s]")
    plot(axes["torque"], "tau_L")
    plot(axes["torque"], "tau_R")
    axes["torque"].set_ylabel("wheel torque [N m]")

    ax_bus = axes["bus"]
    if metrics is not None and metrics.frames:
        starts, loads = metrics.bus_load_series()
        ax_bus.step(starts, loads * 100, where="post", linewidth=0.8, label=f"per {metrics.window * 1000:g} ms")
        mean = metrics.summary()["bus"]["load_mean"]
        ax_bus.axhline(mean * 100, color="gray", linewidth=0.8, label=f"mean {mean:.1%}")
    else:
        ax_bus.text(0.5, 0.5, "no bus data", transform=ax_bus.transAxes, ha="center", va="center")
    ax_bus.axhline(LOAD_BUDGET * 100, color="red", linestyle=":", linewidth=0.8, label="budget")
    ax_bus.set_ylabel("bus load [%]\n(worst-case stuffing)")
    ax_bus.set_ylim(bottom=0.0)


def report_panels(path: Path) -> tuple[str, list[str]]:
    """(controller, panel names) as written into a report.png's text chunks."""
    from PIL import Image

    with Image.open(path) as image:
        text = image.text  # type: ignore[attr-defined]
    return text.get(CONTROLLER_KEY, ""), text.get(PANELS_KEY, "").split()


def _draw_panel(ax: Axes, panel: Panel, plant: Reduced, internals: Mapping[str, np.ndarray]) -> None:
    """One CONTROLLER_PANELS entry; a line whose data the record lacks is named in the panel instead."""
    missing = []
    series = []  # (line, time envelope, value envelope, x-y samples)
    for line in panel.lines:
        if line.source == "controller":
            if line.column not in internals or not len(internals["time"]):
                missing.append(line.column)
                continue
            x, y = envelope(internals["time"], internals[line.column])
            sample = internals[line.column]
        elif line.column in plant.envelopes:
            x, y = plant[line.column]
            sample = plant.samples[line.column]
        else:
            missing.append(line.column)
            continue
        series.append((line, x, y * line.scale, sample * line.scale))
    if panel.xy:
        if len(series) == 2:
            ax.plot(series[0][3], series[1][3], linewidth=0.8, label="axle")
            ax.plot(series[0][3][:1], series[1][3][:1], "o", markersize=4, label="start")
            fit_path(ax, series[0][3], series[1][3])
            ax.set_xlabel("x [m]")
    else:
        for line, x, y, _ in series:
            ax.plot(x, y, line.style, linewidth=0.8, label=line.label or line.column)
    if missing:
        ax.text(0.01, 0.95, f"not in the record: {', '.join(missing)}", transform=ax.transAxes, va="top", fontsize=8)
    ax.set_ylabel(panel.ylabel)
