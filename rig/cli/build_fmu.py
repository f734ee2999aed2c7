"""`wiprig build-fmu`: the plant FMUs (FMI 2 and FMI 3) from fmu/."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    b = subparsers.add_parser("build-fmu", help="build the plant FMUs (FMI 2 and FMI 3) into build/")
    b.add_argument("--out", type=Path, default=None, help="output folder (default: build/ in the checkout)")
    b.set_defaults(func=_build_fmu)


def _build_fmu(args: argparse.Namespace) -> int:
    from rig.plant.build import build_fmus

    for path in build_fmus(args.out).values():
        print(path)
    return 0
