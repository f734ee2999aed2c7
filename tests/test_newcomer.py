"""What a new user hits first: each defect found by trying the rig from the README alone.

Every error a user can cause is one line naming the field, file or value, exit 2, no
traceback; the summary says what a run's numbers mean (n/a, real time missed, safe-state
episodes, faults as text); a lockstep rig waits for a controller that is slow to start.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from rig.errors import PlantError, WiprigError
from rig.plant.fmu import Plant

pytest_plugins = ["pytester"]

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "RUST_LOG": "error"}


def _cli(*args: str, cwd: Path | None = None, module: str = "rig.cli") -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", module, *args], cwd=cwd or ROOT, env=ENV, capture_output=True, text=True, timeout=600
    )


def _one_line_error(p: subprocess.CompletedProcess, *fragments: str) -> str:
    """The process failed as a user error should: exit 2, one line on stderr naming what is wrong
    (after argparse's usage lines, for a bad option), no traceback."""
    lines = [ln for ln in p.stderr.strip().splitlines() if not ln.startswith(("usage:", " "))]
    assert p.returncode == 2, (p.returncode, p.stderr)
    assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    for f in fragments:
        assert f in lines[0], (f, lines[0])
    return lines[0]


# -- 1. set-up errors are one line, exit 2 -------------------------------------------------------


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (["--set", "plant.mu_static=0.3"], ["plant.mu_static", "plant.mu_kinetic", "must not exceed", "together"]),
        (["--set", "plant.m_body=-2"], ["plant.m_body", "must be positive"]),
        (["--set", "controller.params.gain=2"], ["controller.params", "takes no parameter 'gain'", "'q'"]),
        (["--set", "controller.params.model.m_bdy=1"], ["controller.params.model.m_bdy", "did you mean m_body"]),
        (["--controller", "nonesuch"], ["--controller", "unknown controller 'nonesuch'"]),
        (["--zenoh-connect", "foo"], ["Zenoh config refused", "foo"]),
        (["--zenoh-config", "/nonexistent.json5"], ["Zenoh config file /nonexistent.json5 not found"]),
        (["--out", "/proc/no/such/folder"], ["record folder /proc/no/such/folder cannot be made"]),
    ],
    ids=["fmu-refuses", "negative-mass", "law-param", "model-param", "law", "endpoint", "zenoh-file", "out-folder"],
)
def test_wiprig_run_setup_errors_are_one_line(args: list[str], fragments: list[str], tmp_path: Path) -> None:
    out = [] if "--out" in args else ["--out", str(tmp_path / "r")]
    _one_line_error(_cli("run", "--duration", "1", "--quiet", *out, *args), *fragments)
    assert not (tmp_path / "r").exists() or not any((tmp_path / "r").iterdir()), "nothing ran"


def test_a_record_folder_that_is_not_empty_is_refused_before_the_run(tmp_path: Path) -> None:
    (tmp_path / "mine.txt").write_text("a user's file")
    _one_line_error(_cli("run", "--duration", "1", "--out", str(tmp_path)), f"record folder {tmp_path} is not empty")
    assert [p.name for p in tmp_path.iterdir()] == ["mine.txt"], "nothing was written beside it"


def test_debug_shows_the_traceback() -> None:
    p = _cli("--debug", "run", "--duration", "1", "--set", "plant.mu_static=0.3")
    assert p.returncode != 0 and "Traceback" in p.stderr and "ScenarioError" in p.stderr


