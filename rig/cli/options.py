"""Arguments that several subcommands share, and the one way each is turned into settings.

A scenario is named the same way everywhere (a name or a TOML file, `--set
section.key=value`, `--fault SPEC`), so `wiprig run`, `compare`,
`fault-matrix` and the pytest plugin all hand their overrides to
`rig.scenario.load_scenario`, the one override parser.
"""

from __future__ import annotations

import argparse

from rig.telemetry.config import DEFAULT_LISTEN, TelemetryConfig


def positive_float(text: str) -> float:
    """argparse `type=` for durations and rates: a number above zero, or a usage error naming it."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be above zero")
    return value


def positive_int(text: str) -> int:
    """argparse `type=` for counts: a whole number above zero."""
    if not text.isdigit() or int(text) == 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a whole number above zero")
    return int(text)


def add_scenario_arguments(p: argparse.ArgumentParser) -> None:
    """The scenario, its overrides and its faults."""
    p.add_argument("scenario", nargs="?", default="default", help="scenario name or TOML file (default: default)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario field, e.g. plant.m_body=13 (repeatable)",
    )
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="SPEC",
        help="inject a fault, e.g. drop:Get_Encoder_Estimates:p=0.5:t=2-8 (repeatable; docs/faults.md)",
    )


def add_controllers_argument(p: argparse.ArgumentParser) -> None:
    """`--controllers`: the laws to run, the shipped ones by default (compare, fault-matrix)."""
    from controllers.laws import LAWS, law_argument

    p.add_argument(
        "--controllers",
        nargs="+",
        default=list(LAWS),
        type=law_argument,
        metavar="CONTROLLER",
        help=f"controllers (default: {' '.join(LAWS)})",
    )


def add_bus_arguments(p: argparse.ArgumentParser) -> None:
    """The bus, given on the command line over the scenario's `[bus]`."""
    p.add_argument("--interface", help="python-can interface (inproc, virtual, socketcan, ...)")
    p.add_argument("--channel", help="bus channel (e.g. vcan0)")


def bus_overrides(args: argparse.Namespace) -> list[str]:
    """`--interface` / `--channel` as scenario overrides (`bus.interface='socketcan'`)."""
    return [f"bus.{flag}={getattr(args, flag)!r}" for flag in ("interface", "channel") if getattr(args, flag)]


def add_telemetry_arguments(p: argparse.ArgumentParser) -> None:
    """Where the rig's Zenoh session listens and connects."""
    p.add_argument("--no-telemetry", action="store_true", help="publish nothing over Zenoh")
    p.add_argument(
        "--zenoh-listen",
        action="append",
        metavar="ENDPOINT",
        help="Zenoh endpoint to listen on (default tcp/127.0.0.1:7447, or the next free port)",
    )
    p.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT", help="a Zenoh router or peer to join")
    p.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh JSON5 config file (TLS, access control, ...)")
    p.add_argument("--rig-id", help="telemetry key space wiprig/<rig-id>/... (default: host-pid)")


def telemetry_config(args: argparse.Namespace) -> TelemetryConfig:
    return TelemetryConfig(
        listen=args.zenoh_listen or list(DEFAULT_LISTEN),
        connect=args.zenoh_connect or [],
        config_file=args.zenoh_config,
    )
