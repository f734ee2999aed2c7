"""`wiprig cross-check`: the FMI cross-check folder for the plant FMU."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    c = subparsers.add_parser("cross-check", help="write the FMI cross-check compatibility folder")
    c.add_argument("--out", type=Path, default=Path("build/cross-check"), help="output folder")
    c.set_defaults(func=_cross_check)


def _cross_check(args: argparse.Namespace) -> int:
    from rig.plant.cross_check import write_cross_check

    for folder in write_cross_check(args.out):
        print(folder)
    return 0