def test_a_missing_or_damaged_fmu_is_a_plant_error_naming_the_file(tmp_path: Path) -> None:
    damaged = tmp_path / "plant.fmu"
    damaged.write_bytes(b"not a zip archive")
    with pytest.raises(PlantError, match=rf"plant FMU {damaged} cannot be read"):
        Plant(damaged)
    with pytest.raises(PlantError, match="cannot be read"):
        Plant(tmp_path / "missing.fmu")
    assert issubclass(PlantError, WiprigError), "the CLI catches it as a user error"


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (["telemetry", "--record", "x.txt"], ["wiprig telemetry:", "must end in .csv or .parquet"]),
        (["telemetry", "--once", "--connect", "foo"], ["wiprig telemetry: cannot open Zenoh", "foo"]),
        (["compare", "--scenarios", "nonesuch"], ["wiprig compare: unknown scenario 'nonesuch'"]),
        (["compare", "--duration", "-1"], ["--duration", "must be above zero"]),
        (["fault-matrix", "--fault-set", "/nonexistent.toml"], ["wiprig fault-matrix: fault set /nonexistent.toml"]),
        (["fault-matrix", "--fault", "drop:pp=1"], ["wiprig fault-matrix:", "drop:pp=1"]),
        (["bench", "--repeats", "0"], ["--repeats", "above zero"]),
        (["scenario", "default", "--set", "rig.durration=3"], ["rig.durration", "unknown field"]),
    ],
    ids=[
        "telemetry-record",
        "telemetry-endpoint",
        "compare-scenario",
        "compare-duration",
        "matrix-file",
        "matrix-fault",
        "bench",
        "scenario",
    ],
)
def test_every_subcommand_reports_user_errors_in_one_line(args: list[str], fragments: list[str]) -> None:
    _one_line_error(_cli(*args), *fragments)


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (["--scenario", "nonesuch"], ["controllers: unknown scenario 'nonesuch'"]),
        (["--set", "plant.mu_static=0.3"], ["plant.mu_kinetic", "must not exceed"]),
        (["--rig-id", "a b", "--interface", "virtual"], ["rig id 'a b' cannot be a key chunk"]),
        (["--interface", "nonesuch"], ["cannot open CAN bus interface='nonesuch'"]),
    ],
    ids=["scenario", "plant", "rig-id", "bus"],
)
def test_the_controller_process_reports_user_errors_in_one_line(args: list[str], fragments: list[str]) -> None:
    _one_line_error(_cli(*args, "--duration", "1", module="controllers"), *fragments)


def test_the_plugin_fails_a_test_with_the_rigs_message(pytester: pytest.Pytester) -> None:
    pytester.makepyfile(
        test_user="""
import pytest

@pytest.mark.rig_scenario("default", "rig.duration=2", "plant.mu_static=0.3")
def test_icy(rig_run):
    rig_run()

def test_cmd_on_the_in_process_bus(rig_run):
    rig_run("default", "rig.duration=1")
"""
    )
    result = pytester.runpytest_subprocess("--rig-controller", "cmd:python -m controllers {scenario}", "-k", "cmd")
    result.assert_outcomes(failed=1)
    assert "cannot reach the rig's in-process bus (inproc)" in result.stdout.str()
    result = pytester.runpytest_subprocess("-k", "icy")
    result.assert_outcomes(failed=1)
    text = result.stdout.str()
    assert "rig run refused: default.toml: scenario field plant.mu_static, plant.mu_kinetic" in text
    assert "rig/scenario" not in text and "Traceback" not in text, "the rig's own frames are not shown"


# -- 3. a lockstep rig waits for a controller that is slow to start ------------------------------


def test_a_lockstep_rig_waits_for_a_controller_that_starts_late(tmp_path: Path) -> None:
    """The node starts 2 s of wall clock after the rig (a slow machine's imports); simulated
    time waits for it, so the robot is where it was, and the run says how long it waited."""
    from can_dbc.bus import open_bus
    from rig.loop.run import controller_node, run_scenario
    from rig.scenario import load_scenario

    s = load_scenario("default", ["rig.duration=4", "rig.telemetry=false", "bus.channel='late-node'"])
    stop = threading.Event()

    def late_node() -> None:
        time.sleep(2.0)
        with open_bus(s.bus) as bus:
            node = controller_node(s, bus)
            bus.set_filters(node.filters())
            node.stale_timeout = s.rig.lockstep_timeout  # as `python -m controllers` does in lockstep
            node.run(stop)

    thread = threading.Thread(target=late_node, daemon=True)
    thread.start()
    try:
        result = run_scenario(s, controller="external", out=tmp_path / "r", report=False)
    finally:
        stop.set()
        thread.join(10)
    assert result.completed and not result.summary["metrics"]["fell"]
    assert result.summary["faults"]["controller_lost"] is False
    heard = [json.loads(x) for x in (tmp_path / "r" / "events.jsonl").read_text().splitlines()]
    waits = [e for e in heard if e["name"] == "controller_heard"]
    assert len(waits) == 1 and waits[0]["details"]["waited_s"] >= 1.5, waits


