"""Cross-process HIL over a real kernel's vcan0: the rig in this process, the controller node in
its own (`python -m controllers`), a third process logging the bus with python-can's logger;
and the SocketCAN specifics: kernel filters, RTR polls, error frames, an interface-down episode."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import can
import cantools
import pytest

from can_dbc import DBC_DIR
from can_dbc.bus import open_bus
from rig.loop.run import run_scenario
from rig.scenario import load_scenario
from rig.testing.plugin import start_controller

pytestmark = pytest.mark.vcan

VCAN = ["bus.interface='socketcan'", "bus.channel='vcan0'", "rig.telemetry=false"]
# Each controller on a scenario it is built for (the papers' laws carry their own tuning there).
CASES = {"lqr": "default", "pid": "default", "li-zhang": "li-zhang-2010", "dao": "dao-2019"}


def third_process_logger(path: Path) -> subprocess.Popen:
    """python-can's own logger, as a user would run it; ready once it says it is connected."""
    proc = subprocess.Popen([sys.executable, "-u", "-m", "can.logger", "-i", "socketcan", "-c", "vcan0", "-f", str(path)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)  # fmt: skip
    for line in proc.stdout:
        if line.startswith("Can Logger"):
            return proc
    raise AssertionError(f"python-can's logger did not start (exit {proc.wait()})")


def stop(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()


def frames(path: Path) -> Counter:
    return Counter((m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(path)) if not m.is_error_frame)


@pytest.mark.parametrize("controller", sorted(CASES))
def test_rig_and_controller_in_separate_processes_over_vcan0(controller, tmp_path):
    scenario = CASES[controller]
    overrides = [*VCAN, "rig.duration=1.5"]
    node = start_controller([sys.executable, "-m", "controllers", "--controller", controller, "--scenario", scenario,
                             "--interface", "socketcan", "--channel", "vcan0", "--stale-timeout", "60",
                             *sum((["--set", o] for o in overrides), [])])  # fmt: skip
    try:
        for mode in ("lockstep", "realtime"):
            log = tmp_path / f"{mode}-third-process.blf"
            logger = third_process_logger(log)
            try:
                s = load_scenario(scenario, [*overrides, f"rig.mode='{mode}'", "rig.overrun='skip'"])
                r = run_scenario(s, controller="external", out=tmp_path / mode)
            finally:
                stop(logger)
            assert r.completed, r.summary
            drives = r.summary["drives"]
            # Lockstep answers every one of the 300 samples; in real time an emulated guest on a busy
            # host starves both processes, and what must hold is only that commands flowed.
            commands = drives["L"]["counters"].get("Set_Input_Torque", 0)
            assert commands > (50 if mode == "lockstep" else 10), \
                f"{mode}: commands came over vcan0: {commands}, rig counters {r.summary['rig_counters']}"
            assert r.summary["rig_counters"].get("unknown_id_frames", 0) == 0, "own frames are not received back"
            if mode == "lockstep":
                assert not r.summary["metrics"]["fell"], f"{controller} keeps the robot up across processes"
                assert r.summary["rig_counters"].get("lockstep_timeouts", 0) <= 1
            else:
                assert r.summary["realtime"]["steps"] > 0 and "p99_us" in r.summary["realtime"]
            # A third process saw the same bus. Every socket on vcan0 has its own receive buffer,
            # and in an emulated guest a process starved of CPU loses frames from it (as on a
            # real, overloaded host): the rig's record and the logger's log then each miss a few.
            # What must hold: the frames both saw are byte for byte the same frames, and each saw
            # most of the other's.
            recorded, logged = frames(r.folder / "bus.blf"), frames(log)
            common = (recorded & logged).total()
            assert min(recorded.total(), logged.total()) > 1000, "both saw the run"
            assert common >= 0.8 * min(recorded.total(), logged.total()), (common, recorded.total(), logged.total())
    finally:
        node.terminate()
        node.wait(timeout=30)


def test_socketcan_filters_rtr_error_frames_and_an_interface_down_episode(tmp_path):
    db = cantools.database.Database()
    for f in sorted(DBC_DIR.glob("*.dbc")):
        db.add_dbc_file(f)
    s = load_scenario("default", [*VCAN, "rig.duration=4"])
    encoder = db.get_message_by_name("Axis8_Get_Encoder_Estimates").frame_id
    # kernel receive filter: only the IDs asked for come through
    with open_bus(s.bus, receive_ids=[encoder]) as filtered, open_bus(s.bus) as sender:
        sender.send(can.Message(arbitration_id=0x321, data=b"\x01", is_extended_id=False))
        sender.send(can.Message(arbitration_id=encoder, data=bytes(8), is_extended_id=False))
        got = filtered.recv(timeout=1.0)
        assert got is not None and got.arbitration_id == encoder
        assert filtered.recv(timeout=0.2) is None

    poller = open_bus(s.bus)
    stop_poll = threading.Event()

    def poll_and_disturb() -> None:
        time.sleep(0.5)
        for _ in range(5):  # RTR polls of a drive's feedback, as a diagnostic tool would send
            poller.send(can.Message(arbitration_id=encoder, is_remote_frame=True, dlc=8, is_extended_id=False))
            time.sleep(0.05)
        poller.send(can.Message(arbitration_id=0x004, is_error_frame=True, dlc=8, data=bytes(8)))  # CAN_ERR_CRTL
        subprocess.run(["ip", "link", "set", "vcan0", "down"], check=True)
        time.sleep(0.3)
        subprocess.run(["ip", "link", "set", "vcan0", "up"], check=True)
        stop_poll.wait()

    thread = threading.Thread(target=poll_and_disturb, daemon=True)
    log = tmp_path / "third.blf"
    logger = third_process_logger(log)
    thread.start()
    try:
        r = run_scenario(s, out=tmp_path / "run")  # in-process node, but on its own vcan0 socket
    finally:
        stop_poll.set()
        thread.join()
        poller.shutdown()
        stop(logger)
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
