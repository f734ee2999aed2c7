"""`wiprig telemetry`: watch, record or query a running rig's telemetry (rig.telemetry.watch)."""

from __future__ import annotations

import argparse

from rig.telemetry import watch


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "telemetry",
        help="watch, record or query a running rig's telemetry over Zenoh",
        description=watch.__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    watch.add_arguments(p)
    p.set_defaults(func=watch.run)
