"""What only a real kernel's vcan0 shows, kept short: on a host without CAN these run in an
emulated qemu guest (tests/test_vcan_hil.py), where every Python process start and every
simulated second is expensive, so each test starts as few processes as it can.

- the rig in this process and the controller node in its own (`python -m controllers`), in
  lockstep and in real time, with a third process logging the bus (python-can's logger): one
  node and one logger for both runs, on CiA 402 drives (`drives.profile = "cia402"`: the node
  drives them with canopen's master side, NMT, SYNC and PDOs across processes; the ODrive
  path across processes is the README's vcan blocks, tests/vcan/test_readme_vcan.py). The
  node runs a user's law given by its file, outside
  the repository (tests/user_law.py). One law is enough here: the transport does not depend on
  it; each law's node starting as a process is checked on the host
  (tests/test_vcan_hil.py::test_each_law_starts_as_a_node_process), each law's closed loop on
  the virtual bus by its own tests.
- the SocketCAN specifics: kernel receive filters, RTR polls, error frames, an interface-down
  episode.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from collections import Counter
from pathlib import Path

import can
import cantools
import pytest
from user_law import write_law

from can_dbc import DBC_DIR
from can_dbc.bus import open_bus
from rig.loop.run import run_scenario
from rig.scenario import load_scenario, scenario_to_toml
from rig.testing.plugin import start_controller

pytestmark = pytest.mark.vcan

VCAN = ["bus.interface='socketcan'", "bus.channel='vcan0'", "rig.telemetry=false"]
# The guest's measured slowdown (scripts/vcan-run; 1 on a host with vcan): waits scale with it.
SLOWDOWN = max(1.0, float(os.environ.get("VCAN_RUN_SLOWDOWN") or 1))
RUN_S = 1.0  # simulated seconds of each cross-process run: about 2 800 frames on the bus


def third_process_logger(path: Path) -> subprocess.Popen:
    """python-can's own logger, as a user would run it; ready once it says it is connected."""
    proc = subprocess.Popen(
        [sys.executable, "-u", "-m", "can.logger", "-i", "socketcan", "-c", "vcan0", "-f", str(path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    for line in proc.stdout:
        if line.startswith("Can Logger"):
            return proc
    raise AssertionError(f"python-can's logger did not start (exit {proc.wait()})")


def stop(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=60 * SLOWDOWN)
    except subprocess.TimeoutExpired:
        proc.kill()


def frames(path: Path) -> Counter:
    return Counter((m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(path)) if not m.is_error_frame)


def test_rig_and_controller_in_separate_processes_over_vcan0(tmp_path):
    overrides = [*VCAN, f"rig.duration={RUN_S}", "drives.profile='cia402'"]
    resolved = tmp_path / "scenario.toml"  # read by the node itself: no second start-up of the rig
    resolved.write_text(scenario_to_toml(load_scenario("default", overrides)))
    node_cmd = [
        sys.executable,
        "-m",
        "controllers",
        "--controller",
        write_law(tmp_path),
        "--scenario",
        str(resolved),
        "--stale-timeout",
        "60",
    ]
    node = start_controller(node_cmd)
    log = tmp_path / "third-process.blf"
    results = {}
    try:
        logger = third_process_logger(log)
        try:
            for mode in ("lockstep", "realtime"):
                s = load_scenario("default", [*overrides, f"rig.mode='{mode}'", "rig.overrun='skip'"])
                results[mode] = run_scenario(s, controller="external", out=tmp_path / mode, report=False)
        finally:
            stop(logger)
    finally:
        node.terminate()
        node.wait(timeout=30 * SLOWDOWN)
    for mode, r in results.items():
        assert r.completed, (mode, r.summary)
        # Lockstep answers every one of the 200 samples; in real time an emulated guest on a busy
        # host starves both processes, and what must hold is only that commands flowed (there the
        # starved node's SYNC comes late and the drive faults on its SYNC watchdog, as it should).
        # The drive counts the RPDOs it took (in NMT OPERATIONAL, after the node started it).
        counters = r.summary["drives"]["L"]["counters"]
        assert counters.get("rpdo", 0) > (50 if mode == "lockstep" else 10), (
            f"{mode}: commands came over vcan0: {counters}, rig counters {r.summary['rig_counters']}"
        )
        assert mode != "lockstep" or counters.get("arms", 0) >= 1, f"OPERATION ENABLED over vcan0: {counters}"
        assert r.summary["rig_counters"].get("unknown_id_frames", 0) == 0, f"{mode}: own frames are not received back"
    lockstep = results["lockstep"].summary
    assert not lockstep["metrics"]["fell"], "the controller keeps the robot up across processes"
    assert lockstep["rig_counters"].get("lockstep_timeouts", 0) <= 1
    realtime = results["realtime"].summary["realtime"]
    assert realtime["steps"] > 0 and "p99_us" in realtime
    # A third process saw the same bus, for both runs. Every socket on vcan0 has its own receive
    # buffer, and in an emulated guest a process starved of CPU loses frames from it (as on a
    # real, overloaded host): the rig's records and the logger's log then each miss a few. What
    # must hold: the frames both saw are byte for byte the same frames, and each saw most of the
    # other's.
    recorded = sum((frames(r.folder / "bus.blf") for r in results.values()), Counter())
    logged = frames(log)
    common = (recorded & logged).total()
    assert min(recorded.total(), logged.total()) > 1000, "both saw the runs"
    assert common >= 0.8 * min(recorded.total(), logged.total()), (common, recorded.total(), logged.total())


def test_socketcan_filters_rtr_error_frames_and_an_interface_down_episode(tmp_path):
    db = cantools.database.Database()
    for f in sorted(DBC_DIR.glob("*.dbc")):
        db.add_dbc_file(f)
    s = load_scenario("default", [*VCAN, "rig.duration=2"])
    encoder = db.get_message_by_name("Axis8_Get_Encoder_Estimates").frame_id
    # kernel receive filter: only the IDs asked for come through
    with open_bus(s.bus, receive_ids=[encoder]) as filtered, open_bus(s.bus) as sender:
        sender.send(can.Message(arbitration_id=0x321, data=b"\x01", is_extended_id=False))
        sender.send(can.Message(arbitration_id=encoder, data=bytes(8), is_extended_id=False))
        got = filtered.recv(timeout=1.0 * SLOWDOWN)
        assert got is not None and got.arbitration_id == encoder
        assert filtered.recv(timeout=0.2) is None

    # The disturbances follow the run's progress, not the wall clock (the run's pace differs a
    # lot between a host and an emulated guest): they start once the rig's encoder frames flow
    # and are done within a few hundred encoder frames, long before the run's 2 s (400 frames
    # a drive) are over.
    poller = open_bus(s.bus, receive_ids=[encoder])
    stop_poll = threading.Event()
    disturbed = threading.Event()

    def wait_frames(n: int) -> bool:
        seen = 0
        while seen < n and not stop_poll.is_set():
            seen += poller.recv(timeout=0.1) is not None
        return seen >= n

    def poll_and_disturb() -> None:
        if not wait_frames(40):  # 0.2 s of simulated time: the run is underway
            return
        for _ in range(5):  # RTR polls of a drive's feedback, as a diagnostic tool would send
            poller.send(can.Message(arbitration_id=encoder, is_remote_frame=True, dlc=8, is_extended_id=False))
            wait_frames(2)
        poller.send(can.Message(arbitration_id=0x004, is_error_frame=True, dlc=8, data=bytes(8)))  # CAN_ERR_CRTL
        subprocess.run(["ip", "link", "set", "vcan0", "down"], check=True)
        stop_poll.wait(0.2)
        subprocess.run(["ip", "link", "set", "vcan0", "up"], check=True)
        disturbed.set()

    thread = threading.Thread(target=poll_and_disturb, daemon=True)
    log = tmp_path / "third.blf"
    logger = third_process_logger(log)
    thread.start()
    try:
        r = run_scenario(s, out=tmp_path / "run", report=False)  # in-process node, but on its own vcan0 socket
    finally:
        stop_poll.set()
        thread.join()
        poller.shutdown()
        stop(logger)
    assert disturbed.is_set(), "the disturbances were made while the run went on"
    assert r.completed, r.summary
    counters = r.summary["drives"]["L"]["counters"]
    assert counters.get("rtr_answered", 0) >= 1, "RTR polls are answered"
    rig = r.summary["rig_counters"]
    assert rig.get("bus_send_errors", 0) + rig.get("bus_recv_errors", 0) > 0, "the interface went down"
    events = (r.folder / "events.jsonl").read_text()
    assert '"bus_error"' in events and '"bus_recovered"' in events
    assert rig.get("error_frames", 0) >= 1 or r.summary["metrics"]["bus"]["error_frames"] >= 1, "error frame counted"
    remote = [m for m in can.LogReader(str(log)) if m.is_remote_frame and m.arbitration_id == encoder]
    assert len(remote) >= 1
