"""`wiprig compare` (rig/compare.py): rig runs over CAN scored into one table and one figure."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pytest

from rig.cli.compare import register
from rig.scenario import SCENARIOS, load_scenario
from rig.tools.compare import FIGURES, compare, settling_time, with_controller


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
    row = next(line for line in (tmp_path / "cmp" / "compare.md").read_text().splitlines() if line.startswith("| bad-dao"))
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
    args = p.parse_args(["compare", "--scenarios", "default", "--controllers", "pid", "lqr", "--duration", "3", "--out", "x"])
    assert (args.scenarios, args.controllers, args.duration, args.out) == (["default"], ["pid", "lqr"], 3.0, Path("x"))
    with pytest.raises(SystemExit):
        p.parse_args(["compare", "--controllers", "nonesuch"])
