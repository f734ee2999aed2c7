"""The real-time loop without stalls, and its hygiene: the record's writer thread writes the bytes
an inline record writes and leaves whole files after Ctrl-C or a controller that dies; the step
probe names what ran in a long step; `--rt`'s requests are granted or refused as this machine
decides (checked against the machine itself, in a child process), reported, never fatal, and put
back after the run. No wall-clock time is asserted: only what was written, granted and restored."""

from __future__ import annotations

import gc
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from can_dbc.bus import open_bus
from rig.errors import ScenarioError
from rig.loop.hygiene import RealtimeHygiene
from rig.loop.master import Master
from rig.loop.pacing import AbsolutePacer, Lateness
from rig.loop.run import controller_node
from rig.loop.step_probe import StepProbe
from rig.record.metrics import Metrics
from rig.record.writer import RunRecord
from rig.scenario import RealtimeTable, load_scenario, scenario_warnings, with_faults, with_realtime

pytestmark = pytest.mark.xdist_group("realtime-loop")  # real-time runs: one worker, not two at once

RECORD_FILES = ("plant.csv", "bus.blf", "controller.csv", "events.jsonl")


class _ToRecord:
    """The node's internals sink (what run_scenario gives it): its samples go to controller.csv."""

    record: RunRecord | None = None

    def controller(self, t: float, name: str, values: dict[str, float]) -> None:
        self.record.controller(t, name, values)


def lockstep_record(folder: Path, background: bool) -> dict:
    """A lockstep run with a fault (markers in the bus log) and the node's internals, its record
    written inline or by the writer thread."""
    s = with_faults(
        load_scenario("default", ["rig.duration=3", "rig.seed=5", "rig.telemetry=false"]),
        ["drop:Get_Encoder_Estimates:p=0.5:t=1-2"],
    )
    sink = _ToRecord()
    with open_bus(s.bus, simulated_time=True) as rig_bus, open_bus(s.bus, simulated_time=True) as node_bus:
        metrics = Metrics(bitrate=s.bus.bitrate)
        rig = Master(s, rig_bus, metrics, node=controller_node(s, node_bus, telemetry=sink))
        try:
            record = RunRecord(folder, s, rig.columns, metrics=metrics, report=False, background=background)
            sink.record = record
            rig.run(record)
            return record.close(rig.summary())
        finally:
            rig.close()


def test_the_writer_thread_writes_the_bytes_of_an_inline_record(tmp_path: Path, plant_fmu2: Path) -> None:
    inline = lockstep_record(tmp_path / "inline", background=False)
    threaded = lockstep_record(tmp_path / "threaded", background=True)
    for name in RECORD_FILES:
        assert (tmp_path / "inline" / name).read_bytes() == (tmp_path / "threaded" / name).read_bytes(), name
    assert inline["frames"] == threaded["frames"] > 5000 and inline["rows"] == threaded["rows"] == 3001
    events = (tmp_path / "threaded" / "events.jsonl").read_text()
    assert '"name": "fault_start"' in events, "fault events: their markers are among the bus log's bytes compared"


def whole_csv(path: Path) -> list[list[str]]:
    """Every line ends with a newline and has the header's number of fields, every cell a number."""
    text = path.read_text()
    assert text.endswith("\n"), f"{path.name} ends mid-row"
    rows = [line.split(",") for line in text.splitlines()]
    assert all(len(row) == len(rows[0]) for row in rows), path.name
    [float(cell) for row in rows[1:] for cell in row]
    return rows


def assert_whole_record(folder: Path) -> dict:
    """summary.json, and the files it counts all there: rows, frames and events, each file whole."""
    summary = json.loads((folder / "summary.json").read_text())
    assert len(whole_csv(folder / "plant.csv")) - 1 == summary["rows"]
    whole_csv(folder / "controller.csv")
    assert len(list(can.BLFReader(str(folder / "bus.blf")))) == summary["frames"]
    assert len((folder / "events.jsonl").read_text().splitlines()) == summary["events"]
    return summary