def test_a_lockstep_scenario_tells_its_node_to_judge_staleness_by_the_rigs_timeout() -> None:
    from controllers.config import NodeConfig
    from rig.scenario import load_scenario

    lockstep = NodeConfig.from_scenario(load_scenario("default", ["rig.lockstep_timeout=2.5"]).model_dump())
    realtime = NodeConfig.from_scenario(load_scenario("default", ["rig.mode=realtime"]).model_dump())
    assert lockstep.lockstep_timeout == 2.5 and realtime.lockstep_timeout is None


# -- 5. real-time trouble is said first; safe-state episodes are counted --------------------------


def test_a_real_time_run_that_misses_its_deadlines_says_so_first(tmp_path: Path) -> None:
    """A 20 us step: no Python loop keeps that, so the run is late throughout."""
    p = _cli(
        "run",
        "--mode",
        "realtime",
        "--duration",
        "0.2",
        "--set",
        "rig.step=2e-5",
        "--set",
        "plant.rk4_step=2e-5",
        "--no-telemetry",
        "--quiet",
        "--out",
        str(tmp_path / "r"),
    )
    assert p.returncode == 0, p.stderr
    first = p.stdout.splitlines()[0]
    assert first.startswith("REAL TIME MISSED:") and "carried out" in first, p.stdout
    rt = json.loads((tmp_path / "r" / "summary.json").read_text())["realtime"]
    assert rt["overruns"] > 0.01 * rt["steps"] and p.stdout.count("REAL TIME MISSED") == 1


def test_safe_state_episodes_are_in_the_summary_and_its_text(tmp_path: Path) -> None:
    p = _cli(
        "run",
        "--duration",
        "6",
        "--fault",
        "imu_dropout:t=3-3.5",
        "--no-telemetry",
        "--quiet",
        "--out",
        str(tmp_path / "r"),
    )
    assert p.returncode == 0, p.stderr
    s = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert s["controller"]["safe_episodes"] == 1
    assert all(d["counters"]["disarms"] >= 1 and d["counters"]["arms"] >= 2 for d in s["drives"].values())
    assert "controller went to its safe state 1 times (stale input)" in p.stdout
    assert "drives disarmed/re-armed:" in p.stdout


# -- 6. misleading figures -----------------------------------------------------------------------


def test_figures_counted_after_the_settling_time_are_na_in_a_short_run(tmp_path: Path) -> None:
    p = _cli("run", "--duration", "1.5", "--no-telemetry", "--quiet", "--out", str(tmp_path / "r"))
    assert p.returncode == 0 and "tilt and tracking errors n/a (counted after 2 s" in p.stdout, p.stdout
    assert "0.0000 rad" not in p.stdout


def test_faults_are_printed_as_text_not_a_dict_and_a_late_one_warns(tmp_path: Path) -> None:
    p = _cli(
        "run",
        "--duration",
        "4",
        "--fault",
        "bus_off:t=1+0.3",
        "--fault",
        "estop:t=9",
        "--no-telemetry",
        "--quiet",
        "--out",
        str(tmp_path / "r"),
    )
    assert p.returncode == 0, p.stderr
    assert "fault bus_off:t=1.0+0.3:" in p.stdout and "{" not in p.stdout, p.stdout
    assert "warning: fault estop:t=9.0 starts at 9 s, after the run's end at 4 s: it never acts" in p.stderr


def test_the_fault_docs_say_how_faults_are_given_today() -> None:
    text = (ROOT / "docs" / "faults.md").read_text()
    assert "once the CLI passes it on" not in text
    assert "wiprig run --fault" in text and "faults=[...]" in text
