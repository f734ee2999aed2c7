"""Campaigns on real Dask clusters: the table, its determinism, dead workers, interruptions, bad files.

Every cluster here listens on 127.0.0.1 only, and each test that starts one says so by
sampling the listening sockets of every process involved while it runs. The campaign is
small (12 cases of 2.5 simulated seconds) so that the file runs in a few minutes on 2 cores.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

import psutil
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from bench_run import bench_json
from readme_blocks import ROOT, blocks

from rig.campaign import (
    CampaignError,
    case_seed,
    cases,
    design_points,
    grid_levels,
    load_campaign,
    run_campaign,
    runner,
)
from rig.cli import main

pytestmark = pytest.mark.xdist_group("campaign")
pytest_plugins = ["pytester"]

VENV = ROOT / ".venv" / "bin"
CAMPAIGN = """
[campaign]
scenario = "default"
controllers = ["lqr", "pid"]
samples = 6
method = "sobol"
seed = 7
duration = 2.5

[vary]
"plant.m_body" = { uniform = [8.0, 14.0] }
"plant.mu_static" = { uniform = [0.3, 1.0] }
"plant.mu_kinetic" = { ratio_of = "plant.mu_static", uniform = [0.6, 0.95] }
"plant.alpha_0" = { choice = [0.0, 0.9] }          # 0.9 rad: some fall, and their records are kept
"imu.noise_ratio" = { normal = [0.02, 0.01], min = 0.0 }

[[faults]]
weight = 1
faults = ["bus_off:t=1.5+0.2"]

