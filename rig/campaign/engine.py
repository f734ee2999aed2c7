"""Running a campaign on Dask: its cases as tasks on a cluster, their rows written as they finish.

Why Dask: it is what FMPy's own parameter-variation example uses to spread FMU runs over cores,
a local cluster is one pip package and one call, and the same code submits to a cluster of
several machines (`dask scheduler`, `dask worker`) unchanged. Ray would do as well, but each
node runs a heavier runtime (a control store, a raylet, an object store, a dashboard) that on a
2-core machine takes cores from the runs it is there to spread.

The choices, each for a reason:
- Processes, one thread each (`LocalCluster(processes=True, threads_per_worker=1)`): a run is
  CPU-bound Python and C that holds the GIL most of the time, so one process per core is
  parallel and threads are not. The default is one worker per core.
- Every listener on 127.0.0.1: the scheduler, the nannies, the workers and the scheduler's
  HTTP server (`dashboard_address="127.0.0.1:0"`: Dask's default ":8787" means every
  interface). A cluster reachable from other machines is one its user starts on purpose
  (README, "Campaigns"); `scheduler=` joins it, with a short connect timeout.
- Workers start with python-can's MF4 support left out (`preload=[PRELOAD]`, rig.campaign.preload):
  a second and 100 MB less of every worker, for a log format a case loads when it asks for it.
- Each case on its own in-process bus, channel `campaign-<key>-bus`: a worker given
  several threads (`dask worker --nthreads 4`) runs cases side by side in one process, where
  two in-process buses of one channel would be one bus. Telemetry is off (no Zenoh session at all).
- A worker that dies mid-case (SIGKILL, out of memory) loses nothing: the scheduler gives its
  tasks to another worker (up to `distributed.scheduler.allowed-failures`, 3 by default; a case
  that kills that many workers is a row with status error). Runs are deterministic, so a rerun
  is the same row, and the client writes each case's row once, by key, from the future that
  finished.
- One way to run a fixed list of runs: `runner` gives a `RunMap` (rig.tools.compare): Dask's
  submit, its reassignment of a dead worker's tasks, and the collection as they finish, or, with
  `workers=0`, this process, one run after the other. A campaign's cases go through it, and so do
  `wiprig compare` and `wiprig fault-matrix`, which are campaigns with a fixed design (their
  command line hands them the map: tools sit below this package).
- Records: `run_case` writes the run into OUT/runs/<case_id> and deletes it once scored unless
  it is kept (`keep`: failed, the default, keeps falls and errors; all; none), so the disk holds
  only what someone will look at. On a cluster of several machines a record is written on its
  worker's machine: give --out on a shared filesystem to find them all under one folder.
"""

from __future__ import annotations

import logging
import os
import shutil
import signal
import socket
import sys
import threading
import time
import tomllib
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, Literal, NamedTuple

import pyarrow as pa
import pyarrow.parquet
import tomli_w
from distributed import Client, Future, KilledWorker, LocalCluster, as_completed
from tqdm import tqdm

from rig.campaign.design import Case, cases, grid_levels
from rig.campaign.results import ResultsCsv, columns, read_table, result_row
from rig.campaign.spec import CampaignError, CampaignSpec, load_campaign
from rig.record.reader import RunReader
from rig.scenario import Scenario
from rig.tools.compare import Item, Result, RunMap, in_order, on_own_bus, run_and_score

Keep = Literal["failed", "all", "none"]
CONNECT_TIMEOUT = 5.0  # [s] to reach a scheduler given by address: an unreachable one is an error, not a hang
POLL_S = 0.05  # [s] between looks for a finished case (and for Ctrl-C) while none is ready
# What each local worker runs as it starts, given by its path: by its name, Dask would import this
# package first, and python-can with it.
PRELOAD = str(Path(__file__).with_name("preload.py"))


class Tally(NamedTuple):
    """One controller's count of cases, falls and runs that did not complete."""

    n: int
    fell: int
    errors: int


@dataclass
class CampaignResult:
    """A finished campaign: its folder, its table (sorted by case_id), how many of its cases this
    call ran (the others were in results.csv already: a resumed campaign) and every case (what
    reruns one: runs are deterministic, so a case's record can be made again from it)."""

    out: Path
    table: pa.Table
    ran: int
    cases: list[Case]

    @property
    def csv(self) -> Path:
        return self.out / "results.csv"

    @property
    def parquet(self) -> Path:
        return self.out / "results.parquet"

    def tally(self) -> dict[str, Tally]:
        """Per controller, in the table's order: n, falls and errors."""
        counts: dict[str, Tally] = {}
        for row in self.table.select(["controller", "fell", "status"]).to_pylist():
            n, fell, errors = counts.get(row["controller"], Tally(0, 0, 0))
            counts[row["controller"]] = Tally(n + 1, fell + row["fell"], errors + (row["status"] != "completed"))
        return counts


