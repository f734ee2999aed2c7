"""The MIT mini-cheetah profile: the frame's packing (can_dbc.mit), the emulated motor's torque
law and modes (rig.devices.mit), its scenario fields, and the default scenario balanced by LQR
through it, with the bus log decoded and compared with the plant."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import can
import numpy as np
import pytest
from profile_runs import balanced_default_run

from can_dbc.codec import Frame
from can_dbc.errors import FrameError
from can_dbc.mit import (
    SPECIAL_FRAMES,
    MitCommand,
    MitRanges,
    pack_command,
    pack_reply,
    special,
    unpack_command,
    unpack_reply,
)
from rig.devices.mit import MOTOR_MODE, REST, MitDrive
from rig.errors import ScenarioError
from rig.loop.run import run_scenario
from rig.plant.fmu import INPUTS, Plant
from rig.record.reader import read_csv
from rig.scenario import load_scenario, with_faults

AK80_9 = MitRanges()
DM4310 = MitRanges(p_max=12.5, v_max=30.0, kp_max=500.0, kd_max=5.0, t_max=10.0)  # Damiao's defaults


# -- the frame ------------------------------------------------------------------------------------


@pytest.mark.parametrize("r", [AK80_9, DM4310])
def test_command_round_trips_exactly_at_the_range_edges(r: MitRanges) -> None:
    for p, v, kp, kd, t in itertools.product(
        (-r.p_max, r.p_max), (-r.v_max, r.v_max), (0.0, r.kp_max), (0.0, r.kd_max), (-r.t_max, r.t_max)
    ):
        c = MitCommand(p, v, kp, kd, t)
        data = pack_command(c, r)
        if special(data):  # every field at its top: the protocol cannot tell it from a special frame
            continue
        back = unpack_command(data, r)
        for name in ("p_des", "v_des", "kp", "kd", "t_ff"):
            assert getattr(back, name) == pytest.approx(getattr(c, name), abs=1e-12), name


@pytest.mark.parametrize("r", [AK80_9, DM4310])
def test_reply_round_trips_at_the_edges_and_within_half_a_step_between(r: MitRanges) -> None:
    for p, v, t in itertools.product((-r.p_max, r.p_max), (-r.v_max, r.v_max), (-r.t_max, r.t_max)):
        back = unpack_reply(pack_reply(7, p, v, t, r), r)
        assert (back.motor_id, back.p, back.v, back.t) == pytest.approx((7, p, v, t), abs=1e-12)
    rng = np.random.default_rng(1)
    for p, v, t in rng.uniform(-1, 1, (200, 3)) * (r.p_max, r.v_max, r.t_max):
        back = unpack_reply(pack_reply(1, p, v, t, r), r)
        assert abs(back.p - p) <= r.p_max / 65535 + 1e-12
        assert abs(back.v - v) <= r.v_max / 4095 + 1e-12
        assert abs(back.t - t) <= r.t_max / 4095 + 1e-12


def test_known_frames_decode_to_known_values() -> None:
    c = unpack_command(bytes.fromhex("FFFF000FFF000FFF"), AK80_9)
    assert (c.p_des, c.v_des, c.kp, c.kd, c.t_ff) == pytest.approx((12.5, -50.0, 500.0, 0.0, 18.0))
    reply = unpack_reply(bytes.fromhex("01FFFFFFF000"), AK80_9)
    assert (reply.motor_id, reply.p, reply.v, reply.t) == pytest.approx((1, 12.5, 50.0, -18.0))
    # zero falls between two steps, and is sent as the upper one (to the nearest, half to even)
    assert pack_command(MitCommand(), AK80_9).hex().upper() == "8000800000000800"


def test_values_beyond_the_range_are_clamped_and_bad_frames_refused() -> None:
    c = unpack_command(pack_command(MitCommand(p_des=99, v_des=-99, kp=-1, kd=9, t_ff=-99), AK80_9), AK80_9)
    assert (c.p_des, c.v_des, c.kp, c.kd, c.t_ff) == pytest.approx((12.5, -50.0, 0.0, 5.0, -18.0))
    assert [special(SPECIAL_FRAMES[k]) for k in ("enter", "exit", "zero")] == ["enter", "exit", "zero"]
    with pytest.raises(FrameError, match="MIT command: payload is 6 bytes"):
        unpack_command(bytes(6), AK80_9)
    with pytest.raises(FrameError, match="MIT reply: payload is 8 bytes"):
        unpack_reply(bytes(8), AK80_9)
    with pytest.raises(FrameError, match="t_max must be positive"):
        MitRanges(t_max=0.0)


# -- the emulated motor --------------------------------------------------------------------------


def _motor(**kwargs: object) -> MitDrive:
    return MitDrive("MIT_L", motor_id=1, master_id=0, **kwargs)  # type: ignore[arg-type]


def _send(d: MitDrive, data: bytes, t: float) -> list[can.Message]:
    return d.on_frame(Frame.of(t, d.motor_id, data), t)


def test_torque_law_is_the_pd_law_on_the_drives_own_encoder_over_a_grid() -> None:
    r = AK80_9
    d = _motor(current_limit=100.0, torque_constant=1.0, watchdog_timeout=None, loop_period=1e-4)
    _send(d, SPECIAL_FRAMES["enter"], 0.0)
    t = 0.0
    for p_des, kp, kd, t_ff, phi, phi_dot in itertools.product(
        (-2.0, 0.7), (0.0, 3.0, 40.0), (0.0, 0.8), (-1.5, 0.0, 2.0), (-1.0, 0.3), (-4.0, 6.0)
    ):
        t += 1e-3
        data = pack_command(MitCommand(p_des=p_des, v_des=1.0, kp=kp, kd=kd, t_ff=t_ff), r)
        c = unpack_command(data, r)  # what the motor got: the quantised values
        _send(d, data, t)
        t += 1e-3
        d.update(t, phi, phi_dot)
        p = math.floor(phi * d.counts_per_rev / math.tau) * math.tau / d.counts_per_rev
        expected = c.kp * (c.p_des - p) + c.kd * (c.v_des - phi_dot) + c.t_ff
        assert d.torque == pytest.approx(min(max(expected, -r.t_max), r.t_max), abs=1e-9)


def test_modes_zero_watchdog_and_replies() -> None:
    d = _motor(watchdog_timeout=0.1)
    d.update(0.0, 1.0, 0.0)
    (reply,) = _send(d, pack_command(MitCommand(t_ff=5.0), AK80_9), 0.0)
    assert reply.arbitration_id == 0 and len(reply.data) == 6
    assert d.state == REST and d.torque == 0.0  # at rest: answers, gives no torque
    assert unpack_reply(reply.data, AK80_9).p == pytest.approx(1.0, abs=1e-3)
    _send(d, SPECIAL_FRAMES["zero"], 0.001)
    (reply,) = _send(d, SPECIAL_FRAMES["enter"], 0.002)
    assert d.state == MOTOR_MODE and unpack_reply(reply.data, AK80_9).p == pytest.approx(0.0, abs=1e-3)
    _send(d, pack_command(MitCommand(t_ff=5.0), AK80_9), 0.003)
    d.update(0.004, 1.0, 0.0)
    assert d.torque == pytest.approx(5.0, abs=0.01)
    d.update(0.2, 1.0, 0.0)  # no command for 0.197 s: the watchdog zeroes the command
    assert d.counters["watchdog"] == 1 and d.torque == pytest.approx(0.0) and d.armed
    _send(d, pack_command(MitCommand(t_ff=-3.0), AK80_9), 0.21)
    d.update(0.211, 1.0, 0.0)
    assert d.torque == pytest.approx(-3.0, abs=0.01)
    (reply,) = _send(d, SPECIAL_FRAMES["exit"], 0.22)
    assert d.state == REST and d.torque == 0.0 and unpack_reply(reply.data, AK80_9).t == pytest.approx(0.0, abs=0.01)
    assert _send(d, bytes(6), 0.23) == [] and d.counters["malformed"] == 1


def test_reported_position_wraps_over_the_field() -> None:
    d = _motor()
    d.update(0.0, 12.0, 0.0)
    (reply,) = _send(d, SPECIAL_FRAMES["zero"], 0.0)
    d.update(0.01, 12.0 + 13.0, 0.0)  # 13 rad on: past p_max = 12.5
    (reply,) = _send(d, pack_command(MitCommand(), AK80_9), 0.01)
    assert unpack_reply(reply.data, AK80_9).p == pytest.approx(13.0 - 25.0, abs=1e-3)


def _spring(kp: float, kd: float, p_des: float = 0.3, duration: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
    """Both wheels held by MIT-mode motors at p_des on the real plant FMU, its body pitch made
    too stiff to tilt (so the wheels' angle relative to it is their own): (times, phi_L)."""
    plant = Plant()
    plant.setup({"I_body_pitch": 1e4})
    drives = [MitDrive(f"MIT_{s}", motor_id=i, master_id=0, watchdog_timeout=None) for s, i in (("L", 1), ("R", 2))]
    for d in drives:
        _send(d, SPECIAL_FRAMES["enter"], 0.0)
        _send(d, pack_command(MitCommand(p_des=p_des, kp=kp, kd=kd), d.ranges), 0.0)
    times, phi = [], []
    try:
        for _ in range(round(duration / 1e-3)):
            y = dict(zip(plant.real_outputs, plant.real_values()))
            for d, s in zip(drives, "LR"):
                d.update(plant.time, y[f"phi_{s}"], y[f"phi_dot_{s}"])
            times.append(plant.time)
            phi.append(y["phi_L"])
            plant.set_inputs([drives[0].torque, drives[1].torque, *[0.0] * (len(INPUTS) - 2)])
            plant.step(1e-3)
    finally:
        plant.close()
    return np.array(times), np.array(phi)


def _peaks(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    d = np.diff(np.sign(np.diff(x)))
    return t[1:-1][d < 0]


def test_kp_and_kd_act_as_a_spring_and_a_damper_on_the_plants_wheel(built_fmus: None) -> None:
    t, soft = _spring(5.0, 0.0)
    _, stiff = _spring(20.0, 0.0)
    _, damped = _spring(20.0, 3.0)
    p_des = unpack_command(pack_command(MitCommand(p_des=0.3), AK80_9), AK80_9).p_des
    # undamped from rest: the wheel swings to twice the set point and back, and 4x the stiffness halves the period
    assert stiff.max() == pytest.approx(2 * p_des, rel=0.03)
    period_soft, period_stiff = 2 * _peaks(t, soft)[0], _peaks(t, stiff)[1] - _peaks(t, stiff)[0]
    assert period_soft / period_stiff == pytest.approx(2.0, rel=0.03)
    # the damper takes the swing out and the wheel settles at the set point
    assert damped.max() < 0.75 * stiff.max()
    late = t > 3.0
    assert np.abs(damped[late] - p_des).max() < 0.2 * np.abs(stiff[late] - p_des).max()


# -- the scenario, and a whole run ------------------------------------------------------------------


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["drives.profile=cheetah"], "drives.profile: unknown profile 'cheetah'; one of"),
        (["drives.profile=mit", "drives.mit.node_R=1"], "drives.mit.node_R: CAN ID 1 is also node_L"),
        (["drives.profile=mit", "drives.mit.master_id=2"], "drives.mit.master_id: CAN ID 2 is also node_R"),
        (["drives.profile=mit", "drives.mit.node_L=33"], "drives.mit.node_L: CAN ID 33 is the IMU's Quaternion"),
        (["drives.mit.t_max=10"], "drives.mit: only for profile 'mit', not 'odrive'"),
        (["drives.profile=mit", 'fault=[{kind="estop"}]'], "fault.0.kind: estop faults need drives.profile 'odrive'"),
    ],
)
def test_bad_profile_fields_are_one_line_errors_naming_the_field(overrides: list[str], message: str) -> None:
    with pytest.raises(ScenarioError, match=message.replace("(", r"\(")):
        load_scenario("default", overrides)


