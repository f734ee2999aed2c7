"""A controller node in its own process: `python -m controllers --controller lqr --interface socketcan --channel vcan0`.

The node reads the scenario for what a robot's software would know (its own
parameters, the references, the IMU rate) and then talks only CAN. It runs
until SIGINT/SIGTERM or `--duration` wall-clock seconds.

It never imports the rig: a resolved scenario file (a run record's `scenario.toml`, or the
one the pytest plugin writes for each run) it reads itself; a scenario name, or a file with
`--set` overrides, is resolved by the rig's own command (`wiprig scenario NAME --json`, run as
a child process, which costs a second start-up of the rig's imports).
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import threading
import tomllib
from pathlib import Path
from typing import Any

from can_dbc.mf4 import import_can_without_mf4

import_can_without_mf4()  # before the imports below import python-can: a second less of start-up (can_dbc/mf4.py)

from can_dbc.bus import open_bus  # noqa: E402
from can_dbc.errors import WiprigError  # noqa: E402
from controllers.config import RESOLVED_HEADER, NodeConfig, build_node  # noqa: E402
from controllers.laws import law_argument  # noqa: E402

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"  # the rig's default Zenoh endpoint


class _BusSettings:
    def __init__(self, interface: str, channel: str, bitrate: int) -> None:
        self.interface, self.channel, self.bitrate = interface, channel, bitrate


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m controllers", description=__doc__.splitlines()[0])
    p.add_argument(
        "--controller",
        type=law_argument,
        metavar="LAW",
        help="control law: a name, module:Class or file.py:Class (default: the scenario's)",
    )
    p.add_argument("--scenario", default="default", help="scenario name or TOML file (default: default)")
    p.add_argument("--interface", default=None, help="python-can interface (default: the scenario's)")
    p.add_argument("--channel", default=None, help="bus channel (default: the scenario's)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario field")
    p.add_argument("--duration", type=float, default=None, help="stop after this many wall-clock seconds")
    p.add_argument(
        "--stale-timeout",
        type=float,
        default=None,
        metavar="S",
        help="safe state after S wall-clock s without an IMU sample (default: 3 sample periods "
        "in real time; the rig's lockstep_timeout when the scenario is lockstep)",
    )
    p.add_argument("--rig-id", default=None, help="publish internals on wiprig/<rig-id>/controller/<name> over Zenoh")
    p.add_argument(
        "--zenoh-connect", action="append", metavar="ENDPOINT", help="the rig's (or a router's) Zenoh endpoint"
    )
    args = p.parse_args(argv)
    telemetry = None
    try:
        doc = resolved_scenario(args.scenario, args.set)
        config = NodeConfig.from_scenario(doc, args.controller)
        bus_table = doc["bus"]
        settings = _BusSettings(
            args.interface or bus_table["interface"], args.channel or bus_table["channel"], bus_table["bitrate"]
        )
        if args.rig_id:  # a peer that listens nowhere: it joins the rig's session or a router
            from controllers.telemetry import NodeTelemetry

            telemetry = NodeTelemetry(args.rig_id, args.zenoh_connect or [DEFAULT_CONNECT])
        bus = open_bus(settings)  # last: nothing after it can fail and leave it open
    except WiprigError as e:
        if telemetry is not None:
            telemetry.close()
        print(f"controllers: {e}", file=sys.stderr)
        return e.exit_code
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    if args.duration is not None:
        threading.Timer(args.duration, stop.set).start()
    try:
        with bus:
            node = build_node(config, bus, telemetry)
            bus.set_filters(node.filters())
            if args.stale_timeout is not None:
                node.stale_timeout = args.stale_timeout
            elif config.lockstep_timeout is not None:  # lockstep: late is the rig computing, not stale
                node.stale_timeout = config.lockstep_timeout
            print(f"controller {node.law.name} on {settings.interface}:{settings.channel}", flush=True)
            node.run(stop)
    finally:
        if telemetry is not None:
            telemetry.close()
    return 0


def resolved_scenario(scenario: str, overrides: list[str]) -> dict[str, Any]:
    """The scenario document with every value explicit: from the rig's `wiprig scenario` where
    the rig is installed, else read from `scenario` as a resolved file."""
    path = Path(scenario)
    if not overrides and path.is_file() and (text := _read(path)).startswith(RESOLVED_HEADER):
        return _parse(path, text)
    cmd = [
        sys.executable,
        "-m",
        "rig.cli",
        "scenario",
        scenario,
        "--json",
        *(a for o in overrides for a in ("--set", o)),
    ]
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, check=False)
    except OSError as e:
        raise WiprigError(f"cannot run the rig to resolve scenario {scenario!r}: {e}") from e
    if out.returncode == 0:
        return json.loads(out.stdout)
    if "No module named rig" not in out.stderr:
        last = out.stderr.strip().splitlines()[-1] if out.stderr.strip() else f"scenario {scenario!r}: refused"
        raise WiprigError(last.removeprefix("wiprig scenario: "))
    if overrides or not path.is_file():
        raise WiprigError(f"scenario {scenario!r}: no rig installed here to resolve it; give a resolved scenario file")
    return _parse(path, _read(path))


def _read(path: Path) -> str:
    try:
        return path.read_text()
    except OSError as e:
        raise WiprigError(f"scenario file {path}: {e}") from None


def _parse(path: Path, text: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise WiprigError(f"scenario file {path}: {e}") from None


if __name__ == "__main__":
    sys.exit(main())
