"""Faults on the whole rig: the real FMU, the DBC, python-can virtual buses, the controller node,
run through run_scenario. Each test asserts what the fault does to the robot, judged from the
plant's own outputs (plant.csv) and the bus log decoded with cantools, not from the rig's figures.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterator
from pathlib import Path

import can
import numpy as np
import pytest
from can.io import blf
from test_rig import decode_log, read_plant
from test_rig_telemetry import collect, plain_session

from rig.faults import format_fault
from rig.faults.bus import CAN_ERR_BUSOFF, CAN_ERR_CRTL, CAN_ERR_PROT, CAN_ERR_RESTARTED
from rig.loop.run import RunResult, run_scenario
from rig.scenario import Scenario, load_scenario, with_faults
from rig.telemetry import TelemetryConfig
from rig.tools.fault_matrix import fault_set

IDLE, CLOSED_LOOP = 1, 8
BASE_PORT = 27547  # away from the other telemetry tests' ports


def run(
    tmp_path: Path, name: str, overrides: list[str], faults: list[str] = (), scenario: str = "default"
) -> RunResult:
    s = with_faults(load_scenario(scenario, ["rig.telemetry=false", *overrides]), list(faults))
    result = run_scenario(s, out=tmp_path / name, report=False)
    assert result.completed, result.summary
    return result


def velocity_error_rms(result: RunResult, after: float) -> float:
    """RMS of v - v_ref after `after`, from plant.csv and the scenario's reference."""
    p = read_plant(result.folder)
    s = load_scenario(result.folder / "scenario.toml")
    late = p["time"] >= after
    ref = np.array([s.reference_at(t).v for t in p["time"][late]])
    return float(np.sqrt(np.mean((p["v"][late] - ref) ** 2)))


def events(result: RunResult) -> list[dict]:
    return [json.loads(line) for line in (result.folder / "events.jsonl").read_text().splitlines()]


# -- a. encoder frames lost ----------------------------------------------------------------------


def test_losing_encoder_frames_keeps_the_robot_up_and_tracking_degrades_only_when_most_are_lost(tmp_path, plant_fmu2):
    """LQR, the default scenario, encoder frames of both drives dropped from 2 s (the drive-off).

    Half of them lost: the controller's wheel speed is at most a few frames (5 ms each) older,
    against a velocity loop of about 1 Hz bandwidth, so tracking barely changes: the velocity
    error RMS moves by ~0.3 % either way, the sign depending on which frames the seed drops
    (fault_seed 0: 0.15 % better; 1-3: 0.16-0.33 % worse). Nine in ten lost (one frame in ~50 ms):
    clearly worse (1.7-2.9 % over seeds 0-3). The robot stays up in every case."""
    overrides = ["rig.duration=8"]
    base = run(tmp_path, "none", overrides)
    half = run(tmp_path, "half", overrides, ["drop:Get_Encoder_Estimates:p=0.5:t=2"])
    most = run(tmp_path, "most", overrides, ["drop:Get_Encoder_Estimates:p=0.9:t=2"])

    def encoder_frames(r: RunResult) -> int:
        _, frames = decode_log(r.folder)
        return sum(1 for t, name, _ in frames if name.endswith("_Get_Encoder_Estimates") and t >= 2.0)

    n = encoder_frames(base)
    assert n == pytest.approx(2 * 200 * 6, abs=4)
    for r, p in ((half, 0.5), (most, 0.9)):
        kept = encoder_frames(r)
        assert abs(kept - n * (1 - p)) < 4 * math.sqrt(n * p * (1 - p)), (p, kept, n)
        plant = read_plant(r.folder)
        assert not plant["fallen"].any() and np.max(np.abs(plant["alpha"])) < 0.1
    rms = {name: velocity_error_rms(r, after=2.0) for name, r in (("none", base), ("half", half), ("most", most))}
    assert abs(rms["half"] / rms["none"] - 1) < 0.01, rms
    assert rms["most"] > 1.01 * rms["none"], rms


