"""`wiprig fault-matrix` (rig/fault_matrix.py): real rig runs of controllers against faults, one table."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import pytest

from controllers.laws import LAWS
from rig.cli import main
from rig.cli.fault_matrix import register
from rig.faults import FaultError, format_fault, parse_fault
from rig.faults.base import KINDS
from rig.scenario import load_scenario, scenario_to_toml
from rig.tools.fault_matrix import (
    BASELINE,
    fault_matrix,
    fault_set,
    worst_degradation,
)


def table(path: Path) -> dict[str, dict[str, str]]:
    """The Markdown table as {row label: {column: cell}}."""
    lines = [line for line in path.read_text().splitlines() if line.startswith("|")]
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    assert set(lines[1].replace("|", "")) == {"-"}
    rows = {}
    for line in lines[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert len(cells) == len(header), line
        rows[cells[0].strip("`")] = dict(zip(header[1:], cells[1:]))
    return rows


def test_a_small_matrix_tells_survived_from_fell(tmp_path: Path, plant_fmu2: Path) -> None:
    """Two controllers, two faults, 5 s: the drives' watchdogs expiring at every re-arm from 2.5 s
    on must bring the robot down (no torque can reach the wheels); a 0.1 deg tilt bias must not."""
    faults = ["watchdog:t=2.5-100", "imu_bias:alpha:value=0.002:t=2.5"]
    out = tmp_path / "m"
    matrix = fault_matrix("default", ["lqr", "pid"], faults, out, duration=5.0)
    rows = table(out / "fault-matrix.md")
    labels = [format_fault(parse_fault(f)) for f in faults]
    assert matrix.faults == labels and list(rows) == [BASELINE, *labels] and list(rows[BASELINE]) == ["lqr", "pid"]
    assert all(cell == "survived" for cell in rows[BASELINE].values())
    for name in ("lqr", "pid"):
        fell = rows["watchdog:t=2.5-100.0"][name]
        assert fell.startswith("fell at "), fell
        fall_time = float(fell.removeprefix("fell at ").split(" s")[0])
        assert 2.5 < fall_time < 5.0
        assert matrix.cells["watchdog:t=2.5-100.0", name].fell
        bias = rows["imu_bias:alpha:t=2.5:value=0.002"][name]
        assert bias.startswith("survived; "), bias
        for run in ("no-fault", "watchdog_t=2.5-100.0", "imu_bias_alpha_t=2.5_value=0.002"):
            folder = out / "runs" / f"{run}--{name}"
            assert (folder / "plant.csv").is_file() and (folder / "summary.json").is_file(), folder
            assert not (folder / "report.png").exists(), "a matrix skips the per-run plot"


@pytest.mark.parametrize("profile", ["odrive", "mit", "cia402"])
def test_the_standard_set_has_one_fault_of_each_kind_within_the_runs(profile: str) -> None:
    """Per drive profile: the frame faults on its own frames, the drive faults made for it."""
    faults = fault_set(profile=profile)
    kinds = [kind for kind, cls in KINDS.items() if cls.DRIVE_PROFILES is None or profile in cls.DRIVE_PROFILES]
    assert sorted(f.kind for f in faults) == sorted(kinds)
    assert all(0 < f.t_start < 8.0 for f in faults)


def test_worst_degradation() -> None:
    base = {"tilt_max": 0.1, "effort": 10.0, "slip_events": 0.0, "tilt_settling": 3.0}
    worst = worst_degradation({**base, "effort": 30.0, "tilt_max": 0.15}, base)
    assert (worst.figure, worst.ratio) == ("effort", 3.0) and str(worst) == "effort 30.0 (x3)"
    assert str(worst_degradation({**base, "tilt_max": 0.101}, base)) == "tilt_max 0.1010 (+1 %)"
    worst = worst_degradation({**base, "effort": 30.0, "slip_events": 2.0}, base)
    assert (worst.figure, worst.ratio, str(worst)) == ("slip_events", math.inf, "slip_events 0 -> 2")
    assert str(worst_degradation({**base, "tilt_settling": math.inf}, base)) == "tilt_settling 3 -> never"
    assert worst_degradation({**base, "effort": 5.0}, base) is None, "less is not worse"


def test_bad_input_is_named(tmp_path: Path) -> None:
    with pytest.raises(FaultError, match="starts at 9 s, not within the 8 s runs"):
        fault_matrix(faults=["drop:t=9"], out=tmp_path)
    with pytest.raises(ValueError, match=r"controllers \['nonesuch'\]: choose from"):
        fault_matrix(controllers=["nonesuch"], faults=["drop"], out=tmp_path)
    bad = tmp_path / "set.toml"
    bad.write_text('[[fault]]\nkind = "drop"\np = 0.5\n\n[[fault]]\nkind = "dorp"\n')
    with pytest.raises(FaultError, match=r"set.toml: fault 1: unknown kind 'dorp' \(did you mean drop\?\)"):
        fault_set(bad)
    bad.write_text('[[fault]]\nkind = "drop"\npp = 0.5\n')
    with pytest.raises(FaultError, match=r"fault 0: field pp: unknown field"):
        fault_set(bad)
    bad.write_text("seed = 3\n")
    with pytest.raises(FaultError, match=r"expected \[\[fault\]\] tables only, not \['seed'\]"):
        fault_set(bad)
    assert main(["fault-matrix", "--fault", "drop:pp=1", "--out", str(tmp_path / "x")]) == 2


def test_cli_registration() -> None:
    p = argparse.ArgumentParser()
    register(p.add_subparsers(dest="command"))
    args = p.parse_args(
        ["fault-matrix", "--controllers", "pid", "dao", "--fault", "estop:t=1", "--duration", "3", "--out", "x"]
    )
    assert (args.controllers, args.fault, args.duration, args.out) == (["pid", "dao"], ["estop:t=1"], 3.0, Path("x"))
    assert p.parse_args(["fault-matrix"]).controllers == list(LAWS)
    with pytest.raises(SystemExit):
        p.parse_args(["fault-matrix", "--controllers", "nonesuch"])


def test_on_dask_the_matrix_is_the_same(tmp_path: Path, plant_fmu2: Path) -> None:
    """`wiprig fault-matrix --workers 2`: the baselines and the faulted runs as Dask tasks of the
    campaign engine; the same table as in this process."""
    from rig.campaign import runner

    faults = ["watchdog:t=1.5-100", "imu_bias:alpha:value=0.002:t=1.5"]
    here = fault_matrix("default", ["lqr"], faults, tmp_path / "here", duration=3.0)
    with runner(workers=2) as run_map:
        there = fault_matrix("default", ["lqr"], faults, tmp_path / "dask", duration=3.0, run_map=run_map)
    assert (tmp_path / "dask" / "fault-matrix.md").read_text() == (tmp_path / "here" / "fault-matrix.md").read_text()
    assert there.baselines["lqr"].figures == here.baselines["lqr"].figures, "a run on Dask is the run here"
    assert list(there.cells) == list(here.cells), "cells in the matrix's order"
    assert (
        main(
            [
                "fault-matrix",
                "--controllers",
                "lqr",
                "--fault",
                "estop:t=1",
                "--duration",
                "1.5",
                "--workers",
                "0",
                "--out",
                str(tmp_path / "cli"),
                "--quiet",
            ]
        )
        == 0
    )
    assert "estop:t=1.0" in (tmp_path / "cli" / "fault-matrix.md").read_text()


@pytest.mark.parametrize("profile", ["odrive", "cia402"])
def test_the_standard_set_runs_the_kinds_of_the_scenarios_drive_profile(
    tmp_path: Path, plant_fmu2: Path, profile: str
) -> None:
    scenario = tmp_path / "s.toml"
    scenario.write_text(scenario_to_toml(load_scenario("default", [f"drives.profile={profile}"])))
    matrix = fault_matrix(scenario, controllers=["lqr"], out=tmp_path / "m", duration=3.2)
    kinds = {parse_fault(label).kind for label in matrix.faults}
    made_for = {kind: cls.DRIVE_PROFILES for kind, cls in KINDS.items()}
    assert kinds == {kind for kind, profiles in made_for.items() if profiles is None or profile in profiles}
    assert all(not score.fell for score in matrix.baselines.values())
