"""`wiprig`: the command line mirrors the library, one subcommand per job."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _build_fmu(args: argparse.Namespace) -> int:
    from .fmu_build import build_fmus

    for path in build_fmus(args.out).values():
        print(path)
    return 0


def _cross_check(args: argparse.Namespace) -> int:
    from .cross_check import write_cross_check

    for folder in write_cross_check(args.out):
        print(folder)
    return 0


def _run(args: argparse.Namespace) -> int:
    from .bus import BusOpenError
    from .faults import FaultError
    from .run import run_scenario
    from .scenario import ScenarioError, load_scenario

    overrides = list(args.set)
    for flag, key in (("interface", "bus.interface"), ("channel", "bus.channel"), ("mode", "rig.mode"),
                      ("duration", "rig.duration"), ("seed", "rig.seed")):  # fmt: skip
        value = getattr(args, flag)
        if value is not None:
            overrides.append(f"{key}={value!r}" if isinstance(value, str) else f"{key}={value}")
    if args.no_telemetry:
        overrides.append("rig.telemetry=false")
    try:
        scenario = with_faults(load_scenario(args.scenario, overrides), args.fault)
        result = run_scenario(scenario, controller=args.controller, out=args.out, progress=not args.quiet,
                              telemetry=telemetry_config(args), rig_id=args.rig_id, on_start=_announce)  # fmt: skip
    except (ScenarioError, FaultError) as e:
        print(f"wiprig run: {e}", file=sys.stderr)
        return 2
    except BusOpenError as e:
        print(f"wiprig run: {e}", file=sys.stderr)
        return 3
    print(summary_text(result.summary))
    print(f"record: {result.folder}")
    if not result.completed:
        print(f"wiprig run: the run could not be completed: {result.summary['error']}", file=sys.stderr)
        return 130 if result.summary["status"] == "interrupted" else 4
    return 0


def with_faults(scenario, texts: list[str]):  # noqa: ANN001, ANN201 - Scenario, imported late
    """The scenario with `--fault` entries (docs/faults.md syntax) added to its own."""
    from .faults import parse_fault
    from .scenario import Scenario

    if not texts:
        return scenario
    data = scenario.model_dump()
    data["fault"] = [*data["fault"], *(parse_fault(text).model_dump() for text in texts)]
    return Scenario.model_validate(data)


def telemetry_config(args: argparse.Namespace):  # noqa: ANN201 - TelemetryConfig, imported late
    from .telemetry import DEFAULT_LISTEN, TelemetryConfig

    return TelemetryConfig(
        listen=args.zenoh_listen or list(DEFAULT_LISTEN),
        connect=args.zenoh_connect or [],
        config_file=args.zenoh_config,
    )


def _announce(result) -> None:  # noqa: ANN001 - a RunResult before the run
    if result.telemetry_endpoints:
        print(f"telemetry: Zenoh on {', '.join(result.telemetry_endpoints)} (wiprig telemetry --connect ...)", flush=True)


def summary_text(s: dict) -> str:
    """The few lines a person reads after a run."""
    m = s.get("metrics") or {}
    lines = [f"{s['scenario']}: {s['status']}, {s['sim_time'] or 0:.1f} s simulated in {s['wall_time']:.1f} s "
             f"(x{s.get('real_time_factor', 0):.1f} real time)"]  # fmt: skip
    if m:
        fell = f"FELL at {m['fall_time']:.2f} s" if m["fell"] else "stayed up"
        lines.append(
            f"  robot {fell}; tilt max {m['tilt']['max']:.4f} rad, rms {m['tilt']['rms']:.4f} rad (after "
            f"{m['settling_time']:g} s); heading error max {m['heading_error']['max']:.4f} rad; "
            f"velocity error rms {m['velocity_error']['rms']:.3f} m/s"
        )
        peak = max(m["torque_peak"].values())
        lines.append(f"  peak torque {peak:.2f} N.m; peak friction use {m['friction_use_peak']:.3f}; "
                     f"slip events {m['slip']['events']}")  # fmt: skip
        bus = m["bus"]
        lines.append(f"  bus load worst {100 * (bus['load_worst'] or 0):.1f} %, mean {100 * bus['load_mean']:.1f} % "
                     f"({bus['frames']} frames, {bus['error_frames']} error frames)")  # fmt: skip
    rt = s.get("realtime")
    if rt:
        lines.append(f"  lateness p50 {rt['p50_us']:.0f} us, p99 {rt['p99_us']:.0f} us, max {rt['max_us']:.0f} us; "
                     f"overruns {rt['overruns']} of {rt['steps']} steps")  # fmt: skip
    faults = s.get("faults") or {}
    if any(faults.values()):
        lines.append(f"  faults: {faults}")
    return "\n".join(lines)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="wiprig", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    b = sub.add_parser("build-fmu", help="build the plant FMUs (FMI 2 and FMI 3) into build/")
    b.add_argument("--out", type=Path, default=None, help="output folder (default: build/ in the checkout)")
    b.set_defaults(func=_build_fmu)

    r = sub.add_parser("run", help="run a scenario on the rig and write its record")
    r.add_argument("scenario", nargs="?", default="default", help="scenario name or TOML file (default: default)")
    r.add_argument("--controller", choices=["lqr", "pid", "li-zhang", "dao", "external"],
                   help="controller node (default: the scenario's); external: serve whatever is on the bus")
    r.add_argument("--interface", help="python-can interface (virtual, socketcan, ...)")
    r.add_argument("--channel", help="bus channel (e.g. vcan0)")
    r.add_argument("--mode", choices=["lockstep", "realtime"])
    r.add_argument("--duration", type=float, help="simulated seconds")
    r.add_argument("--seed", type=int)
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario field, e.g. plant.m_body=13 (repeatable)")
    r.add_argument("--out", type=Path, help="record folder (default: runs/<time>-<scenario>/)")
    r.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault, e.g. drop:Get_Encoder_Estimates:p=0.5:t=2-8 (repeatable; docs/faults.md)")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument("--no-telemetry", action="store_true", help="publish nothing over Zenoh")
    r.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (default tcp/127.0.0.1:7447, or the next free port)")
    r.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT", help="a Zenoh router or peer to join")
    r.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh JSON5 config file (TLS, access control, ...)")
    r.add_argument("--rig-id", help="telemetry key space wiprig/<rig-id>/... (default: host-pid)")
    r.set_defaults(func=_run)

    from .bench import register as register_bench
    from .compare import register as register_compare
    from .fault_matrix import register as register_fault_matrix
    from .telemetry_cli import register as register_telemetry

    register_telemetry(sub)
    register_bench(sub)
    register_compare(sub)
    register_fault_matrix(sub)

    c = sub.add_parser("cross-check", help="write the FMI cross-check compatibility folder")
    c.add_argument("--out", type=Path, default=Path("build/cross-check"), help="output folder")
    c.set_defaults(func=_cross_check)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