# -- b. 300 ms bus-off ---------------------------------------------------------------------------


def test_a_300_ms_bus_off_trips_both_watchdogs_and_the_controller_re_arms(tmp_path, plant_fmu2):
    """LQR at 0.5 m/s, the rig's interface bus-off over [3.0, 3.3) s, the drives' watchdog 100 ms.

    The controller's last command before the bus-off is at 2.995 s; without commands both drives
    trip at 3.095 s and put out no torque. The controller meanwhile sees no IMU sample (stale
    input, 3 periods) and stops sending; the first sample after the bus-off re-arms both drives
    in the same step (Clear_Errors, Set_Controller_Mode, Set_Axis_State CLOSED_LOOP), so the
    Heartbeats on the bus never show IDLE: the ones due at 3.1 and 3.2 s fell in the bus-off. The
    IDLE shows as the wheels' zero torque and the drives' watchdog events. About 0.2 s without
    torque tips the body a little further; the robot does not fall."""
    r = run(tmp_path, "bus_off", ["rig.duration=6"], ["bus_off:t=3+0.3"])
    _db, frames = decode_log(r.folder)
    in_window = [(t, name) for t, name, _ in frames if 3.0 < t < 3.3]
    assert in_window == [], f"frames in the bus-off: {in_window[:5]}"
    errors = [(m.timestamp, m.arbitration_id) for m in can.BLFReader(str(r.folder / "bus.blf")) if m.is_error_frame]
    assert [t for t, _ in errors] == pytest.approx([3.0, 3.3])
    assert errors[0][1] & (CAN_ERR_BUSOFF | CAN_ERR_PROT | CAN_ERR_CRTL) == CAN_ERR_BUSOFF | CAN_ERR_PROT | CAN_ERR_CRTL
    assert errors[1][1] == CAN_ERR_RESTARTED | CAN_ERR_CRTL

    assert r.summary["faults"]["watchdog"] == 2
    trips = [(e["time"], e["source"]) for e in events(r) if e["name"] == "watchdog"]
    last_command = max(t for t, name, _ in frames if name == "Axis8_Set_Input_Torque" and t < 3.0)
    assert last_command == pytest.approx(2.995)
    assert sorted(trips) == [(pytest.approx(last_command + 0.1, abs=1e-3), side) for side in ("ODrive_L", "ODrive_R")]

    plant = read_plant(r.folder)
    t = plant["time"]
    idle = (t > trips[0][0] + 0.002) & (t < 3.3)
    assert idle.sum() > 150 and np.all(plant["tau_L"][idle] == 0.0) and np.all(plant["tau_R"][idle] == 0.0)

    for axis in (8, 9):  # the re-arm, decoded from the bus
        arm = [(t, v) for t, name, v in frames if name == f"Axis{axis}_Set_Axis_State" and t >= 3.3]
        assert arm and arm[0][0] == pytest.approx(3.3) and arm[0][1]["Axis_Requested_State"] == CLOSED_LOOP
        beats = [(t, v) for t, name, v in frames if name == f"Axis{axis}_Heartbeat" and t >= 3.3]
        assert beats[0][0] < 3.3 + 0.1 + 1e-3
        assert all(v["Axis_State"] == CLOSED_LOOP and v["Axis_Error"] == 0 for _, v in beats)
        torques = [t for t, name, _ in frames if name == f"Axis{axis}_Set_Input_Torque" and t >= 3.3]
        assert torques[0] == pytest.approx(3.3) and len(torques) > 0.9 * 200 * 2.7
    back = t > 3.31
    assert np.count_nonzero(plant["tau_L"][back]) > 0.99 * back.sum(), "the drives take torque again"
    assert not plant["fallen"].any()
    before = np.max(np.abs(plant["alpha"][(t > 2.0) & (t < 3.0)]))
    assert before < np.max(np.abs(plant["alpha"][(t >= 3.0) & (t < 4.0)])) < 0.2, "tipped further, caught"


# -- c. ice in a turn, and the friction-aware governor --------------------------------------------