def realtime_cli(out: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "rig.cli", "run", "--mode", "realtime", "--no-telemetry", "--quiet", "--out", str(out)]
        + list(args),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_ctrl_c_in_a_realtime_run_leaves_every_file_whole(tmp_path: Path, plant_fmu2: Path) -> None:
    """Interrupted while the writer thread has blocks in hand: it finishes them, then the files
    close. Before that, `kill -USR1` has it print its threads' stacks, the loop's among them, and
    it goes on running."""
    out = tmp_path / "interrupted"
    proc = realtime_cli(out, "--duration", "600")
    deadline = time.monotonic() + 120
    while not (out / "plant.csv").exists() or (out / "plant.csv").stat().st_size < 300_000:  # two blocks written
        assert time.monotonic() < deadline and proc.poll() is None, proc.stderr.read() if proc.poll() else ""
        time.sleep(0.1)
    proc.send_signal(signal.SIGUSR1)
    time.sleep(0.5)
    assert proc.poll() is None, "SIGUSR1 only prints the stacks"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Current thread" in err and "rig/loop/" in err, f"the stacks, the loop's among them:\n{err[-3000:]}"
    summary = assert_whole_record(out)
    assert summary["status"] == "interrupted" and summary["rows"] > 2000
    assert summary["realtime"]["steps"] == summary["rows"] - 1, "one row a step, and the row at t = 0"


DYING_LAW = '''
from controllers.laws.lqr import LQR


class Dies:
    """The rig's LQR for 100 samples, then an exception: the law under test died."""

    name = "dies"

    def __init__(self, model, period):
        self.lqr = LQR(model, period=period)
        self.calls = 0

    def control(self, x, ref):
        self.calls += 1
        if self.calls > 100:
            raise RuntimeError("the law under test died")
        return self.lqr.control(x, ref)
'''


def test_a_controller_that_dies_mid_realtime_run_leaves_a_readable_record(tmp_path: Path, plant_fmu2: Path) -> None:
    """The in-process node's thread dies at its 101st sample; the rig runs on to the end (the drives'
    watchdogs trip), and the record is whole."""
    law = tmp_path / "dies.py"
    law.write_text(DYING_LAW)
    out = tmp_path / "run"
    proc = realtime_cli(out, "--duration", "3", "--controller", f"{law}:Dies")
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert "the law under test died" in err, "the thread's exception is shown"
    summary = assert_whole_record(out)
    assert summary["status"] == "completed" and summary["faults"]["watchdog"] >= 1


def test_the_step_probe_names_a_collection_and_a_long_rig_call() -> None:
    """What ran in a long step: the garbage collector's pass (its callback) and a rig function
    seen on the loop thread's stack by the watcher (sampling every step from the first microsecond)."""
    probe = StepProbe(201, sample=True, threshold=0.0)
    values = [k * 1e-9 for k in range(200_000)]
    with probe:
        probe.begin(0.0)
        gc.collect()
        probe.end()
        for k in range(1, 201):  # until the watcher has looked during one of these steps
            probe.begin(k * 1e-3)
            Lateness(values).percentiles()
            probe.end()
            if any(e["ran"] for e in probe.summary(longest=k + 1)["longest"] if e["step"] > 0):
                break
    steps = {e["step"]: e for e in probe.summary(longest=201)["longest"]}
    assert any(where.startswith("gc gen 2") for where in steps[0]["ran"]), steps[0]
    seen = [where for k, e in steps.items() if k > 0 for where in e["ran"]]
    assert any("Lateness.percentiles" in where for where in seen), seen
    assert all(e["duration_us"] > 0 and e["cpu_us"] >= 0 for e in steps.values())


def test_the_absolute_pacer_never_returns_before_its_deadline() -> None:
    pace = AbsolutePacer(spin=20e-6)
    for k in range(1, 50):
        deadline = time.perf_counter() + k * 1e-4
        pace(deadline)
        assert time.perf_counter() >= deadline


# -- --rt: what the machine grants ------------------------------------------------------------------

