"""`wiprig campaign`: a robustness campaign (rig.campaign): many rig runs over sampled scenario
variations, on a Dask cluster of this machine's cores or an existing one; one table."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rig.cli.options import positive_int


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    c = subparsers.add_parser("campaign", help="run a campaign file's sampled cases on a Dask cluster; one table")
    c.add_argument("file", type=Path, help="campaign file (TOML: [campaign], [vary], [[faults]])")
    where = c.add_mutually_exclusive_group()
    where.add_argument("--workers", type=positive_int, metavar="N",
                       help="worker processes of a cluster on this machine, on 127.0.0.1 (default: one per core)")  # fmt: skip
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="submit to the running Dask cluster there (tcp://HOST:8786, tls://HOST:8786)")  # fmt: skip
    c.add_argument("--out", type=Path, help="output folder (default: campaign-<file name>/)")
    c.add_argument("--resume", action="store_true", help="run only the cases OUT/results.csv lacks (same file only)")
    c.add_argument("--keep-records", choices=["failed", "all", "none"], default="failed",
                   help="run records kept under OUT/runs/<case_id>: failed (a fall or an error; default), all, none")  # fmt: skip
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    c.set_defaults(func=_run)
    return c


def _run(args: argparse.Namespace) -> int:
    from rig.campaign import run_campaign  # Dask and the rig load here, not for `wiprig --help`

    out = args.out or Path(f"campaign-{args.file.stem}")
    try:
        result = run_campaign(args.file, out, workers=args.workers, scheduler=args.scheduler, resume=args.resume,
                              keep=args.keep_records, progress=not args.quiet)  # fmt: skip
    except KeyboardInterrupt:
        print(f"wiprig campaign: interrupted; the finished cases are in {out / 'results.csv'}, --resume runs the rest",
              file=sys.stderr)  # fmt: skip
        return 130
    for controller, tally in result.tally().items():
        print(f"{controller}: {tally.n} cases, {tally.fell} fell, {tally.errors} errors")
    records = {"failed": "; records of the failed cases: ", "all": "; records: "}.get(args.keep_records)
    print(f"table: {result.parquet} (and {result.csv.name})" + (f"{records}{result.out / 'runs'}" if records else ""))
    return 0
