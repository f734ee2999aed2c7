"""One rig run from a scenario: buses, controller, record and master put together.

This is what `wiprig run` and the pytest plugin call. Whatever happens (a
fall, a controller that dies, a lost bus, a full disk, Ctrl-C, SIGTERM), the run
record is closed and readable, with the status in its summary.
"""

from __future__ import annotations

import os
import re
import socket
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from can_dbc.bus import open_bus
from controllers.config import NodeConfig, build_node
from controllers.node import ControllerNode
from rig.errors import PlantError, RecordError
from rig.loop.master import BusLost, Master
from rig.record.metrics import Metrics
from rig.record.writer import RunRecord, claim_folder, run_folder
from rig.scenario import Scenario, scenario_to_toml
from rig.signals import handled
from rig.telemetry.config import TelemetryConfig
from rig.telemetry.publisher import NullTelemetry, Telemetry

SETTLING_TIME = 2.0  # s: tilt and tracking errors in the summary are counted after this


def default_rig_id() -> str:
    """Host and process: two rigs on one machine never share a key space by accident."""
    return re.sub(r"[^A-Za-z0-9_-]+", "-", f"{socket.gethostname()}-{os.getpid()}")


class _Internals:
    """Where an in-process controller's internals go: the telemetry, and controller.csv
    in the record (set once the record exists)."""

    def __init__(self, telemetry: Telemetry | NullTelemetry) -> None:
        self.telemetry = telemetry
        self.record: RunRecord | None = None

    def controller(self, t: float, name: str, values: dict[str, float]) -> None:
        self.telemetry.controller(t, name, values)
        if self.record is not None:
            self.record.controller(t, name, values)


def controller_node(
    scenario: Scenario, bus: can.BusABC, name: str | None = None, telemetry: Any = None
) -> ControllerNode:
    """The in-process controller node for `scenario` on `bus` (its law is `name` or the scenario's)."""
    return build_node(NodeConfig.from_scenario(scenario.model_dump(), name), bus, telemetry)


@dataclass
class RunResult:
    folder: Path
    summary: dict[str, Any]
    telemetry_endpoints: tuple[str, ...] = ()

    @property
    def completed(self) -> bool:
        return self.summary["status"] == "completed"


def run_scenario(
    scenario: Scenario,
    *,
    controller: str | None = None,
    out: Path | None = None,
    progress: bool = False,
    telemetry: TelemetryConfig | None = None,
    rig_id: str | None = None,
    on_start: Any = None,
    report: bool = True,
    sample_steps: bool = False,
) -> RunResult:
    """Run `scenario`; `controller` "external" serves whatever node is on the bus.

    Telemetry (when the scenario's rig.telemetry is on) goes where `telemetry` says,
    by default an in-process Zenoh peer on loopback. `on_start(result)` is called
    once the telemetry endpoints are known, before the first step (the CLI prints them).
    `report=False` leaves out report.png (most of a short run's wall time goes into the plot).
    `sample_steps` names what ran in a real-time run's longest steps (rig.loop.step_probe)."""
    name = controller or scenario.controller.name
    folder = Path(out) if out else run_folder(scenario.name)
    claim_folder(folder)
    lockstep = scenario.rig.mode == "lockstep"
    with ExitStack() as stack:
        tel: Telemetry | NullTelemetry = NullTelemetry()
        if scenario.rig.telemetry:
            tel = stack.enter_context(
                Telemetry.open(telemetry or TelemetryConfig(), rig_id or default_rig_id(), scenario_to_toml(scenario))
            )
        endpoints = tuple(getattr(tel, "endpoints", ()))
        rig_bus = stack.enter_context(open_bus(scenario.bus, simulated_time=lockstep))
        node = None
        if name != "external":
            node_bus = stack.enter_context(open_bus(scenario.bus, simulated_time=lockstep))
            internals = _Internals(tel)
            node = controller_node(scenario, node_bus, name, telemetry=internals)
        metrics = Metrics(bitrate=scenario.bus.bitrate, settling_time=SETTLING_TIME)
        if on_start is not None:
            on_start(RunResult(folder, {}, endpoints))
        rig = Master(scenario, rig_bus, metrics, node=node, telemetry=tel, progress=progress, sample_steps=sample_steps)
        stack.callback(rig.close)
        record = RunRecord(folder, scenario, rig.columns, metrics=metrics, report=report)
        if node is not None:
            internals.record = record
        outcome: dict[str, Any] = {}
        try:
            with stop_on_signals(rig):
                rig.run(record)
        except BusLost as e:
            outcome = {"status": "bus_lost", "error": str(e)}
        except KeyboardInterrupt as e:
            outcome = {"status": "interrupted", "error": f"KeyboardInterrupt: {e}"}
        except PlantError as e:
            outcome = {"status": "error", "error": f"plant: {e}"}
        except RecordError as e:  # a write failed (a full disk): the record is cut back to whole rows
            outcome = {"status": "error", "error": f"record: {e}"}
        except BaseException as e:  # still close the record readable, then let it through
            record.close({**rig.summary(), "status": "error", "error": f"{type(e).__name__}: {e}"})
            raise
        summary = record.close({**rig.summary(), **outcome, "telemetry": tel.stats()})
    return RunResult(folder, summary, endpoints)


@contextmanager
def stop_on_signals(rig: Master) -> Iterator[None]:
    """Ctrl-C and SIGTERM end the run at the next step boundary, never inside a write (a
    KeyboardInterrupt in the middle of the BLF writer's object leaves a log no reader can parse),
    and the record is closed with status `interrupted`. A second signal interrupts at once."""

    def handler(signum: int, frame: object) -> None:
        if rig.stop_signal is not None:
            raise KeyboardInterrupt(f"signal {signum} (again)")
        rig.stop_signal = signum

    with handled(handler):
        yield