[[faults]]
weight = 1
"""
VARIES_BY_RUN = ["wall_time", "worker"]


@pytest.fixture(scope="module")
def campaign_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("campaign") / "small.toml"
    path.write_text(CAMPAIGN)
    return path


@contextmanager
def listening(*roots: int) -> Iterator[set[str]]:
    """The TCP addresses the processes `roots` and their descendants listen on, sampled every
    0.1 s until the block ends."""
    seen: set[str] = set()
    stop = threading.Event()

    def sample() -> None:
        while not stop.is_set():
            for root in roots:
                with suppress(psutil.Error):  # a process that ended meanwhile
                    for proc in [psutil.Process(root), *psutil.Process(root).children(recursive=True)]:
                        with suppress(psutil.Error):
                            seen.update(
                                f"{c.laddr.ip}:{c.laddr.port}"
                                for c in proc.net_connections("inet")
                                if c.status == psutil.CONN_LISTEN
                            )
            stop.wait(0.1)

    thread = threading.Thread(target=sample, daemon=True)
    thread.start()
    try:
        yield seen
    finally:
        stop.set()
        thread.join()


def assert_loopback_only(seen: set[str]) -> None:
    assert seen, "the cluster's listeners were seen"
    assert all(address.startswith("127.0.0.1:") for address in seen), f"a listener beyond loopback: {sorted(seen)}"


def comparable(table: pa.Table) -> pa.Table:
    """The table without what differs from run to run of the same campaign."""
    return table.drop_columns(VARIES_BY_RUN)


@pytest.fixture(scope="module")
def two_workers(campaign_file: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[pa.Table, set[str], Path]:
    out = tmp_path_factory.mktemp("two-workers")
    with listening(os.getpid()) as seen:
        result = run_campaign(campaign_file, out, workers=2, progress=False)
    return result.table, set(seen), out


@pytest.fixture(scope="module")
def uninterrupted(two_workers: tuple[pa.Table, set[str], Path]) -> pa.Table:
    return comparable(two_workers[0])


def test_two_workers_give_one_row_per_case_and_the_one_worker_table(
    campaign_file: Path, two_workers, tmp_path: Path
) -> None:
    table, seen, out = two_workers
    assert_loopback_only(seen)
    spec = load_campaign(campaign_file)
    expected = cases(spec)
    rows = table.to_pylist()
    assert [r["case_id"] for r in rows] == sorted(c.case_id for c in expected), "one row per case, sorted"
    assert {r["key"] for r in rows} == {c.key for c in expected}
    assert len({r["worker"] for r in rows}) == 2, "both workers ran cases"
    for r in rows:
        index = int(r["case_id"].split("/")[1])
        assert r["seed"] == case_seed(7, index), "the seed derives from the campaign seed and the index"
        assert 8.0 <= r["plant.m_body"] <= 14.0 and 0.3 <= r["plant.mu_static"] <= 1.0
        assert 0.6 <= r["plant.mu_kinetic"] / r["plant.mu_static"] <= 0.95
        assert r["plant.alpha_0"] in (0.0, 0.9) and r["imu.noise_ratio"] >= 0.0
        assert r["faults"] in ("", "bus_off:t=1.5+0.2")
        assert r["status"] == "completed", r["error"]
        assert not (r["fell"] and r["plant.alpha_0"] == 0.0), "an upright start does not fall"
        kept = (out / "runs" / r["case_id"]).is_dir()
        assert kept == r["fell"], "--keep-records failed: a fall keeps its record, the others are deleted"
    assert any(r["fell"] for r in rows), "some tilted starts fall (and keep their records)"
    design = [*spec.vary, "faults", "seed"]
    drawn = {c: [[r[k] for k in design] for r in rows if r["controller"] == c] for c in ("lqr", "pid")}
    assert drawn["lqr"] == drawn["pid"], "every controller runs the same cases"
    one = run_campaign(campaign_file, tmp_path / "one", workers=1, progress=False)
    assert comparable(one.table).equals(comparable(table)), "the same table whatever the number of workers"
    assert pq.read_table(out / "results.parquet").equals(table)


def _wait_for(condition, what: str, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def test_an_existing_dask_cluster_on_loopback(campaign_file: Path, uninterrupted: pa.Table, tmp_path: Path) -> None:
    scheduler_file = tmp_path / "scheduler.json"
    loopback = ["--host", "127.0.0.1", "--no-dashboard", "--dashboard-address", "127.0.0.1:0"]
    processes = [
        subprocess.Popen(
            [VENV / "dask", "scheduler", "--port", "0", *loopback, "--scheduler-file", scheduler_file],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    ]
    try:
        _wait_for(scheduler_file.is_file, "the scheduler's address")
        address = json.loads(scheduler_file.read_text())["address"]
        processes += [
            subprocess.Popen(
                [VENV / "dask", "worker", address, "--nthreads", "1", *loopback],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            for _ in range(2)
        ]
        with listening(os.getpid(), *(p.pid for p in processes)) as seen:
            result = run_campaign(campaign_file, tmp_path / "out", scheduler=address, progress=False)
        assert_loopback_only(seen)
        assert comparable(result.table).equals(uninterrupted)
        assert len(set(result.table["worker"].to_pylist())) == 2, "both of the cluster's workers ran cases"
    finally:
        for p in reversed(processes):
            p.terminate()
        for p in processes:
            p.wait(timeout=60)


def test_a_local_worker_starts_without_mf4_support_and_loads_it_when_asked() -> None:
    """A worker is a rig process: it starts with python-can's MF4 support out (rig.campaign.preload;
    asammdf brings pandas and sympy: a second and 100 MB a worker), and a record that asks for
    an MF4 log loads it (can_dbc.mf4.load_mf4)."""

    def modules(item: str) -> tuple[bool, ...]:  # a closure: Dask sends it by value, importing nothing of this file
        import sys

        from can_dbc.mf4 import load_mf4

        before = tuple(name in sys.modules for name in ("can", "asammdf", "pandas"))
        load_mf4()
        return (*before, sys.modules["can.io.mf4"].asammdf is not None)

    with runner(workers=1) as run_map:
        [(_, result)] = list(run_map(modules, ["worker"], lambda item, why: why))
    assert result == (True, False, False, True), result


def _wiprig_campaign(*args: str | Path) -> subprocess.Popen:
    return subprocess.Popen(
        [VENV / "wiprig", "campaign", *map(str, args), "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _rows(out: Path) -> int:
    path = out / "results.csv"
    return max(len(path.read_text().splitlines()) - 1, 0) if path.is_file() else 0


def test_a_worker_killed_mid_case_loses_nothing(campaign_file: Path, uninterrupted: pa.Table, tmp_path: Path) -> None:
    out = tmp_path / "out"
    proc = _wiprig_campaign(campaign_file, "--workers", "2", "--out", out)
    busy: list[tuple[psutil.Process, str]] = []

    def a_worker_in_a_case() -> bool:
        """Once some cases are done: a worker process (the nannies are in the campaign's own
        process) with a case's record open, and which case it is."""
        if _rows(out) < 1:
            return False
        for child in psutil.Process(proc.pid).children(recursive=True):
            try:
                if "spawn_main" in " ".join(child.cmdline()):
                    records = [Path(f.path) for f in child.open_files() if Path(f.path).is_relative_to(out / "runs")]
                    if records:
                        busy.append((child, str(records[0].parent.relative_to(out / "runs"))))
                        return True
            except psutil.Error:
                pass
        return False

    _wait_for(a_worker_in_a_case, "a worker running a case")
    worker, case_id = busy[0]
    worker.send_signal(signal.SIGKILL)
    _, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr
    table = pq.read_table(out / "results.parquet")
    assert comparable(table).equals(uninterrupted), "every case once, each as an undisturbed run gives it"
    (row,) = [r for r in table.to_pylist() if r["case_id"] == case_id]
    assert row["worker"] != f"{os.uname().nodename}:{worker.pid}", f"{case_id}, killed with its worker, ran elsewhere"


