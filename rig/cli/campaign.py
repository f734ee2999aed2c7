"""`wiprig campaign`: a robustness campaign (rig.campaign): many rig runs over sampled scenario
variations, on a Dask cluster of this machine's cores or an existing one; one table and a report
(campaign.md, campaign.png), which `--report-only OUT` makes again from a campaign's folder.

`add_cluster_arguments` is where any list of runs goes (`--workers`, `--scheduler`): `wiprig
compare` and `wiprig fault-matrix` take the same options, for the same engine."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rig.tools.compare import RunMap


def workers_count(text: str) -> int:
    """argparse `type=` for --workers: a whole number, 0 meaning this process."""
    if not text.isdigit():
        raise argparse.ArgumentTypeError(f"{text!r} must be a whole number (0: in this process)")
    return int(text)


def add_cluster_arguments(p: argparse.ArgumentParser, default: str) -> None:
    """--workers N or --scheduler ADDRESS (rig.campaign.engine.runner); `default` says what neither means."""
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        "--workers",
        type=workers_count,
        metavar="N",
        help=f"worker processes of a Dask cluster on this machine, on 127.0.0.1; 0: in this process, "
        f"one run after the other (default: {default})",
    )
    where.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="submit to the running Dask cluster there (tcp://HOST:8786, tls://HOST:8786)",
    )


@contextmanager
def run_map(args: argparse.Namespace) -> Iterator[RunMap]:
    """The RunMap for a tool's --workers / --scheduler: this process when neither is given (no
    cluster to start, nor Dask to import, for a tool's few runs), else the campaign engine's."""
    from rig.tools.compare import in_order

    if args.workers is None and args.scheduler is None:
        yield in_order
        return
    from rig.campaign.engine import runner  # Dask loads here, for those who asked for it

    with runner(args.workers, args.scheduler) as on_cluster:
        yield on_cluster


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    c = subparsers.add_parser(
        "campaign", help="run a campaign file's sampled cases on a Dask cluster; a table, a report"
    )
    c.add_argument("file", type=Path, nargs="?", help="campaign file (TOML: [campaign], [vary], [[faults]])")
    add_cluster_arguments(c, "one worker per core")
    c.add_argument("--out", type=Path, help="output folder (default: campaign-<file name>/)")
    c.add_argument("--resume", action="store_true", help="run only the cases OUT/results.csv lacks (same file only)")
    c.add_argument(
        "--keep-records",
        choices=["failed", "all", "none"],
        default="failed",
        help="run records kept under OUT/runs/<case_id>: failed (a fall or an error; default), all, none",
    )
    c.add_argument(
        "--report-only",
        type=Path,
        metavar="OUT",
        help="run nothing: make OUT/campaign.md and campaign.png again from the campaign folder OUT "
        "(also one that was interrupted: its finished cases)",
    )
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    c.set_defaults(func=_run)
    return c


def _run(args: argparse.Namespace) -> int:
    from rig.campaign import report, run_campaign  # Dask and the rig load here, not for `wiprig --help`

    if (args.file is None) == (args.report_only is None):
        print("wiprig campaign: give a campaign FILE to run, or --report-only OUT to report on one", file=sys.stderr)
        return 2
    if args.report_only is not None:
        print(f"report: {report(args.report_only)} and campaign.png")
        return 0
    out = args.out or Path(f"campaign-{args.file.stem}")
    try:
        result = run_campaign(
            args.file,
            out,
            workers=args.workers,
            scheduler=args.scheduler,
            resume=args.resume,
            keep=args.keep_records,
            progress=not args.quiet,
        )
    except KeyboardInterrupt:
        print(
            f"wiprig campaign: interrupted; the finished cases are in {out / 'results.csv'}, --resume runs the rest "
            f"(--report-only {out} reports on them)",
            file=sys.stderr,
        )
        return 130
    for controller, tally in result.tally().items():
        print(f"{controller}: {tally.n} cases, {tally.fell} fell, {tally.errors} errors")
    records = {"failed": "; records of the failed cases: ", "all": "; records: "}.get(args.keep_records)
    print(f"table: {result.parquet} (and {result.csv.name})" + (f"{records}{result.out / 'runs'}" if records else ""))
    print(f"report: {report(result.out)} and campaign.png")
    return 0
