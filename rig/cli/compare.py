"""`wiprig compare`: every controller on the same scenarios; a Markdown table and a plot (rig.tools.compare),
in this process or, with --workers / --scheduler, on the campaign engine's Dask cluster."""

from __future__ import annotations

import argparse
from pathlib import Path

from rig.cli.campaign import add_cluster_arguments, run_map
from rig.cli.options import add_controllers_argument, positive_float
from rig.tools.compare import SCENARIOS, compare


def _run(args: argparse.Namespace) -> int:
    with run_map(args) as runs:
        scores = compare(
            args.scenarios, args.controllers, args.out, args.duration, progress=not args.quiet, run_map=runs
        )
    print((args.out / "compare.md").read_text())
    print(f"table: {args.out / 'compare.md'}, figure: {args.out / 'compare.png'}, records: {args.out / 'runs'}")
    return 0 if scores else 1


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    c = subparsers.add_parser("compare", help="run every controller on the same scenarios; a Markdown table and a plot")
    c.add_argument(
        "--scenarios",
        nargs="+",
        default=list(SCENARIOS),
        metavar="SCENARIO",
        help=f"scenario names or TOML files (default: {' '.join(SCENARIOS)})",
    )
    add_controllers_argument(c)
    c.add_argument("--duration", type=positive_float, help="simulated seconds of every run (default: each scenario's)")
    c.add_argument("--out", type=Path, default=Path("compare"), help="output folder (default: compare/)")
    add_cluster_arguments(c, "in this process: a cluster takes seconds to start, longer than a few runs")
    c.add_argument("--quiet", action="store_true", help="no line per run")
    c.set_defaults(func=_run)
    return c