ICE_TURN = [
    "rig.duration=6",
    "disturbance=[]",
    "controller.name='li-zhang'",
    "plant.v_0=1.5",
    "reference.v=1.5",
    "reference.steps=[{t = 1.0, omega = 1.0}, {t = 3.0, omega = 0.0}]",
]
LI_ZHANG_200HZ = "Kp = [200.0, 30.0], Lambda1 = [5.0, 1.0], boundary_layer = 0.2"


def test_ice_in_a_turn_slips_and_the_friction_governor_prevents_it(tmp_path, plant_fmu2):
    """Li & Zhang (its 200 Hz tuning) at 1.5 m/s (the law leaves the forward speed alone), turning
    at 1 rad/s over [1, 3) s; ice (mu 0.1 / 0.08) from 1.5 to 4 s. On mu 0.8 the turn needs ~0.2
    of the friction cone; on ice it needs ~16 N of lateral force against ~10 N: the wheels slide.
    The governor, set for the ice (mu 0.1), holds the commanded turn rate within 0.8 of that cone."""
    ice = "ice:mu_static=0.1:mu_kinetic=0.08:t=1.5-4"
    free = run(tmp_path, "free", [*ICE_TURN, f"controller.params={{{LI_ZHANG_200HZ}}}"], [ice])
    governed = run(
        tmp_path,
        "governed",
        [*ICE_TURN, (f"controller.params={{{LI_ZHANG_200HZ}, friction_governor = {{mu = 0.1, margin = 0.8}}}}")],
        [ice],
    )
    p_free, p_gov = read_plant(free.folder), read_plant(governed.folder)
    t = p_free["time"]
    dt = np.diff(t, prepend=0.0)
    slip_time = {name: float(np.sum(dt * (p["slipping"] > 0.5))) for name, p in (("free", p_free), ("governed", p_gov))}
    assert not p_free["slipping"][t < 1.5].any(), "no slip on the dry ground"
    slips = [e for e in events(free) if e["name"] == "slip_start"]
    assert slips and all(1.5 <= e["time"] < 4.0 for e in slips), "the slips start on the ice"
    assert slip_time["free"] > 1.0
    gov_slips = [e for e in events(governed) if e["name"] == "slip_start"]
    assert len(gov_slips) <= len(slips) and slip_time["governed"] < 0.1 * slip_time["free"], slip_time
    assert not p_free["fallen"].any() and not p_gov["fallen"].any()
    assert free.summary["metrics"]["slip"]["events"] == len(slips) >= 1


# -- 3. every fault's events in summary.json, the telemetry, events.jsonl and the bus log ---------


class MarkerReader(can.BLFReader):
    """python-can's BLF reader yields the frames; this one yields the global markers (time, text)."""

    def _parse_data(self, data: bytes) -> Iterator[tuple[float, str]]:  # type: ignore[override]
        base, v1 = blf.OBJ_HEADER_BASE_STRUCT, blf.OBJ_HEADER_V1_STRUCT
        pos = 0
        while True:
            self._pos = pos
            try:
                pos = data.index(b"LOBJ", pos, pos + 8)
            except ValueError:
                return
            self._pos = pos
            if pos + base.size + v1.size > len(data):
                return
            _, header_size, _, obj_size, obj_type = base.unpack_from(data, pos)
            if pos + obj_size > len(data):
                return
            if obj_type == blf.GLOBAL_MARKER:
                flags, _, _, stamp = v1.unpack_from(data, pos + base.size)
                body = pos + header_size
                *_, group_length, _, _ = blf.GLOBAL_MARKER_STRUCT.unpack_from(data, body)
                start = body + blf.GLOBAL_MARKER_STRUCT.size
                factor = 1e-5 if flags == blf.TIME_TEN_MICS else 1e-9
                yield stamp * factor + self.start_timestamp, data[start : start + group_length].decode("ascii")
            pos += obj_size