def test_default_scenario_balances_and_tracks_on_mit_and_the_bus_log_agrees_with_the_plant(
    built_fmus: None, tmp_path: Path
) -> None:
    scenario, s = balanced_default_run("mit", tmp_path / "run")
    assert s["drives"]["L"]["armed"] and s["drives"]["L"]["counters"]["command"] >= 0.99 * 200 * 60

    plant = read_csv(tmp_path / "run" / "plant.csv", ["time", "tau_L", "phi_L"])
    r, m = MitRanges(), scenario.drives.mit
    checked = 0
    with can.BLFReader(tmp_path / "run" / "bus.blf") as log:
        for msg in log:
            if msg.arbitration_id != m.master_id or msg.is_error_frame or len(msg.data) != 6:
                continue
            reply = unpack_reply(msg.data, r)
            if reply.motor_id != m.node_L:
                continue
            k = int(np.searchsorted(plant["time"], msg.timestamp - 1e-9))  # the row at the reply's time
            wrapped = (plant["phi_L"][k] + r.p_max) % (2 * r.p_max) - r.p_max
            assert reply.p == pytest.approx(wrapped, abs=2 * math.tau / m.counts_per_rev + r.p_max / 65535)
            assert reply.t == pytest.approx(plant["tau_L"][k], abs=r.t_max / 4095 + 1e-9)
            checked += 1
    assert checked >= 0.99 * 200 * 60