def test_an_interrupted_campaign_resumes_to_the_same_table(
    campaign_file: Path, uninterrupted: pa.Table, tmp_path: Path
) -> None:
    own = tmp_path / "small.toml"  # a copy: this test edits it at the end
    own.write_text(campaign_file.read_text())
    out = tmp_path / "out"
    proc = _wiprig_campaign(own, "--workers", "2", "--out", out)
    _wait_for(lambda: _rows(out) >= 3, "three rows")
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert "--resume" in stderr and len(stderr.strip().splitlines()) == 1, stderr
    done = _rows(out)
    assert 3 <= done < uninterrupted.num_rows, "stopped part way"
    result = run_campaign(own, out, workers=2, resume=True, progress=False)
    assert result.ran == uninterrupted.num_rows - done, "only the missing cases ran"
    assert comparable(result.table).equals(uninterrupted)
    own.write_text(own.read_text().replace("seed = 7", "seed = 8"))
    with pytest.raises(CampaignError, match="changed since"):
        run_campaign(own, out, workers=1, resume=True, progress=False)


HEAD = "[campaign]\ncontrollers = ['lqr']\nsamples = 1\n"
BAD_FILES = {  # name: (the file, what its error says)
    "unknown key": (HEAD + "sampels = 3\n", "unknown field campaign.sampels"),
    "min above max": (
        HEAD + '[vary]\n"plant.m_body" = { normal = [10.0, 1.0], min = 12.0, max = 9.0 }\n',
        "min = 12 is above max = 9",
    ),
    "uniform backwards": (
        HEAD + '[vary]\n"plant.m_body" = { uniform = [14.0, 8.0] }\n',
        "low end is above the high end",
    ),
    "unknown controller": (HEAD.replace("'lqr'", "'lqr', 'lqrr'"), "unknown controller 'lqrr'"),
    "unknown scenario key": (
        HEAD + '[vary]\n"plant.m_bdy" = { uniform = [8.0, 14.0] }\n',
        "plant.m_bdy: unknown plant parameter",
    ),
    "negative sd": (HEAD + '[vary]\n"imu.noise_ratio" = { normal = [0.02, -0.01] }\n', "standard deviation"),
    "zero weight": (HEAD + "[[faults]]\nweight = 0\nfaults = []\n", "faults.0.weight"),
    "bad fault text": (HEAD + '[[faults]]\nfaults = ["bus_of:t=1+0.3"]\n', "[[faults]] 0: fault 'bus_of:t=1+0.3'"),
    "grid of a normal": (
        HEAD + "method = 'grid'\n[vary]\n\"imu.noise_ratio\" = { normal = [0.02, 0.01], min = 0.0 }\n",
        "a grid spaces levels evenly",
    ),
    # one sample that may well miss the conflict: the ends of the ranges do not
    "mu pair without ratio_of": (
        HEAD + '[vary]\n"plant.mu_static" = { uniform = [0.5, 1.0] }\n"plant.mu_kinetic" = { uniform = [0.3, 0.6] }\n',
        "plant.mu_static, plant.mu_kinetic",
    ),
}


