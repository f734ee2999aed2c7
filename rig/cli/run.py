"""`wiprig run`: one scenario on the rig, its record written, a few lines printed."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from controllers.laws import LAWS
from rig.cli.options import (
    add_bus_arguments,
    add_scenario_arguments,
    add_telemetry_arguments,
    bus_overrides,
    telemetry_config,
)


def register(subparsers: argparse._SubParsersAction) -> None:
    r = subparsers.add_parser("run", help="run a scenario on the rig and write its record")
    add_scenario_arguments(r)
    r.add_argument("--controller", choices=[*LAWS, "external"],
                   help="controller node (default: the scenario's); external: serve whatever is on the bus")  # fmt: skip
    add_bus_arguments(r)
    r.add_argument("--mode", choices=["lockstep", "realtime"])
    r.add_argument("--duration", type=float, help="simulated seconds")
    r.add_argument("--seed", type=int)
    r.add_argument("--out", type=Path, help="record folder (default: runs/<time>-<scenario>/)")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    add_telemetry_arguments(r)
    r.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from rig.loop.run import run_scenario
    from rig.scenario import load_scenario, with_faults

    overrides = [*args.set, *bus_overrides(args)]
    for flag, key in (("mode", "rig.mode"), ("duration", "rig.duration"), ("seed", "rig.seed")):
        value = getattr(args, flag)
        if value is not None:
            overrides.append(f"{key}={value!r}" if isinstance(value, str) else f"{key}={value}")
    if args.no_telemetry:
        overrides.append("rig.telemetry=false")
    scenario = with_faults(load_scenario(args.scenario, overrides), args.fault)
    result = run_scenario(scenario, controller=args.controller, out=args.out, progress=not args.quiet,
                          telemetry=telemetry_config(args), rig_id=args.rig_id, on_start=_announce)  # fmt: skip
    print(summary_text(result.summary))
    print(f"record: {result.folder}")
    if not result.completed:
        print(f"wiprig run: the run could not be completed: {result.summary['error']}", file=sys.stderr)
        return 130 if result.summary["status"] == "interrupted" else 4
    return 0


def _announce(result: Any) -> None:
    """Called by run_scenario before the first step, once the telemetry endpoints are known."""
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
