"""`wiprig compare` (rig/compare.py): rig runs over CAN scored into one table and one figure."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from matplotlib.axes import Axes

from can_dbc import DBC_DIR
from rig.cli.compare import register
from rig.faults import parse_fault
from rig.scenario import SCENARIOS, load_scenario
from rig.tools.compare import (
    FIGURES,
    Score,
    compare,
    draw_scores,
    markdown_table,
    outcome,
    run_and_score,
    settling_time,
    with_controller,
)
from rig.tools.fault_matrix import cell, worst_degradation


def test_a_quick_compare_writes_a_row_per_run_and_the_figure(tmp_path: Path) -> None:
    """Two controllers on the Dao scenario for 2 s: LQR on its 20 N m-sized gains and Dao's law."""
    out = tmp_path / "cmp"
    scores = compare(["dao-2019"], ["lqr", "dao"], out, duration=2.0)
    assert [(s.scenario, s.controller) for s in scores] == [("dao-2019", "lqr"), ("dao-2019", "dao")]
    lines = (out / "compare.md").read_text().splitlines()
    header = [c.strip() for c in next(line for line in lines if line.startswith("| scenario")).strip("|").split("|")]
    assert header == ["scenario", "controller", "outcome", *(h for _, h, _ in FIGURES)]
    rows = [line for line in lines if line.startswith("| dao-2019")]
    assert len(rows) == 2 and all(len(r.strip("|").split("|")) == len(header) for r in rows)
    assert (out / "compare.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for s in scores:
        assert (out / "runs" / f"dao-2019--{s.controller}" / "plant.csv").is_file()
        assert s.status == "completed" and s.figures["tilt_max"] >= 0.8 - 1e-3  # the paper's 0.8 rad start
    dao = scores[1].figures
    assert dao["torque_peak"] > 500.0, "the Dao law's first torques, as in the scenario's comments"


def test_a_law_that_cannot_start_is_a_row_not_a_crash(tmp_path: Path) -> None:
    """A Dao heading bound gamma = 1 has no H-infinity solution: the law raises at construction."""
    bad = tmp_path / "bad.toml"
    source = (SCENARIOS / "dao-2019.toml").read_text().replace("gamma = 1.5,", "gamma = 1.0,")
    bad.write_text(source.replace('name = "dao-2019"', 'name = "bad-dao"'))
    (score,) = compare([str(bad)], ["dao"], tmp_path / "cmp", duration=0.1)
    assert score.status == "error" and "gamma" in (score.error or "")
    row = next(
        line for line in (tmp_path / "cmp" / "compare.md").read_text().splitlines() if line.startswith("| bad-dao")
    )
    assert "error" in row and (tmp_path / "cmp" / "runs" / "bad-dao--dao" / "error.txt").is_file()


def test_another_law_gets_its_own_tuning_not_the_scenarios() -> None:
    lz = load_scenario("li-zhang-2010")
    assert with_controller(lz, "li-zhang").controller.params == lz.controller.params
    assert with_controller(lz, "dao").controller.params == {}
    assert with_controller(load_scenario("default"), "li-zhang").controller.params["Kp"] == [200.0, 30.0]
    assert with_controller(lz, "lqr", duration=1.5).rig.duration == 1.5


def test_settling_time() -> None:
    t = np.arange(6.0)
    assert settling_time(t, np.array([0.5, 0.1, 0.01, 0.03, 0.0, 0.0]), 0.02) == 4.0
    assert settling_time(t, np.zeros(6), 0.02) == 0.0
    assert math.isinf(settling_time(t, np.array([0, 0, 0, 0, 0, 0.05]), 0.02))


def test_cli_registration() -> None:
    p = argparse.ArgumentParser()
    register(p.add_subparsers(dest="command"))
    args = p.parse_args(
        ["compare", "--scenarios", "default", "--controllers", "pid", "lqr", "--duration", "3", "--out", "x"]
    )
    assert (args.scenarios, args.controllers, args.duration, args.out) == (["default"], ["pid", "lqr"], 3.0, Path("x"))
    with pytest.raises(SystemExit):
        p.parse_args(["compare", "--controllers", "nonesuch"])


# -- a controller that never armed the drives, and figures that are zero or not measured --------------


@pytest.fixture(scope="module")
def armed_and_not(tmp_path_factory: pytest.TempPathFactory, plant_fmu2: Path) -> tuple[Score, Score]:
    """The default scenario (standing, then driving off at 2 s): LQR for 3 s as it is, and PID for
    2 s with every Set_Axis_State frame dropped: its drives never reach closed loop, so no torque
    reaches the wheels and the robot, upright with no push, stays up untouched."""
    out = tmp_path_factory.mktemp("armed")
    base = load_scenario("default")
    armed = run_and_score(base, "lqr", out / "armed", duration=3.0)
    unarmed = run_and_score(base, "pid", out / "unarmed", duration=2.0, faults=[parse_fault("drop:Set_Axis_State")])
    return armed, unarmed


def heartbeat_states(folder: Path) -> set[int]:
    """Every Axis_State the drives' heartbeats carried, decoded with cantools from the bus log."""
    db = cantools.database.load_file(DBC_DIR / "odrive_cansimple.dbc")
    heartbeats = {m.frame_id: m for m in db.messages if m.name.endswith("_Heartbeat")}
    return {
        heartbeats[msg.arbitration_id].decode(msg.data, decode_choices=False)["Axis_State"]
        for msg in can.BLFReader(str(folder / "bus.blf"))
        if msg.arbitration_id in heartbeats
    }


def test_a_controller_that_never_armed_the_drives_never_stayed_up(armed_and_not: tuple[Score, Score]) -> None:
    armed, unarmed = armed_and_not
    assert 8 in heartbeat_states(armed.folder) and 8 not in heartbeat_states(unarmed.folder)  # 8: CLOSED_LOOP_CONTROL
    assert (armed.never_armed, outcome(armed)) == ([], "stayed up")
    assert unarmed.status == "completed" and not unarmed.fell, "the robot did stay up: untouched"
    assert unarmed.figures["effort"] == 0.0, "no torque ever reached a wheel"
    assert (unarmed.never_armed, outcome(unarmed)) == (["left", "right"], "never armed the drives")
    rows = [line for line in markdown_table([armed, unarmed]).splitlines() if line.startswith("| default")]
    assert [row.split("|")[3].strip() for row in rows] == ["stayed up", "never armed the drives"]
    velocity = [row.split("|")[8].strip() for row in rows]
    assert velocity == [f"{armed.figures['velocity_rms']:.4f}", "-"], "RMS velocity error: not measured in 2 s"


def test_the_fault_matrix_reads_a_short_runs_unmeasured_figures(armed_and_not: tuple[Score, Score]) -> None:
    """A fault-matrix cell of the 2 s run against the 3 s one: the tracking errors the 2 s run has
    none of (None) are left out of the comparison, and its outcome is the never-armed one."""
    armed, unarmed = armed_and_not
    assert worst_degradation(unarmed.figures, armed.figures) is None, "no torque: nothing measured grew"
    assert cell(unarmed, armed) == "never armed the drives; no figure worse"
    worst = worst_degradation(armed.figures, unarmed.figures)
    assert worst is not None and worst.figure in {k for k, v in unarmed.figures.items() if v is not None}


def _panel(fig, key: str) -> Axes:
    return next(ax for ax in fig.axes if ax.get_label() == key)


def _marks(ax: Axes) -> dict[float, str]:
    """The marks on a panel's bottom edge: x -> "0", "n/a" (texts) or "x" (markers)."""
    marks = {round(t.get_position()[0], 6): t.get_text() for t in ax.texts}
    marks |= {round(float(line.get_xdata()[0]), 6): "x" for line in ax.lines if line.get_marker() == "x"}
    return marks


def test_zeros_are_marked_on_the_axis_not_drawn_as_tiny_bars(armed_and_not: tuple[Score, Score]) -> None:
    """compare.png on a log scale: a zero (the never-armed run's effort and torque, the heading
    error of a run that never turns) is a "0" on the panel's edge, not a 1e-6 bar; a tracking
    error of the 2 s run, which ends as they start counting, is "n/a"."""
    armed, unarmed = armed_and_not
    fig = draw_scores([armed, unarmed])
    x_armed, x_unarmed = -0.2, 0.2  # the two controllers' places around the one scenario
    assert unarmed.figures["velocity_rms"] is None and armed.figures["velocity_rms"] > 0
    assert abs(armed.figures["heading_rms"]) < 1e-12, "the default scenario does not turn before 20 s"
    expected = {
        "effort": {x_unarmed: "0"},
        "torque_peak": {x_unarmed: "0"},
        "velocity_rms": {x_unarmed: "n/a"},
        "heading_rms": {x_armed: "0", x_unarmed: "n/a"},
    }
    for key, marks in expected.items():
        ax = _panel(fig, key)
        bars = {round(b.get_x() + b.get_width() / 2, 6): b.get_height() for b in ax.patches}
        assert _marks(ax) == marks, key
        if x_armed in marks:
            assert not bars, "a zero has no bar"
        else:
            assert ax.get_yscale() == "log"
            assert bars == {x_armed: pytest.approx(armed.figures[key])}, "one bar, the armed run's: none for 0 or n/a"
            assert 0 < ax.get_ylim()[0] < armed.figures[key], "the axis starts under the bar, not at a made-up 1e-6"


def test_on_dask_the_rows_are_the_campaign_engines_tasks_and_the_table_is_the_same(tmp_path: Path) -> None:
    """`wiprig compare --workers N` (or --scheduler) runs each row as a Dask task through the
    campaign engine's runner; the table is the in-process one, cell for cell."""
    from distributed import get_task_stream

    from rig.campaign import runner

    compare(["dao-2019"], ["lqr", "dao"], tmp_path / "here", duration=1.0)
    with runner(workers=2) as run_map, get_task_stream() as stream:
        scores = compare(["dao-2019"], ["lqr", "dao"], tmp_path / "dask", duration=1.0, run_map=run_map)
    assert [s.controller for s in scores] == ["lqr", "dao"], "in the table's order, whatever order they finished in"
    assert sorted(str(task["key"]).split("-")[0] for task in stream.data) == ["run_job", "run_job"]
    assert (tmp_path / "dask" / "compare.md").read_text() == (tmp_path / "here" / "compare.md").read_text()
    p = argparse.ArgumentParser()
    register(p.add_subparsers(dest="command"))
    assert (p.parse_args(["compare"]).workers, p.parse_args(["compare"]).scheduler) == (None, None), "this process"
    assert p.parse_args(["compare", "--workers", "2"]).workers == 2
    with pytest.raises(SystemExit):
        p.parse_args(["compare", "--workers", "2", "--scheduler", "tcp://127.0.0.1:8786"])