@pytest.mark.parametrize("name", BAD_FILES)
def test_a_bad_file_is_one_line_naming_the_problem(name: str, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    text, expected = BAD_FILES[name]
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert main(["campaign", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"wiprig campaign: campaign {path}: ") and "\n" not in err, err
    assert expected in err, err
    if name == "mu pair without ratio_of":  # its one case (seed 0) is consistent; the ends of the ranges are not
        assert "plant.mu_static = 0.5 with plant.mu_kinetic = 0.6" in err and "ratio_of" in err, err
    assert not (tmp_path / "out").exists(), "refused before anything was written or run"


def test_an_unreachable_scheduler_is_one_line(campaign_file: Path, tmp_path: Path) -> None:
    proc = _wiprig_campaign(campaign_file, "--scheduler", "tcp://127.0.0.1:9", "--out", tmp_path / "out")
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 2
    assert stderr.startswith("wiprig campaign: scheduler tcp://127.0.0.1:9: no connection within 5 s"), stderr
    assert len(stderr.strip().splitlines()) == 1, stderr
    assert not (tmp_path / "out").exists(), "OUT stays as it was"


def test_the_design_is_the_files_alone(campaign_file: Path, tmp_path: Path) -> None:
    spec = load_campaign(campaign_file)
    assert cases(spec) == cases(load_campaign(campaign_file)), "the same file, the same cases"
    grid = tmp_path / "grid.toml"
    grid.write_text(
        "[campaign]\ncontrollers = ['lqr']\nsamples = 20\nmethod = 'grid'\n[vary]\n"
        '"plant.m_body" = { uniform = [8.0, 14.0] }\n"plant.l_com" = { uniform = [0.8, 1.2] }\n'
        '"rig.command_latency" = { choice = [0.0, 0.002, 0.005] }\n'
    )
    spec = load_campaign(grid)
    assert grid_levels(spec) == {"plant.m_body": 3, "plant.l_com": 2, "rig.command_latency": 3}, "18 <= 20 cases"
    values = sorted({c.values["plant.m_body"] for c in cases(spec)})
    assert values == [8.0, 11.0, 14.0] and len(design_points(spec)) == 18


def test_the_readme_campaign_file_loads_and_every_case_resolves(tmp_path: Path) -> None:
    (block,) = [b for b in blocks() if b.lang == "toml" and "[campaign]" in b.body]
    path = tmp_path / "readme.toml"
    path.write_text(block.body)
    spec = load_campaign(path)
    assert len(cases(spec)) == spec.campaign.samples * len(spec.campaign.controllers)


# -- the pytest plugin's rig_campaign: statistical requirements in a user's test -----------------------

USER_CAMPAIGN = """
[campaign]
scenario = "default"
controllers = ["lqr"]
samples = 4
seed = 7
duration = 2.5
[vary]
"plant.m_body" = { uniform = [8.0, 14.0] }
"plant.alpha_0" = { choice = [0.0, 0.9] }          # 0.9 rad: some fall
"""

USER_TESTS = """
def test_holds(rig_campaign):
    result = rig_campaign("robustness.toml", workers=2)
    result.p_fall("lqr").is_below(0.99, confidence=0.95)
    result.metric("lqr", "tilt_max").quantile(0.5).is_below(1.5)

def test_rarely_falls(rig_campaign):
    result = rig_campaign("robustness.toml", workers=0)
    result.p_fall("lqr").is_below(0.02, confidence=0.95)

def test_tilts_little(rig_campaign):
    result = rig_campaign("robustness.toml", workers=0)
    result.metric("lqr", "tilt_rms_settled").quantile(0.95).is_below(0.001)
"""


def test_rig_campaign_requirements_fail_with_the_interval_the_worst_cases_and_their_records(
    pytester: pytest.Pytester,
) -> None:
    pytester.makefile(".toml", robustness=USER_CAMPAIGN)
    pytester.makepyfile(test_user=USER_TESTS)
    records = pytester.path / "kept"
    result = pytester.runpytest_subprocess("--rig-records", str(records), "-p", "no:cacheprovider")
    result.assert_outcomes(passed=1, failed=2)
    out = result.stdout.str()
    falls = re.search(
        r"P\(fall\) of lqr must be below 2 % at 95 % confidence \(the upper bound of its Wilson "
        r"interval\), but it is (\d)/4 = [\d.]+ % \[([\d.]+), ([\d.]+)\] %: \d fall\(s\)",
        out,
    )
    assert falls, out
    assert float(falls[3]) >= 2.0
    fell = set(  # a set: pytest's short summary may repeat the message
        re.findall(
            r"  (lqr/\d{4}): fell at [\d.]+ s \(plant.m_body=[\d.]+, plant.alpha_0=0.9, faults: none\); "
            r"record: (\S+)",
            out,
        )
    )
    assert len(fell) == int(falls[1]), out
    tilt = re.search(
        r"p95 of tilt_rms_settled of lqr must be below 0.001, but it is [\d.e-]+ over 4 cases "
        r"\(4 at or above 0.001\)",
        out,
    )
    assert tilt, out
    worst = set(re.findall(r"  (lqr/\d{4}): tilt_rms_settled [\d.e-]+( \(fell\))? \(.*\); record: (\S+)", out))
    assert len(worst) == 4 and any(not f for _, f, _ in worst), "cases that stayed up too"
    for _, record in [*fell, *((c, r) for c, _, r in worst)]:
        assert Path(record).is_relative_to(records) and (Path(record) / "plant.csv").is_file(), record
    kept = records / "test_user.py_test_tilts_little" / "campaign0"
    assert (kept / "campaign.md").is_file() and (kept / "results.csv").is_file(), "the report beside the records"


def test_the_campaign_bench_measures_each_figure_side_by_side(tmp_path: Path) -> None:
    """`wiprig bench --campaign --quick --json`: every figure there and consistent with the others
    (the ratios are of the times it reports); whether a target passes is the machine's business."""
    r = bench_json("--campaign")
    assert r["cases"] == r["plan"]["cases"] and r["spread"]["bare_s"]["runs"] == r["plan"]["repeats"]
    assert r["bare_case_s"] > 0 and r["engine_case_s"] > 0 and r["one_worker_cases_per_s"] > 0
    for key in ("overhead_in_process", "overhead_one_worker", "overhead_of_dask", "two_vs_one"):
        s = r["spread"][key]
        assert s["min"] <= r[key] <= s["max"], key
    assert [t["name"] for t in r["targets"]] == [
        "G3/G2 two workers vs one",
        "G2/G1 - 1 Dask's part of it",
        "G2/G0 - 1 engine overhead per case",
    ]
    assert all(isinstance(t["pass"], bool) for t in r["targets"])
