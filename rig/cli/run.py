"""`wiprig run`: one scenario on the rig, its record written, a few lines printed."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from controllers.laws import law_argument, law_names
from rig.cli.options import (
    add_bus_arguments,
    add_scenario_arguments,
    add_telemetry_arguments,
    bus_overrides,
    positive_float,
    telemetry_config,
)


def register(subparsers: argparse._SubParsersAction) -> None:
    r = subparsers.add_parser("run", help="run a scenario on the rig and write its record")
    add_scenario_arguments(r)
    r.add_argument(
        "--controller",
        type=law_argument,
        metavar="LAW",
        help=f"control law: {', '.join(law_names())}, module:Class or file.py:Class (default: the scenario's); "
        "external: serve whatever node is on the bus",
    )
    add_bus_arguments(r)
    r.add_argument("--mode", choices=["lockstep", "realtime"])
    r.add_argument("--duration", type=positive_float, help="simulated seconds")
    r.add_argument("--seed", type=int)
    r.add_argument("--out", type=Path, help="record folder (default: runs/<time>-<scenario>/)")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument(
        "--rt",
        action="store_true",
        help="real-time hygiene for a realtime run: SCHED_FIFO, CPU affinity, locked memory, no garbage "
        "collection, absolute-deadline sleeps (the scenario's [rig] realtime table, or its defaults); "
        "what the machine refuses is reported, not fatal (docs/realtime.md)",
    )
    add_telemetry_arguments(r)
    r.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from rig.loop.run import run_scenario
    from rig.scenario import load_scenario, scenario_warnings, with_faults, with_realtime

    overrides = [*args.set, *bus_overrides(args)]
    for flag, key in (
        ("controller", "controller.name"),
        ("mode", "rig.mode"),
        ("duration", "rig.duration"),
        ("seed", "rig.seed"),
    ):
        value = getattr(args, flag)
        if value is not None:
            overrides.append(f"{key}={value!r}" if isinstance(value, str) else f"{key}={value}")
    if args.no_telemetry:
        overrides.append("rig.telemetry=false")
    scenario = with_faults(load_scenario(args.scenario, overrides), args.fault)
    if args.rt:
        scenario = with_realtime(scenario)
    for warning in scenario_warnings(scenario):
        print(f"wiprig run: warning: {warning}", file=sys.stderr)
    result = run_scenario(
        scenario,
        out=args.out,
        progress=not args.quiet,
        telemetry=telemetry_config(args),
        rig_id=args.rig_id,
        on_start=_announce,
    )
    print(summary_text(result.summary))
    print(f"record: {result.folder}")
    if not result.completed:
        print(f"wiprig run: the run could not be completed: {result.summary['error']}", file=sys.stderr)
        return 130 if result.summary["status"] == "interrupted" else 4
    return 0


def _announce(result: Any) -> None:
    """Called by run_scenario before the first step, once the telemetry endpoints are known."""
    if result.telemetry_endpoints:
        print(
            f"telemetry: Zenoh on {', '.join(result.telemetry_endpoints)} (wiprig telemetry --connect ...)", flush=True
        )


LATE_FRACTION = 0.01  # a real-time run with more than this share of steps overrun missed its deadlines badly


def summary_text(s: dict) -> str:
    """The few lines a person reads after a run; real-time trouble first, where there was some."""
    m = s.get("metrics") or {}
    lines = []
    rt = s.get("realtime")
    if rt and rt["steps"] and (rt["overruns"] > LATE_FRACTION * rt["steps"] or rt["p99_us"] > rt["step_us"]):
        lines.append(
            f"REAL TIME MISSED: {rt['overruns']} of {rt['steps']} steps overran, lateness p99 "
            f"{rt['p99_us'] / 1000:.1f} ms, max {rt['max_us'] / 1000:.1f} ms (step {rt['step_us'] / 1000:g} ms): "
            "carried out, but not in real time"
        )
    lines.append(
        f"{s['scenario']}: {s['status']}, {s['sim_time'] or 0:.1f} s simulated in {s['wall_time']:.1f} s "
        f"(x{s.get('real_time_factor', 0):.1f} real time)"
    )
    if m:
        fell = f"FELL at {m['fall_time']:.2f} s" if m["fell"] else "stayed up"
        if m["duration"] > m["settling_time"]:
            after = (
                f"tilt max {m['tilt']['max']:.4f} rad, rms {m['tilt']['rms']:.4f} rad (after {m['settling_time']:g} s); "
                f"heading error max {m['heading_error']['max']:.4f} rad; "
                f"velocity error rms {m['velocity_error']['rms']:.3f} m/s"
            )
        else:
            after = f"tilt and tracking errors n/a (counted after {m['settling_time']:g} s; the run is shorter)"
        lines.append(f"  robot {fell}; {after}")
        peak = max(m["torque_peak"].values())
        lines.append(
            f"  peak torque {peak:.2f} N.m; peak friction use {m['friction_use_peak']:.3f}; "
            f"slip events {m['slip']['events']}"
        )
        bus = m["bus"]
        lines.append(
            f"  bus load worst {100 * (bus['load_worst'] or 0):.1f} %, mean {100 * bus['load_mean']:.1f} % "
            f"({bus['frames']} frames, {bus['error_frames']} error frames)"
        )
    if rt:
        lines.append(
            f"  lateness p50 {rt['p50_us']:.0f} us, p99 {rt['p99_us']:.0f} us, max {rt['max_us']:.0f} us; "
            f"overruns {rt['overruns']} of {rt['steps']} steps"
        )
        if rt.get("hygiene"):
            refused = rt["hygiene"]["refused"]
            lines.append(
                f"  real-time hygiene: granted {', '.join(rt['hygiene']['granted']) or 'nothing'}"
                + (f"; refused {', '.join(refused)}" if refused else "")
            )
    lines += _safe_state_lines(s)
    lines += _fault_lines(s.get("faults") or {})
    return "\n".join(lines)


def _safe_state_lines(s: dict) -> list[str]:
    """Drives that dropped out and came back, and a controller that went to its safe state:
    one arming per drive is the start of a run; more is trouble worth a line."""
    drives = s.get("drives") or {}
    again = {side: d["counters"].get("arms", 0) - 1 for side, d in drives.items()}
    disarms = {side: d["counters"].get("disarms", 0) for side, d in drives.items()}
    controller = s.get("controller") or {}
    lines = []
    if any(n > 0 for n in [*again.values(), *disarms.values()]):
        per = ", ".join(f"{side} {disarms[side]}/{max(again[side], 0)}" for side in drives)
        lines.append(f"  drives disarmed/re-armed: {per} (times, after the first arming)")
    if controller.get("safe_episodes"):
        lines.append(f"  controller went to its safe state {controller['safe_episodes']} times (stale input)")
    return lines


def _fault_lines(faults: dict) -> list[str]:
    """The fault block as a person reads it: drive trips, then each injected fault and its toll."""
    lines = []
    trips = [f"{name} {faults[name]}" for name in ("watchdog", "estop") if faults.get(name)]
    if faults.get("controller_lost"):
        trips.append("controller lost")
    if trips:
        lines.append(f"  drive trips: {', '.join(trips)}")
    for f in faults.get("injected", []):
        lines.append(f"  fault {f['fault']}: {f['affected']} affected")
    return lines
