"""`wiprig dashboard`: the rigs on the Zenoh network live in the browser, or a run record replayed.

    wiprig dashboard                              the rigs reached at tcp/127.0.0.1:7447, on http://127.0.0.1:8050/
    wiprig dashboard --connect tcp/127.0.0.1:7448 --port 8051
    wiprig dashboard --replay runs/20261216-154408-default

The page lists the rigs (rig id, scenario, controller, mode, running or ended) and shows the
one picked: a status line, plots on a rolling window, the robot from the side and from
above, the event log and the controller's internals. It only reads: nothing is sent to a
rig. The server listens on --host (127.0.0.1, this machine only, unless you name another);
its Zenoh session is a peer that listens nowhere, connects to --connect only, with multicast
scouting off. docs/dashboard.md has pictures.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rig.cli.options import positive_float
from rig.telemetry.watch import DEFAULT_CONNECT


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "dashboard",
        help="a live dashboard of the rigs in the browser, or a run record replayed",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"Zenoh endpoint of a rig or a router (repeatable; default {DEFAULT_CONNECT})",
    )
    p.add_argument(
        "--connect-timeout",
        type=positive_float,
        default=10.0,
        metavar="S",
        help="give up when no --connect endpoint answers within S seconds (default 10)",
    )
    p.add_argument("--host", default="127.0.0.1", help="address the page is served on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8050, help="port the page is served on (default 8050)")
    p.add_argument("--replay", type=Path, metavar="RUN_DIR", help="replay this run record instead of live rigs")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from rig.dashboard.server import Dashboard  # Bokeh and Zenoh: not before they are needed

    if args.replay is not None:
        from rig.dashboard.replay import Replay

        replay = Replay(args.replay)
        Dashboard(args.host, args.port, f"replay of {args.replay}", replay=True).run(lambda: {replay.name: replay})
        return 0
    from rig.dashboard.live import Live

    connect = args.connect or [DEFAULT_CONNECT]
    dashboard = Dashboard(args.host, args.port, f"live, Zenoh {', '.join(connect)}", replay=False)
    live = Live(connect, args.connect_timeout, failed=dashboard.stop)
    try:
        dashboard.run(live.feeds)
    finally:
        live.close()
    if live.error is not None:
        raise live.error
    return 0