GRANTS = {  # request -> what a child process tries, exiting 0 if the machine grants it
    "priority": "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))",
    "lock_memory": "import ctypes, sys; sys.exit(ctypes.CDLL('libc.so.6').mlockall(1 | 2 | 4) != 0)",
}


def machine_grants(request: str) -> bool:
    """Whether this machine grants `request` to a process of this user, asked by the machine itself."""
    return subprocess.run([sys.executable, "-c", GRANTS[request]], capture_output=True, check=False).returncode == 0


def locked_kb() -> int:
    return next(int(line.split()[1]) for line in Path("/proc/self/status").read_text().splitlines() if "VmLck" in line)


def test_rt_requests_are_granted_as_the_machine_decides_and_put_back() -> None:
    cpu = min(os.sched_getaffinity(0))
    before = (os.sched_getscheduler(0), os.sched_getparam(0), os.sched_getaffinity(0), gc.isenabled(), locked_kb())
    with RealtimeHygiene(RealtimeTable(priority=1, cpus=[cpu])) as rt:
        inside = (os.sched_getscheduler(0), os.sched_getaffinity(0), gc.isenabled(), locked_kb())
    after = (os.sched_getscheduler(0), os.sched_getparam(0), os.sched_getaffinity(0), gc.isenabled(), locked_kb())
    report = rt.report()
    for request in GRANTS:
        granted = machine_grants(request)
        assert (request in report["granted"]) == granted and (request in report["refused"]) != granted, report
    assert (inside[0] == os.SCHED_FIFO) == ("priority" in report["granted"])
    assert (inside[3] > 0) == ("lock_memory" in report["granted"])
    assert inside[1] == {cpu} and report["granted"]["affinity"] == [cpu]
    assert inside[2] is False and "freeze_gc" in report["granted"], "the collector is off during the run"
    assert report["granted"]["pacing"].startswith("clock_nanosleep"), "libc's clock_nanosleep is reachable here"
    assert isinstance(report["garbage_after_run"], int)
    # munlockall ends every lock of the process, a library's too (a Zenoh session locks a few
    # pages): the run's own locks are gone, and what was locked before may be unlocked with them
    assert after[:4] == before[:4] and after[4] <= before[4], "everything put back"
    assert all(isinstance(reason, str) and reason for reason in report["refused"].values())


def test_a_refused_request_is_reported_and_not_fatal(tmp_path: Path, plant_fmu2: Path) -> None:
    """A CPU the machine does not have: the affinity is refused (stderr and summary.json say why),
    the run is carried out, and the other requests are as the machine grants them."""
    out = tmp_path / "run"
    proc = realtime_cli(out, "--duration", "1", "--set", "rig.realtime={cpus=[4095]}", "--controller", "external")
    stdout, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    hygiene = json.loads((out / "summary.json").read_text())["realtime"]["hygiene"]
    assert "affinity" in hygiene["refused"] and "affinity" not in hygiene["granted"]
    assert f"wiprig: real time: affinity refused: {hygiene['refused']['affinity']}" in err
    for request in GRANTS:
        assert (request in hygiene["granted"]) == machine_grants(request), hygiene
    assert hygiene["requested"]["cpus"] == [4095]
    assert "real-time hygiene: granted" in stdout and "refused affinity" in stdout


def test_the_realtime_table_is_validated_and_rt_keeps_a_scenarios_own() -> None:
    with pytest.raises(ScenarioError, match=r"rig\.realtime\.priority"):
        load_scenario("default", ["rig.realtime={priority=0}"])
    own = load_scenario("default", ["rig.mode='realtime'", "rig.realtime={priority=10, cpus=[0]}"])
    assert with_realtime(own).rig.realtime == own.rig.realtime
    defaults = with_realtime(load_scenario("default", ["rig.mode='realtime'"])).rig.realtime
    assert defaults == RealtimeTable() and scenario_warnings(own) == []
    assert any("real-time runs only" in w for w in scenario_warnings(with_realtime(load_scenario("default"))))
    assert load_scenario("default").rig.realtime is None, "not asked for unless asked"
