"""report.png (rig/record/report.py, rig/record/panels.py) read the way a reader reads it, through
the matplotlib objects of real runs' reports: which panels there are, what each axis spans,
where the faults and events are drawn, and that no legend sits on a curve."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from rig.loop.run import run_scenario
from rig.record.panels import EVENT_ROWS, FRICTION_LIMIT, HEADROOM, MIN_PATH_SPAN, MIN_SPAN
from rig.record.reader import RunReader
from rig.record.report import COMMON_PANELS, CONTROLLER_PANELS, LATENESS_PANEL, draw_report, report_panels
from rig.scenario import load_scenario, with_faults

pytestmark = pytest.mark.xdist_group("report-runs")  # one worker: its module fixtures (runs) are made once

# Three windows and an instant (a forced watchdog trip on both drives), in a 5 s run that drives
# off at 2 s and, every fault acting on both wheels alike, never turns.
FAULTS = ["bus_off:t=2.5+0.3", "ice:t=3-4:mu_static=0.1:mu_kinetic=0.08", "imu_dropout:t=4.2-4.4", "watchdog:t=4.7"]


def run(folder: Path, name: str, *overrides: str, faults: tuple[str, ...] = ()) -> tuple[Path, Figure, list[str]]:
    scenario = with_faults(load_scenario(name, ["rig.telemetry=false", *overrides]), faults)
    result = run_scenario(scenario, out=folder)
    assert result.completed, result.summary
    assert "report_error" not in result.summary
    fig, names, _ = draw_report(folder, scenario, None)
    fig.canvas.draw()  # lay it out, as savefig does, so that extents are the picture's
    return folder, fig, names


@pytest.fixture(scope="module")
def faulted(tmp_path_factory: pytest.TempPathFactory, plant_fmu2: Path) -> tuple[Path, Figure, list[str]]:
    return run(tmp_path_factory.mktemp("report") / "faulted", "default", "rig.duration=5", faults=tuple(FAULTS))


@pytest.fixture(scope="module")
def turning(tmp_path_factory: pytest.TempPathFactory, plant_fmu2: Path) -> tuple[Path, Figure, list[str]]:
    """Li & Zhang's scenario: the paper's law, a turn from the start, some friction used."""
    return run(tmp_path_factory.mktemp("report") / "turning", "li-zhang-2010", "rig.duration=2")


@pytest.fixture(scope="module")
def realtime(tmp_path_factory: pytest.TempPathFactory, plant_fmu2: Path) -> tuple[Path, Figure, list[str]]:
    return run(tmp_path_factory.mktemp("report") / "realtime", "default", "rig.duration=1", "rig.mode='realtime'")


def panel(fig: Figure, name: str) -> Axes:
    (ax,) = [ax for ax in fig.axes if ax.get_label() == name]
    return ax


def time_panels(fig: Figure, names: list[str]) -> list[Axes]:
    return [panel(fig, n) for n in names if n not in ("trajectory", LATENESS_PANEL)]


def injected(folder: Path) -> list[dict]:
    return json.loads((folder / "summary.json").read_text())["faults"]["injected"]


def test_the_panels_are_named_in_the_png_and_on_the_axes(faulted, realtime) -> None:
    folder, fig, names = faulted
    assert names == [*COMMON_PANELS, *(p.name for p in CONTROLLER_PANELS["lqr"])]
    assert report_panels(folder / "report.png") == ("lqr", names)
    assert [ax.get_label() for ax in fig.axes if ax.get_label() in names] == names
    folder, _, names = realtime
    assert names[-1] == LATENESS_PANEL and report_panels(folder / "report.png") == ("lqr", names)


def test_every_time_panel_shades_every_fault_window_and_names_it_once(faulted) -> None:
    folder, fig, names = faulted
    faults = injected(folder)
    assert [f["fault"].split(":")[0] for f in faults] == ["bus_off", "ice", "imu_dropout", "watchdog"]
    for ax in time_panels(fig, names):
        for f in faults:
            (shade,) = [a for a in [*ax.patches, *ax.lines] if a.get_gid() == f"fault {f['fault']}"]
            if f["t_end"] is None or f["t_end"] == f["t_start"]:  # the instant: a line at its time
                assert list(shade.get_xdata()) == [f["t_start"]] * 2, ax.get_label()
            else:
                assert (shade.get_x(), shade.get_x() + shade.get_width()) == pytest.approx((f["t_start"], f["t_end"]))
    legends = [leg for ax in fig.axes for leg in ax.findobj(lambda a: a.get_gid() == "faults")]
    assert len(legends) == 1, "named once, for the whole figure"
    assert [t.get_text() for t in legends[0].get_texts()] == [f"fault {f['fault']}" for f in faults]
    assert all(
        not ax.get_legend() or not any("fault" in t.get_text() for t in ax.get_legend().get_texts()) for ax in fig.axes
    ), "no panel names them again"


def test_a_heading_that_never_turns_is_drawn_flat_not_as_round_off(faulted) -> None:
    _, fig, _ = faulted
    ax = panel(fig, "heading")
    theta = next(line for line in ax.lines if line.get_label() == "theta").get_ydata()
    assert np.ptp(theta) < 1e-9, "the default scenario does not turn in its first 20 s, nor do faults on both wheels"
    lo, hi = ax.get_ylim()
    assert hi - lo >= MIN_SPAN["heading"] and lo < theta.min() <= theta.max() < hi


def test_the_friction_panel_reads_both_the_friction_used_and_its_limit(turning) -> None:
    folder, fig, _ = turning
    peak = float(RunReader(folder).plant.read(["friction_use"])["friction_use"].max())
    assert 0.01 < peak < 0.5, "a turn uses some friction, far from the limit"
    ax = panel(fig, "friction")
    drawn = next(line for line in ax.lines if line.get_label() == "friction_use").get_ydata()
    assert drawn.max() == pytest.approx(peak), "the envelope keeps the peak"
    lo, top = ax.get_ylim()
    assert lo == 0.0 and peak < top <= HEADROOM * peak + 1e-12, "scaled to the friction used"
    assert not [line for line in ax.lines if list(line.get_ydata()) == [FRICTION_LIMIT] * 2], "the limit is off scale"
    (gauge,) = [child for child in ax.child_axes if child.get_gid() == "friction gauge"]
    (bar,) = gauge.patches
    assert bar.get_height() == pytest.approx(peak)
    assert [list(line.get_ydata()) for line in gauge.lines] == [[FRICTION_LIMIT] * 2]
    assert gauge.get_ylim()[1] > FRICTION_LIMIT, "the gauge shows the limit"


def test_the_events_strip_shows_the_records_events_on_their_rows(faulted) -> None:
    folder, fig, _ = faulted
    events = [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines()]
    ax = panel(fig, "events")
    labels = [t.get_text() for t in ax.get_yticklabels()][::-1]  # top to bottom, as EVENT_ROWS
    for row, label in zip(EVENT_ROWS, labels, strict=True):
        marks = [a for a in ax.get_children() if a.get_gid() == f"events {row.label}"]
        starts = sorted(e["time"] for e in events if e["name"] in row.names)
        if row.until is None:
            drawn = sorted(x for line in marks for x in line.get_xdata())
            assert drawn == starts, row.label
        else:
            bars = [(path.get_extents().x0, path.get_extents().x1) for bars in marks for path in bars.get_paths()]
            ends = sorted(e["time"] for e in events if e["name"] == row.until)
            assert [b[0] for b in bars] == pytest.approx(starts), row.label
            assert [b[1] for b in bars] == pytest.approx(ends[: len(bars)]), row.label
        assert label == f"{row.label} ({len(starts)})"
    # what the faults did, as the strip shows it: the 300 ms bus-off starves both drives of commands
    # for longer than their 0.1 s watchdog (from the last command, at most a 5 ms control period
    # before 2.5 s), and the forced trip at 4.7 s trips both again (at their last update before it)
    watchdog = sorted(e["time"] for e in events if e["name"] == "watchdog")
    assert len(watchdog) == 4
    assert all(2.5 + 0.1 - 0.006 <= t <= 2.8 for t in watchdog[:2])
    assert all(4.7 - 0.002 <= t <= 4.7 for t in watchdog[2:])
    windows = [(f["t_start"], f["t_end"]) for f in injected(folder) if f["kind"] in ("bus_off", "imu_dropout")]
    stale = [e["time"] for e in events if e["name"] == "stale_input"]
    assert stale and all(any(a <= t <= b for a, b in windows) for t in stale), "input goes stale only in the faults"


def test_no_legend_covers_a_curve(faulted, turning, realtime) -> None:
    for _, fig, _ in (faulted, turning, realtime):
        for ax in fig.axes:
            box = ax.get_window_extent()
            for legend in ax.findobj(lambda a: a.__class__.__name__ == "Legend"):
                seen = legend.get_window_extent()
                outside = seen.x0 >= box.x1 or seen.y0 >= box.y1 or seen.x1 <= box.x0 or seen.y1 <= box.y0
                assert outside, f"{ax.get_label()}: legend {[t.get_text() for t in legend.get_texts()]} on the panel"


def test_the_path_is_drawn_to_scale_and_fills_its_panel(faulted) -> None:
    """The default run goes straight: its panel is wide and low, the path end to end across it."""
    _, fig, _ = faulted
    ax = panel(fig, "trajectory")
    x, y = (np.asarray(d) for d in next(line for line in ax.lines if line.get_label() == "axle").get_data())
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    assert x0 < x.min() and x.max() < x1 and y0 < y.min() and y.max() < y1
    assert np.ptp(x) / (x1 - x0) > 0.8, "the path spans the panel, with a margin"
    assert y1 - y0 == pytest.approx(MIN_PATH_SPAN), "a straight path gets the least span across it"
    box = ax.get_window_extent()
    assert box.height / box.width == pytest.approx((y1 - y0) / (x1 - x0), rel=0.02), "one metre is as long both ways"


def test_a_real_time_report_shows_the_summarys_lateness_against_the_step(realtime) -> None:
    folder, fig, _ = realtime
    late = json.loads((folder / "summary.json").read_text())["realtime"]
    ax = panel(fig, LATENESS_PANEL)
    widths = [bar.get_width() for bar in ax.patches]
    assert widths == pytest.approx([max(late[k], 0.1) for k in ("p50_us", "p99_us", "max_us")])
    assert [list(line.get_xdata()) for line in ax.lines] == [[late["step_us"]] * 2], "the deadline"
    assert f"{late['overruns']} of {late['steps']} steps overran" in ax.get_title(loc="left")
