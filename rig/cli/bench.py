"""`wiprig bench`: the rig's speed beside plain fmpy, side by side in one run (rig.tools.bench); with
`--campaign`, the campaign engine's instead (rig.campaign.bench); with `--dashboard`, how far the
dashboard's page is behind a real-time rig (rig.dashboard.bench); with `--realtime`, only the
real-time figures E and E0 (rig.tools.bench_realtime)."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace

from rig.cli.options import positive_float, positive_int
from rig.errors import BenchError
from rig.tools import bench
from rig.tools.bench import FULL, QUICK, missed, realtime_table, run_bench, run_realtime_bench, table


def _cli(args: argparse.Namespace) -> int:
    if args.campaign:  # the campaign engine's section, on its own: it starts two clusters
        from rig.campaign.bench import CAMPAIGN_FULL, CAMPAIGN_QUICK, campaign_table, run_campaign_bench

        plan, run, tabulate = CAMPAIGN_QUICK if args.quick else CAMPAIGN_FULL, run_campaign_bench, campaign_table
    elif args.dashboard:  # the dashboard's section, on its own: a rig, a dashboard and a browser
        from rig.dashboard.bench import DASHBOARD_FULL, DASHBOARD_QUICK, dashboard_table, run_dashboard_bench

        plan, run, tabulate = DASHBOARD_QUICK if args.quick else DASHBOARD_FULL, run_dashboard_bench, dashboard_table
    else:
        plan = QUICK if args.quick else FULL
        run, tabulate = (run_realtime_bench, realtime_table) if args.realtime else (run_bench, table)
        if args.realtime_seconds is not None:
            plan = replace(plan, realtime_s=args.realtime_seconds)
        if args.scale_repeats is not None:
            plan = replace(plan, scale_repeats=args.scale_repeats)
    if args.repeats is not None:
        if not hasattr(plan, "repeats"):
            raise BenchError("--repeats: the dashboard's section is one run (its readings are many)")
        plan = replace(plan, repeats=args.repeats)
    result = run(plan, log=lambda m: print(m, file=sys.stderr, flush=True))
    print(json.dumps(result, indent=2) if args.json else tabulate(result))
    return 1 if args.check and missed(result) else 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "bench",
        help="measure the rig's speed beside plain fmpy: a table, or --json",
        description=bench.__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--quick", action="store_true", help="2 repeats and short runs (for tests)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.add_argument("--check", action="store_true", help="exit 1 if a target is missed")
    p.add_argument("--repeats", type=positive_int, help="repeats of A to E (default 5, --quick 2)")
    p.add_argument("--scale-repeats", type=positive_int, help="repeats of each F run (default 1)")
    p.add_argument(
        "--realtime-seconds",
        type=positive_float,
        help="wall-clock seconds of each E and E0 run (default 10, --quick 1)",
    )
    section = p.add_mutually_exclusive_group()
    section.add_argument(
        "--realtime",
        action="store_true",
        help="instead: only the real-time figures, E (with and without telemetry, the controller, --rt) and "
        "E0 (with and without --rt), and the longest steps with what ran in them (rig.tools.bench_realtime; "
        "--quick, --json, --check, --repeats and --realtime-seconds apply)",
    )
    section.add_argument(
        "--campaign",
        action="store_true",
        help="instead: the campaign engine, cases per second on 1 and 2 local workers and its overhead over "
        "a bare run (rig.campaign.bench; --quick, --json, --check and --repeats apply)",
    )
    section.add_argument(
        "--dashboard",
        action="store_true",
        help="instead: how far the dashboard's page is behind a real-time rig, in a headless chromium "
        "(rig.dashboard.bench; needs Playwright and /usr/bin/chromium; --quick, --json and --check apply)",
    )
    p.set_defaults(func=_cli)
