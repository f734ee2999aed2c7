"""pytest plugin: rig runs as ordinary pytest tests.

    @pytest.mark.rig_scenario("default", "rig.duration=10")
    def test_balances(rig_run):
        run = rig_run()
        run.signal("alpha").after(2.0).stays_within(0.05)

The same test file runs on the in-process bus, on vcan0 or on a real adapter with
hardware on it: `--rig-interface socketcan --rig-channel vcan0`,
`--rig-controller external` (the device under test is already on the bus) or
`--rig-controller "cmd:python -m controllers --interface socketcan --channel vcan0 {scenario}"`
(a process started for each run; `{scenario}` becomes `--scenario FILE`, the run's resolved
scenario with the test's overrides, which a controller reads as `python -m controllers` does).
Each run's record path and summary figures
are attached to the test report (JUnit XML properties); the records of failed
tests are kept under `--rig-records` (default `rig-records/`), each with its report.png
(drawn only for those: it is most of a short run's wall time).
"""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import pytest

from can_dbc.bus import in_process
from rig.errors import WiprigError
from rig.loop.run import run_scenario
from rig.scenario import load_scenario, scenario_to_toml, with_faults
from rig.testing.assertions import Run
from rig.testing.campaign import rig_campaign  # noqa: F401 - the plugin's second fixture: campaigns as tests

COMMAND_READY = 300.0  # s a controller process may take to say it is on the bus (imports in a slow guest)


def pytest_addoption(parser: pytest.Parser) -> None:
    g = parser.getgroup("wiprig", "wiprig rig runs")
    g.addoption("--rig-interface", default=None, help="python-can interface for rig runs (default: the scenario's)")
    g.addoption("--rig-channel", default=None, help="bus channel for rig runs (e.g. vcan0)")
    g.addoption("--rig-mode", default=None, choices=["lockstep", "realtime"], help="rig mode for rig runs")
    g.addoption(
        "--rig-controller",
        default=None,
        help="controller: a name (in-process), 'external', or 'cmd:COMMAND' started for each run",
    )
    g.addoption("--rig-records", default="rig-records", help="where the records of failed tests are kept")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "rig_scenario(name, *overrides, faults=[...]): the scenario that rig_run runs")


@pytest.fixture
def rig_run(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Callable[..., Run]]:
    """rig_run(scenario=None, *overrides, faults=()) -> Run: runs the scenario (default: the
    test's rig_scenario marker, with its overrides and its `faults=[...]` in `--fault` syntax)
    with the command line's bus, mode and controller. A scenario, fault or set-up the rig
    refuses fails the test with the rig's one-line message."""
    opt = request.config.getoption
    marker = request.node.get_closest_marker("rig_scenario")
    runs: list[Path] = []
    keep = Path(opt("--rig-records")).resolve() / re.sub(r"[^\w.-]+", "_", request.node.nodeid)

    def run(scenario: str | Path | None = None, *overrides: str, faults: Sequence[str] = ()) -> Run:
        name = scenario or (marker.args[0] if marker else "default")
        from_marker = marker is not None and scenario is None
        given = [*(marker.args[1:] if from_marker else ()), *overrides]
        fault_texts = [*(marker.kwargs.get("faults", ()) if from_marker else ()), *faults]
        cli = [f"bus.interface={opt('--rig-interface')!r}"] if opt("--rig-interface") else []
        cli += [f"bus.channel={opt('--rig-channel')!r}"] if opt("--rig-channel") else []
        cli += [f"rig.mode={opt('--rig-mode')!r}"] if opt("--rig-mode") else []
        controller = opt("--rig-controller")
        if controller and not controller.startswith("cmd:"):  # a law or "external": checked with the scenario
            cli.append(f"controller.name={controller!r}")
        folder = tmp_path / f"run{len(runs)}"
        proc = None
        try:
            s = with_faults(load_scenario(name, [*given, *cli]), fault_texts)
            if controller and controller.startswith("cmd:"):
                if in_process(s.bus.interface):
                    raise WiprigError(
                        f"--rig-controller {controller!r} starts a process, which cannot reach the rig's "
                        f"in-process bus ({s.bus.interface}): give --rig-interface socketcan --rig-channel vcan0 "
                        "(or another bus both processes share)"
                    )
                resolved = tmp_path / f"run{len(runs)}-scenario.toml"  # the node reads it without the rig
                resolved.write_text(scenario_to_toml(s))
                args = ["--scenario", str(resolved)]
                proc = start_controller(shlex.split(controller[4:].replace("{scenario}", shlex.join(args))))
            # report.png only for the records a failure keeps (below): most of a short run's wall time
            result = run_scenario(s, controller="external" if proc else None, out=folder, report=False)
        except WiprigError as e:
            pytest.fail(f"rig run refused: {e}", pytrace=False)
        finally:
            if proc is not None:
                proc.terminate()
                proc.wait(timeout=10)
        runs.append(result.folder)
        _attach(request, len(runs) - 1, result.folder, result.summary)
        return Run(result.folder, shown_as=keep / f"run{len(runs) - 1}")  # where a failure keeps it

    yield run
    report = getattr(request.node, "rig_report_call", None)
    if report is not None and report.failed:
        for i, folder in enumerate(runs):
            shutil.copytree(folder, keep / f"run{i}", dirs_exist_ok=True)
            _draw_report(keep / f"run{i}")
        request.node.user_properties.append(("rig_records_kept", str(keep)))


@pytest.hookimpl(wrapper=True, tryfirst=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo) -> Iterator[None]:
    report = yield
    if report.when == "call":
        item.rig_report_call = report  # type: ignore[attr-defined]
    return report


def start_controller(command: list[str]) -> subprocess.Popen:
    """Start a controller process and wait until it says it is on the bus (`python -m controllers`
    prints "controller <name> on <interface>:<channel>"), so the run does not start without it."""
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, text=True)
    deadline = time.monotonic() + COMMAND_READY
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if line.startswith("controller "):
            return proc
        if not line and proc.poll() is not None:
            raise WiprigError(
                f"controller command {shlex.join(command)} exited with {proc.returncode} before it was ready"
            )
    proc.kill()
    raise WiprigError(f"controller command {shlex.join(command)} was not ready within {COMMAND_READY:g} s")


def _draw_report(folder: Path) -> None:
    """report.png into a kept record, from the record alone; a record too broken to draw keeps
    what it has (the test's own failure is the message that matters)."""
    from rig.record.report import write_report  # matplotlib: only when a failure keeps a record

    try:
        write_report(folder, load_scenario(folder / "scenario.toml"), None)
    except (WiprigError, OSError, ValueError) as e:
        (folder / "report_error.txt").write_text(f"{type(e).__name__}: {e}\n")


def _attach(request: pytest.FixtureRequest, i: int, folder: Path, summary: dict) -> None:
    """The run's record and headline figures as JUnit properties; a figure the summary does not
    have (null: the tilt of a run no longer than the settling time) is attached as None."""
    m = summary.get("metrics") or {}
    props = {
        "record": str(folder),
        "status": summary["status"],
        "fell": m.get("fell"),
        "tilt_max": (m.get("tilt") or {}).get("max"),
        "bus_load_worst": (m.get("bus") or {}).get("load_worst"),
        "real_time_factor": summary.get("real_time_factor"),
    }
    for key, value in props.items():
        request.node.user_properties.append((f"rig_run{i}_{key}", value))
