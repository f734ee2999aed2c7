"""The rig end to end on the in-process bus: frames against the plant, balancing, watchdog,
arming, determinism, real time, and bad input. Every run is a real run: the FMU, the
DBC, the emulated devices, python-can buses, the controller node decoding frames."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from can_dbc import DBC_DIR
from can_dbc.bus import open_bus
from rig.loop.master import Master
from rig.loop.run import run_scenario
from rig.record.metrics import Metrics
from rig.record.writer import RunRecord
from rig.scenario import load_scenario, with_faults

pytestmark = pytest.mark.xdist_group("rig-default-run")  # one worker: the minute-long default_run is made once

TAU = 2 * math.pi


def read_plant(folder: Path) -> dict[str, np.ndarray]:
    data = np.genfromtxt(folder / "plant.csv", delimiter=",", names=True)
    return {n: data[n] for n in data.dtype.names}


def decode_log(folder: Path) -> tuple[cantools.database.Database, list[tuple[float, str, dict]]]:
    """The bus log decoded with cantools and the project's DBC files, nothing of the rig's own."""
    db = cantools.database.Database()
    for f in sorted(DBC_DIR.glob("*.dbc")):
        db.add_dbc_file(f)
    frames = []
    for msg in can.BLFReader(str(folder / "bus.blf")):
        if msg.is_remote_frame or msg.is_error_frame:
            continue
        m = db.get_message_by_frame_id(msg.arbitration_id)
        frames.append((msg.timestamp, m.name, m.decode(msg.data, decode_choices=False)))
    return db, frames


@pytest.fixture(scope="module")
def default_run(tmp_path_factory, plant_fmu2) -> Path:
    out = tmp_path_factory.mktemp("rig") / "default"
    result = run_scenario(load_scenario("default", ["rig.duration=60"]), out=out, report=False)
    assert result.completed, result.summary
    return out


def test_bus_log_periods_follow_the_dbc_and_values_follow_the_plant(default_run):
    db, frames = decode_log(default_run)
    plant = read_plant(default_run)
    t_plant = plant["time"]
    by_name: dict[str, list[tuple[float, dict]]] = {}
    for t, name, values in frames:
        by_name.setdefault(name, []).append((t, values))
    cyclic = [m for m in db.messages if m.cycle_time]
    assert len(cyclic) >= 20
    for m in cyclic:
        times = np.array([t for t, _ in by_name[m.name]])
        period = np.median(np.diff(times))
        assert period == pytest.approx(m.cycle_time / 1000, rel=0.02), m.name

    def at(name: str, t: float) -> float:
        return float(np.interp(t, t_plant, plant[name]))

    # encoders: turns relative to the body, quantised to 1/8192 turn (floor), drive clock off the grid
    for side, axis in (("L", 8), ("R", 9)):
        for t, v in by_name[f"Axis{axis}_Get_Encoder_Estimates"][::50]:
            slack = abs(at(f"phi_dot_{side}", t)) * 1e-3 / TAU  # one plant step of motion
            assert v["Pos_Estimate"] == pytest.approx(at(f"phi_{side}", t) / TAU, abs=1 / 8192 + slack + 1e-9)
    # IMU: truth with 1 % noise-to-signal and the DBC's quantisation (samples on the 5 ms grid)
    for t, v in by_name["RateOfTurn"][::20]:
        assert v["GyrY"] == pytest.approx(at("alpha_dot", t), abs=0.05 * abs(at("alpha_dot", t)) + 2**-9)
    for t, v in by_name["EulerAngles"][::20]:
        assert math.radians(v["Pitch"]) == pytest.approx(at("alpha", t), abs=0.05 * abs(at("alpha", t)) + 2e-3)
        assert math.radians(v["Yaw"]) == pytest.approx(at("theta", t), abs=0.05 * abs(at("theta", t)) + 2e-3)
    for t, v in by_name["Acceleration"][::20]:
        assert v["AccZ"] == pytest.approx(at("acc_z", t), rel=0.05, abs=2**-8)
    # the torque each drive reports is the one the plant receives: the drive's current loop at the
    # frame's own time t, between the plant's inputs of the steps around t (row k + 1: step k's input)
    for side, axis in (("L", 8), ("R", 9)):
        for t, v in by_name[f"Axis{axis}_Get_Torques"][::20]:
            k = math.ceil(t / 1e-3 - 1e-6)
            around = plant[f"tau_{side}"][k : k + 2]
            assert around.min() - 1e-5 <= v["Torque_Estimate"] <= around.max() + 1e-5, (t, v, around)


def test_default_scenario_balances_and_tracks_for_a_minute(default_run):
    s = json.loads((default_run / "summary.json").read_text())
    m = s["metrics"]
    assert s["status"] == "completed" and s["sim_time"] == pytest.approx(60.0)
    assert not m["fell"]
    assert m["tilt"]["max"] < 0.1, "even through the drive-off at 2 s"
    plant = read_plant(default_run)
    assert np.max(np.abs(plant["alpha"][plant["time"] > 5.0])) < 0.03
    scenario = load_scenario(default_run / "scenario.toml")
    late = plant["time"] > 10.0  # settled after the drive-off at 2 s
    ref = np.array([scenario.reference_at(t) for t in plant["time"][late]])
    v_err = plant["v"][late] - ref[:, 1]
    heading_err = plant["theta"][late] - ref[:, 2]
    assert np.sqrt(np.mean(v_err**2)) < 0.05 and np.max(np.abs(heading_err)) < 0.05
    assert np.ptp(plant["theta"]) > 1.5, "the robot turned"
    assert m["bus"]["load_worst"] <= 0.5


def test_tilt_step_is_recovered(tmp_path, plant_fmu2):
    s = load_scenario(
        "default",
        ["rig.duration=6", "reference.steps=[]", "disturbance=[]", "reference.tilt_step={t = 1.0, alpha = 0.05}"],
    )
    r = run_scenario(s, out=tmp_path / "tilt", report=False)
    plant = read_plant(r.folder)
    after = plant["time"] > 1.0
    assert np.max(np.abs(plant["alpha"][after])) > 0.05, "the push must tilt the body"
    assert not r.summary["metrics"]["fell"]
    assert np.max(np.abs(plant["alpha"][plant["time"] > 4.0])) < 0.02, "recovered within 3 s"


def test_watchdog_drops_the_drives_to_idle_and_the_robot_falls_when_commands_stop(tmp_path, plant_fmu2):
    s = load_scenario("default", ["rig.duration=8", "controller.stop_sending_at=3.0"])
    r = run_scenario(s, out=tmp_path / "watchdog", report=False)
    assert r.completed, "a fall is a result, not a failed run"
    assert r.summary["metrics"]["fell"] and r.summary["metrics"]["fall_time"] > 3.0
    assert r.summary["faults"]["watchdog"] == 2
    db, frames = decode_log(r.folder)
    idle = db.get_message_by_name("Axis8_Heartbeat").get_signal_by_name("Axis_State").choices
    idle_value = next(k for k, v in idle.items() if str(v) == "IDLE")
    watchdog_bit = 0x01000000
    beats = [(t, v) for t, n, v in frames if n == "Axis8_Heartbeat" and t > 3.0]
    first_idle = next(t for t, v in beats if v["Axis_State"] == idle_value)
    assert first_idle - 3.0 <= 0.1 + 0.1 + 0.005, "IDLE within the watchdog timeout plus one heartbeat"
    assert all(v["Axis_Error"] & watchdog_bit for t, v in beats if t >= first_idle)
    torques = [t for t, n, v in frames if n.endswith("Set_Input_Torque")]
    assert max(torques) < 3.0 + 0.01
    plant = read_plant(r.folder)
    assert np.all(plant["tau_L"][plant["time"] > first_idle + 0.01] == 0.0)


def external_node(bus: can.BusABC, stop: threading.Event, arm: bool, torque: float, junk: bool = False) -> None:
    """A stand-in device under test on the bus: answers every IMU sample with torque commands,
    optionally without arming first, optionally with malformed frames mixed in."""
    db = cantools.database.Database()
    for f in sorted(DBC_DIR.glob("*.dbc")):
        db.add_dbc_file(f)
    msg = db.get_message_by_name
    accel = msg("Acceleration").frame_id
    armed = False
    while not stop.is_set():
        rx = bus.recv(timeout=0.05)
        if rx is None or rx.arbitration_id != accel:
            continue
        if arm and not armed:  # on the first sample: the rig is there to hear it
            armed = True
            for axis in (8, 9):
                for name, values in (
                    ("Clear_Errors", {"Identify": 0}),
                    ("Set_Controller_Mode", {"Control_Mode": 1, "Input_Mode": 1}),
                    ("Set_Axis_State", {"Axis_Requested_State": 8}),
                ):
                    m = msg(f"Axis{axis}_{name}")
                    bus.send(can.Message(arbitration_id=m.frame_id, data=m.encode(values), is_extended_id=False))
        if junk:
            bus.send(can.Message(arbitration_id=0x7A1, data=b"\x01\x02", is_extended_id=False))  # unknown ID
            bus.send(
                can.Message(
                    arbitration_id=msg("Axis8_Set_Input_Torque").frame_id, data=b"\x00\x00", is_extended_id=False
                )
            )  # wrong DLC
        for axis, value in ((8, torque), (9, float("nan") if junk else torque)):
            m = msg(f"Axis{axis}_Set_Input_Torque")
            bus.send(
                can.Message(arbitration_id=m.frame_id, data=m.encode({"Input_Torque": value}), is_extended_id=False)
            )


def run_with_external(tmp_path: Path, name: str, overrides: list[str], **node_kw) -> tuple[dict, Path]:
    s = load_scenario("default", ["controller.name='external'", "bus.channel='ext'", *overrides])
    bus = open_bus(s.bus, simulated_time=True)
    stop = threading.Event()
    thread = threading.Thread(target=external_node, args=(bus, stop), kwargs=node_kw, daemon=True)
    thread.start()
    try:
        r = run_scenario(s, out=tmp_path / name, report=False)
    finally:
        stop.set()
        thread.join()
        bus.shutdown()
    return r.summary, r.folder


def test_drives_refuse_torque_until_armed(tmp_path, plant_fmu2):
    summary, folder = run_with_external(tmp_path, "unarmed", ["rig.duration=0.5"], arm=False, torque=2.0)
    plant = read_plant(folder)
    assert summary["drives"]["L"]["counters"]["Set_Input_Torque"] > 50, "the commands reached the drive"
    assert np.all(plant["tau_L"] == 0.0) and np.all(plant["tau_R"] == 0.0)
    summary, folder = run_with_external(tmp_path, "armed", ["rig.duration=0.5"], arm=True, torque=2.0)
    plant = read_plant(folder)
    assert plant["tau_L"][-1] == pytest.approx(2.0, rel=1e-6), "armed, the same command drives the wheel"


def test_bad_frames_are_counted_and_the_run_completes(tmp_path, plant_fmu2):
    summary, folder = run_with_external(tmp_path, "junk", ["rig.duration=0.5"], arm=True, torque=1e9, junk=True)
    assert summary["status"] == "completed"
    assert summary["rig_counters"]["unknown_id_frames"] > 50
    left, right = summary["drives"]["L"]["counters"], summary["drives"]["R"]["counters"]
    assert left["malformed"] > 50, "wrong DLC refused and counted"
    assert right["torque_rejected"] >= 1, "NaN refused (and the drive disarmed, as ODrive does)"
    assert left["torque_clamped"] > 50, "a huge torque clamped to the limit"
    plant = read_plant(folder)
    limit = 40.0 * 0.5  # current limit x torque constant
    assert np.max(np.abs(plant["tau_L"])) <= limit + 1e-9 and np.all(plant["tau_R"] == 0.0)


def test_same_seed_same_run(tmp_path, plant_fmu2):
    s = load_scenario("default", ["rig.duration=5", "rig.seed=7"])
    a = run_scenario(s, out=tmp_path / "a", report=False)
    b = run_scenario(s, out=tmp_path / "b", report=False)
    assert (a.folder / "plant.csv").read_bytes() == (b.folder / "plant.csv").read_bytes()
    frames = [
        [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in can.BLFReader(str(r.folder / "bus.blf"))]
        for r in (a, b)
    ]
    assert frames[0] == frames[1] and len(frames[0]) > 10_000
    wall_clock = {"wall_time", "real_time_factor", "started_utc", "folder", "telemetry"}
    sa, sb = ({k: v for k, v in r.summary.items() if k not in wall_clock} for r in (a, b))
    assert sa == sb
    c = run_scenario(load_scenario("default", ["rig.duration=5", "rig.seed=8"]), out=tmp_path / "c", report=False)
    assert (c.folder / "plant.csv").read_bytes() != (a.folder / "plant.csv").read_bytes(), "the seed matters"


def test_the_in_process_buses_give_byte_identical_records(tmp_path, plant_fmu2):
    """The rig's `inproc` bus (the default) and python-can's `virtual`, same seed: the same record,
    byte for byte, with faults that change, delay, hold, reorder and duplicate frames both ways.
    A third bus on the channel sees the controller's frames as it sent them (stamped 0.0): on
    `inproc` every receiver holds the same frame object, so a rig that changed a frame it received
    (its arrival time, a fault) instead of making a new one would show here."""
    faults = [
        "delay:Set_Input_Torque:delay=0.002:jitter=0.001:t=0.5-1.5",
        "reorder:Set_Input_Torque:count=20:t=1",
        "reorder:Axis8_Get_Encoder_Estimates:swap=any:count=20:t=1",
        "duplicate:Axis8_Get_Encoder_Estimates:copies=2:count=5:t=1.5",
        "bitflip:Get_Iq:p=0.2:t=2-2.5",
    ]
    db = cantools.database.Database()
    for f in sorted(DBC_DIR.glob("*.dbc")):
        db.add_dbc_file(f)
    torque_ids = {m.frame_id for m in db.messages if m.name.endswith("Set_Input_Torque")}
    folders = {}
    for interface in ("inproc", "virtual"):
        overrides = ["rig.duration=3", "rig.seed=7", "rig.telemetry=false", f"bus.interface={interface!r}"]
        s = with_faults(load_scenario("default", [*overrides, "bus.channel='identical'"]), faults)
        with open_bus(s.bus) as sniffer:
            r = run_scenario(s, out=tmp_path / interface, report=False)
            commands = [m.timestamp for m in iter(lambda: sniffer.recv(0.0), None) if m.arbitration_id in torque_ids]
        assert r.completed and r.summary["faults"], r.summary
        assert len(commands) > 1000 and set(commands) == {0.0}, interface
        folders[interface] = r.folder
    for name in ("plant.csv", "bus.blf", "controller.csv", "events.jsonl"):
        assert (folders["inproc"] / name).read_bytes() == (folders["virtual"] / name).read_bytes(), name


def test_realtime_mode_holds_its_step_rate(tmp_path, plant_fmu2):
    s = load_scenario("default", ["rig.mode='realtime'", "rig.duration=10"])
    r = run_scenario(s, out=tmp_path / "rt", report=False)
    rt = r.summary["realtime"]
    assert r.completed and not r.summary["metrics"]["fell"]
    assert rt["steps"] == 10_000 and rt["skipped_steps"] == 0
    assert {"p50_us", "p99_us", "max_us", "overruns"} <= rt.keys()
    assert r.summary["real_time_factor"] == pytest.approx(1.0, abs=0.05)


def test_a_bus_that_disappears_ends_the_run_with_a_complete_record(tmp_path, plant_fmu2):
    s = load_scenario("default", ["rig.duration=600", "rig.telemetry=false"])
    rig_bus = open_bus(s.bus, simulated_time=True)
    node_bus = open_bus(s.bus, simulated_time=True)
    from rig.loop.run import controller_node

    metrics = Metrics(bitrate=s.bus.bitrate)
    rig = Master(s, rig_bus, metrics, node=controller_node(s, node_bus))
    record = RunRecord(tmp_path / "gone", s, rig.columns, metrics=metrics)
    threading.Timer(0.3, rig_bus.shutdown).start()
    from rig.loop.master import BusLost

    with pytest.raises(BusLost, match="CAN bus failed"):
        rig.run(record)
    summary = record.close({**rig.summary(), "status": "bus_lost"})
    rig.close()
    node_bus.shutdown()
    counters = summary["rig_counters"]
    assert counters.get("bus_send_errors", 0) + counters.get("bus_recv_errors", 0) >= 50
    plant = read_plant(tmp_path / "gone")
    assert 0 < plant["time"][-1] < 600
    assert json.loads((tmp_path / "gone" / "summary.json").read_text())["status"] == "bus_lost"
    list(can.BLFReader(str(tmp_path / "gone" / "bus.blf")))  # readable


def test_ctrl_c_leaves_a_readable_record(tmp_path, plant_fmu2):
    out = tmp_path / "interrupted"
    proc = subprocess.Popen(
        [sys.executable, "-m", "rig.cli", "run", "--duration", "600", "--out", str(out), "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 60
    while not (out / "plant.csv").exists() or (out / "plant.csv").stat().st_size < 100_000:
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    plant = read_plant(out)
    assert plant["time"][-1] > 0.1
    assert len(list(can.BLFReader(str(out / "bus.blf")))) > 100
    assert (out / "report.png").stat().st_size > 1000