def run_case(case: Case, out: str | Path, keep: Keep = "failed") -> dict[str, Any]:
    """The task a worker runs: the case in lockstep on its own in-process bus, recorded in
    OUT/runs/<case_id> without report.png, scored as `wiprig compare` scores a run; its row.
    A case that raises is a row with status error and the message, never a lost campaign."""
    started = time.perf_counter()
    folder = Path(out) / "runs" / case.case_id
    shutil.rmtree(folder, ignore_errors=True)  # left by a worker that died in this case: the folder is the case's own
    try:
        score = run_and_score(_on_own_bus(case), case.controller, folder, report=False)
        metrics = RunReader(folder).summary.get("metrics") if folder.is_dir() else None
        row = result_row(
            case, score.status, error=score.error, fall_time=score.fall_time, figures=score.figures, metrics=metrics
        )
    except Exception as e:  # noqa: BLE001 - a case that cannot run is a row of the table
        row = result_row(case, "error", error=f"{type(e).__name__}: {e}")
    if keep == "none" or (keep == "failed" and not (row["fell"] or row["status"] != "completed")):
        shutil.rmtree(folder, ignore_errors=True)
    return row | {"wall_time": time.perf_counter() - started, "worker": f"{socket.gethostname()}:{os.getpid()}"}


def _on_own_bus(case: Case) -> Scenario:
    """The case's scenario (shipped as TOML text) on the in-process bus channel `campaign-<key>-bus`."""
    return on_own_bus(Scenario.model_validate(tomllib.loads(case.scenario)), f"campaign-{case.key}")


def run_campaign(
    spec_path: str | Path,
    out: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    keep: Keep = "failed",
    progress: bool = True,
) -> CampaignResult:
    """Run the campaign file `spec_path` into `out`: on a LocalCluster of `workers` processes
    on this machine (default: one per core; 0: in this process, one case after the other), or on
    the cluster whose scheduler is at `scheduler`. Every case is checked before the first runs.
    Rows stream to OUT/results.csv; at the end OUT/results.parquet holds the table sorted by
    case_id. `resume` runs only the cases OUT/results.csv lacks, and refuses when the campaign
    file changed since.

    From a script, call it under `if __name__ == "__main__":`, as for any multiprocessing: the
    local workers are spawned processes, and each imports the main module."""
    _check_where(workers, scheduler)  # before the cases are checked, which takes seconds
    spec = load_campaign(spec_path)
    all_cases = cases(spec)
    out = Path(out).resolve()
    _check_out(out, spec, resume)
    with runner(workers, scheduler) as run_map:  # before OUT is written: an unreachable scheduler leaves it as it was
        if not resume:
            _write_manifest(out, spec, all_cases)
        results = ResultsCsv(out / "results.csv", list(columns(spec)), resume)
        try:
            stale = results.keys - {case.key for case in all_cases}
            if stale:
                raise CampaignError(
                    f"{results.path} has {len(stale)} row(s) of cases this campaign no longer has "
                    "(its scenario changed?): run it into a new --out"
                )
            todo = [case for case in all_cases if case.key not in results.keys]
            _run_all(run_map, todo, out, keep, results, len(all_cases), progress)
        finally:
            results.close()
    table = read_table(results.path, spec)
    pyarrow.parquet.write_table(table, out / "results.parquet")
    return CampaignResult(out, table, len(todo), all_cases)


def _check_out(out: Path, spec: CampaignSpec, resume: bool) -> None:
    """OUT is this campaign's to write: a new campaign's folder holds none yet; a resumed one
    holds this very file's (its campaign.toml has the same hash)."""
    manifest = out / "campaign.toml"
    if not resume:
        if manifest.exists() or (out / "results.csv").exists():
            raise CampaignError(f"{out} holds a campaign already: --resume continues it, or give another --out")
        return
    if not manifest.is_file():
        raise CampaignError(f"{out}: no campaign.toml, nothing to resume")
    before = tomllib.loads(manifest.read_text())["source"]["sha256"]
    if before != spec.sha256:
        raise CampaignError(
            f"{spec.where} changed since {out} was started (sha256 {before[:12]} -> "
            f"{spec.sha256[:12]}): the rows there are not this file's; run it into a new --out"
        )