@pytest.mark.xdist_group("zenoh")  # a real-time Zenoh subscriber process: with the other Zenoh tests
def test_every_standard_fault_is_in_summary_events_telemetry_and_the_bus_log(tmp_path, plant_fmu2):
    """All 27 standard faults of ODrive drives in one 6 s LQR run (they start at 3 s; whether the
    robot stays up does not matter here), telemetry on a loopback peer seen by a plain Zenoh subscriber."""
    faults = fault_set(profile="odrive")
    assert len(faults) == 27
    doc = load_scenario("default", ["rig.duration=6"]).model_dump()
    doc["fault"] = [f.model_dump() for f in faults]
    s = Scenario.model_validate(doc)
    port = BASE_PORT
    with plain_session(listen=[f"tcp/127.0.0.1:{port}"]) as sub:
        samples = collect(sub, "faults1")
        r = run_scenario(
            s,
            out=tmp_path / "all",
            report=False,
            rig_id="faults1",
            telemetry=TelemetryConfig(listen=[f"tcp/127.0.0.1:{port + 1}"], connect=[f"tcp/127.0.0.1:{port}"]),
        )
        assert r.completed, r.summary
        time.sleep(0.5)
    telemetry = [(p["t"], p["source"], p["name"], p["details"]) for k, p in samples if k.endswith("/events")]
    logged = [(e["time"], e["source"], e["name"], e["details"]) for e in events(r)]
    markers = list(MarkerReader(str(r.folder / "bus.blf")))
    assert sorted(telemetry, key=str) == sorted(logged, key=str), "nothing lost over Zenoh, bursts included"
    summary = {
        entry["fault"]: entry for entry in json.loads((r.folder / "summary.json").read_text())["faults"]["injected"]
    }
    assert list(summary) == [format_fault(f) for f in faults]
    for f in faults:
        label = format_fault(f)
        expected = (
            [(f.t_start, "fault_start")]
            if f.end == f.t_start
            else [(f.t_start, "fault_start"), (min(f.end, 6.0), "fault_end")]
        )
        sources = (
            {"bus"}
            if f.kind in ("babble", "bus_off", "interface_down") or hasattr(f, "message")
            else {"ODrive_L", "ODrive_R"}
            if getattr(f, "drive", None) == "both"
            else {f"ODrive_{f.drive}"}
            if hasattr(f, "drive")
            else {"MTi"}
            if f.kind.startswith("imu_")
            else {"plant"}
        )
        for t, name in expected:
            want = {(source, name) for source in sources}
            for where, seen in (("events.jsonl", logged), ("telemetry", telemetry)):
                got = {
                    (e[1], e[2])
                    for e in seen
                    if e[3].get("fault") == label and e[2] == name and e[0] == pytest.approx(t)
                }
                assert got == want, (where, label, name)
            got = {
                (e["source"], e["name"])
                for e in summary[label]["events"]
                if e["name"] == name and e["time"] == pytest.approx(t)
            }
            assert got == want, ("summary.json", label, name)
            texts = [
                text for ts, text in markers if f"fault={label} " in text + " " and ts == pytest.approx(t, abs=1e-3)
            ]
            assert {tuple(text.split(" ")[:2]) for text in texts} >= want, ("bus.blf", label, name, texts)
    bus_off = format_fault(next(f for f in faults if f.kind == "bus_off"))
    status = [e[3]["status"] for e in telemetry if e[2] == "can_status" and e[3]["fault"] == bus_off]
    assert status == ["ERROR_PASSIVE", "BUS_OFF", "ERROR_ACTIVE"]
    assert [e[3]["error_code"] for e in telemetry if e[2] == "can_bus_error"] == ["BIT_ERROR"]
    errors = [m for m in can.BLFReader(str(r.folder / "bus.blf")) if m.is_error_frame]
    assert [(round(m.timestamp, 6), m.arbitration_id & CAN_ERR_BUSOFF) for m in errors] == [
        (3.0, CAN_ERR_BUSOFF),
        (3.3, 0),
    ], "bus-off's two error frames, and none for the interface that is down"
    assert any(text.startswith("bus can_status") and "status=BUS_OFF" in text for _, text in markers)