def test_a_silent_mit_motor_stops_replying_and_its_watchdog_zeroes_its_command(
    built_fmus: None, tmp_path: Path
) -> None:
    scenario = with_faults(
        load_scenario("default", ["drives.profile=mit", "rig.telemetry=false", "rig.duration=5"]),
        ["silent:L:t=3-3.3", "current_limit:R:limit=2:t=1-5"],
    )
    result = run_scenario(scenario, out=tmp_path / "run", report=False)
    assert result.summary["drives"]["L"]["counters"]["watchdog"] == 1  # 0.1 s after its last command
    replies = []
    with can.BLFReader(tmp_path / "run" / "bus.blf") as log:
        for msg in log:
            if msg.arbitration_id == scenario.drives.mit.master_id and len(msg.data) == 6:
                replies.append((msg.timestamp, unpack_reply(msg.data, AK80_9)))
    left = [t for t, r in replies if r.motor_id == 1]
    assert not [t for t in left if 3.0 <= t < 3.3] and [t for t in left if t >= 3.3]
    assert max(abs(r.t) for t, r in replies if r.motor_id == 2 and t > 1.01) <= 1.0 + AK80_9.t_max / 4095
    events = [json.loads(line) for line in (tmp_path / "run" / "events.jsonl").read_text().splitlines()]
    (trip,) = [e["time"] for e in events if e["source"] == "MIT_L" and e["name"] == "watchdog"]
    assert trip == pytest.approx(max(t for t in left if t < 3.0) + 0.1, abs=0.0051)