def _write_manifest(out: Path, spec: CampaignSpec, all_cases: list[Case]) -> None:
    """OUT/campaign.toml: the campaign as run, every value explicit, with its source's hash."""
    out.mkdir(parents=True, exist_ok=True)
    design: dict[str, Any] = {"points": len(all_cases) // len(spec.campaign.controllers), "cases": len(all_cases)}
    if spec.campaign.method == "grid":
        design["grid_levels"] = grid_levels(spec)
    doc = {
        "source": {"file": str(Path(spec.source or "").resolve()), "sha256": spec.sha256},
        **spec.model_dump(exclude_none=True),
        "design": design,
    }
    header = "# The campaign as run: every value explicit; [source] is the file (--resume refuses it changed).\n\n"
    (out / "campaign.toml").write_text(header + tomli_w.dumps(doc))


class ClusterLost(CampaignError):
    """The cluster dropped a task (its scheduler went away): nothing more will finish."""


@contextmanager
def runner(workers: int | None = None, scheduler: str | None = None) -> Iterator[RunMap]:
    """The RunMap that runs a list of tasks: in this process one after the other (`workers=0`),
    on a LocalCluster of `workers` processes on loopback (None: one per core), or on the cluster
    whose scheduler is at `scheduler`. The cluster is up when this returns and down when the
    block ends."""
    _check_where(workers, scheduler)
    if workers == 0:
        yield in_order
        return
    with _client(workers, scheduler) as client:
        yield partial(_on_cluster, client)


def _check_where(workers: int | None, scheduler: str | None) -> None:
    if workers is not None and scheduler is not None:
        raise CampaignError("give --workers (a cluster on this machine) or --scheduler (an existing one), not both")
    if workers is not None and workers < 0:
        raise CampaignError(f"--workers {workers}: give a number of workers, or 0 for this process")


def _on_cluster(
    client: Client, task: Callable[[Item], Result], items: Sequence[Item], failed: Callable[[Item, str], Result]
) -> Iterator[tuple[Item, Result]]:
    """Submit `task` for every item, yield each item with its result as it finishes, in whatever
    order they do. A task that raised on its worker, or took every worker that tried it down, is
    its item's `failed` result; a task the cluster dropped is a ClusterLost."""
    futures = client.map(task, items, pure=False)
    item_of = dict(zip((f.key for f in futures), items, strict=True))
    for future in _completed(client, futures):
        item = item_of[future.key]
        try:
            result = future.result()
        except KilledWorker as e:  # the task took down every worker that tried it (out of memory?)
            result = failed(item, f"killed its workers: {e}")
        except Exception as e:  # noqa: BLE001 - a task that raised on its worker is its item's result
            if future.cancelled():
                raise ClusterLost(f"the cluster dropped a task ({type(e).__name__}: {e})") from None
            result = failed(item, f"{type(e).__name__}: {e}")
        yield item, result


def _completed(client: Client, futures: list[Future]) -> Iterator[Future]:
    """The futures as they finish. Ctrl-C (SIGINT) is taken between them, not inside a call into
    the client: a KeyboardInterrupt raised in the middle of distributed's `sync` leaves a tornado
    callback that logs a traceback, and the cluster is torn down mid-call. Here the first SIGINT
    cancels what has not finished and raises KeyboardInterrupt from this loop; a second one, while
    that happens, interrupts at once."""
    finished = as_completed(futures)
    interrupted = threading.Event()
    main = threading.current_thread() is threading.main_thread()  # signal handlers: main thread only
    previous = signal.signal(signal.SIGINT, lambda *_: _interrupt_twice(interrupted)) if main else None
    try:
        while not finished.is_empty():
            if interrupted.is_set():
                client.cancel(futures)
                raise KeyboardInterrupt
            if finished.has_ready():
                yield next(finished)
            else:
                interrupted.wait(POLL_S)
    finally:
        if main:
            signal.signal(signal.SIGINT, previous)


def _interrupt_twice(interrupted: threading.Event) -> None:
    if interrupted.is_set():
        raise KeyboardInterrupt
    interrupted.set()


@contextmanager
def _client(workers: int | None, scheduler: str | None) -> Iterator[Client]:
    """A client of the cluster at `scheduler`, or of a LocalCluster of `workers` on loopback."""
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError, ValueError) as e:
            reason = str(e).splitlines()[0] if str(e) else type(e).__name__
            message = f"scheduler {scheduler}: no connection within {CONNECT_TIMEOUT:g} s: {reason}"
            raise CampaignError(message) from None
        with client:
            if not client.scheduler_info()["workers"]:
                print(
                    f"campaign: the scheduler at {scheduler} has no workers yet; the cases wait for "
                    f"`dask worker {scheduler}`",
                    file=sys.stderr,
                )
            yield client
        return
    # The workers' own log is kept to CRITICAL: what goes wrong in a case comes back through its
    # future (an error row, KilledWorker, ClusterLost), and what a worker logs at ERROR is its
    # heartbeat to a scheduler that is closing, a race of every Ctrl-C: a traceback of 30 lines
    # before the one-line message that says how to resume.
    cluster = LocalCluster(
        n_workers=workers or os.cpu_count() or 1,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address="127.0.0.1:0",
        silence_logs=logging.CRITICAL,
        preload=[PRELOAD],
    )
    with cluster, Client(cluster) as client:
        yield client


def _run_all(
    run_map: RunMap, todo: list[Case], out: Path, keep: Keep, results: ResultsCsv, total: int, progress: bool
) -> None:
    """Run every case, write each row as its case finishes, in whatever order they do."""
    bar = tqdm(
        total=total, initial=total - len(todo), unit="case", desc="campaign", disable=not progress, dynamic_ncols=True
    )
    with bar:
        bar.set_postfix(fell=results.fell, errors=results.errors)
        try:
            for _, row in run_map(partial(run_case, out=str(out), keep=keep), todo, _error_row):
                if results.add(row):
                    bar.update()
                    bar.set_postfix(fell=results.fell, errors=results.errors)
        except ClusterLost as e:
            raise ClusterLost(f"{e}: the finished cases are in results.csv; --resume runs the rest") from None


def _error_row(case: Case, why: str) -> dict[str, Any]:
    """The row of a case whose task never returned a row."""
    return result_row(case, "error", error=why)
