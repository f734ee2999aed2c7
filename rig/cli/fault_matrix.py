"""`wiprig fault-matrix`: every controller against every fault of a set; a Markdown table (rig.tools.fault_matrix),
in this process or, with --workers / --scheduler, on the campaign engine's Dask cluster."""

from __future__ import annotations

import argparse
from pathlib import Path

from rig.cli.campaign import add_cluster_arguments, run_map
from rig.cli.options import add_controllers_argument, positive_float
from rig.faults import parse_fault
from rig.tools.fault_matrix import DURATION, STANDARD_FAULTS, fault_matrix


def _run(args: argparse.Namespace) -> int:
    faults = [parse_fault(text) for text in args.fault] if args.fault else None  # None: the set's, for the profile
    with run_map(args) as runs:
        fault_matrix(
            args.scenario,
            args.controllers,
            faults,
            args.out,
            args.duration,
            progress=not args.quiet,
            run_map=runs,
            fault_file=args.fault_set,
        )
    print((args.out / "fault-matrix.md").read_text())
    print(f"table: {args.out / 'fault-matrix.md'}, records: {args.out / 'runs'}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    m = subparsers.add_parser("fault-matrix", help="run every controller against every fault; a Markdown table")
    m.add_argument("--scenario", default="default", help="scenario name or TOML file (default: default)")
    add_controllers_argument(m)
    m.add_argument(
        "--fault-set",
        type=Path,
        default=STANDARD_FAULTS,
        metavar="FILE",
        help="TOML file of [[fault]] tables (default: the standard set, one fault of each kind; those made for "
        "another drive profile than the scenario's are left out)",
    )
    m.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="SPEC",
        help="a fault to run instead of the set, e.g. bus_off:t=3+0.3 (repeatable; docs/faults.md)",
    )
    m.add_argument(
        "--duration",
        type=positive_float,
        default=DURATION,
        help=f"simulated seconds of every run (default: {DURATION:g})",
    )
    m.add_argument("--out", type=Path, default=Path("fault-matrix"), help="output folder (default: fault-matrix/)")
    add_cluster_arguments(m, "in this process: a cluster takes seconds to start")
    m.add_argument("--quiet", action="store_true", help="no line per run")
    m.set_defaults(func=_run)
    return m
