"""The emulated ODrive axis behaves as the controller will find a real one.

Commands are encoded and feedback decoded with cantools straight from the DBC,
not with the rig's own codec, so these tests also catch a codec that agrees
with itself but not with the file.
"""

from __future__ import annotations

import math
import uuid

import can
import cantools
import numpy as np
import pytest

from can_dbc import DBC_DIR
from rig.devices.odrive import ODriveAxis

DBC = cantools.database.load_file(DBC_DIR / "odrive_cansimple.dbc")
WATCHDOG_TIMER_EXPIRED, ESTOP_REQUESTED, MISSING_INPUT = 0x01000000, 0x02000000, 0x40
IDLE, CLOSED_LOOP_CONTROL = 1, 8
TORQUE_CONTROL, PASSTHROUGH = 1, 1
TAU = 1e-3  # current loop time constant of the drives below


def command(name: str, node_id: int = 8, **values: float) -> can.Message:
    m = DBC.get_message_by_name(f"Axis{node_id}_{name}")
    return can.Message(arbitration_id=m.frame_id, is_extended_id=False, data=m.encode(values))


def rtr(name: str, node_id: int = 8) -> can.Message:
    m = DBC.get_message_by_name(f"Axis{node_id}_{name}")
    return can.Message(arbitration_id=m.frame_id, is_extended_id=False, is_remote_frame=True, dlc=m.length)


def decode(frame: can.Message) -> tuple[str, dict]:
    m = DBC.get_message_by_frame_id(frame.arbitration_id)
    return m.name.split("_", 1)[1], m.decode(frame.data, decode_choices=False)


def last(frames: list[can.Message], name: str) -> dict:
    found = [values for n, values in map(decode, frames) if n == name]
    assert found, f"no {name} frame"
    return found[-1]


def drive(**kw) -> ODriveAxis:
    kw = {"torque_constant": 0.5, "current_limit": 10.0, "current_time_constant": TAU, "watchdog_timeout": 0.05} | kw
    return ODriveAxis("ODrive_L", **kw)


def armed_drive(t: float = 0.0, **kw) -> ODriveAxis:
    d = drive(**kw)
    d.on_frame(command("Set_Controller_Mode", Control_Mode=TORQUE_CONTROL, Input_Mode=PASSTHROUGH), t)
    d.on_frame(command("Set_Axis_State", Axis_Requested_State=CLOSED_LOOP_CONTROL), t)
    assert d.armed
    return d


def test_refuses_torque_until_armed_in_torque_control() -> None:
    d = drive()
    d.on_frame(command("Set_Input_Torque", Input_Torque=1.0), 0.0)
    d.update(0.01, 0.0, 0.0)
    assert d.torque == 0.0 and not d.armed  # starts IDLE
    d.on_frame(command("Set_Axis_State", Axis_Requested_State=CLOSED_LOOP_CONTROL), 0.01)
    d.on_frame(command("Set_Input_Torque", Input_Torque=1.0), 0.01)
    d.update(0.02, 0.0, 0.0)
    assert d.armed and d.torque == 0.0  # armed, but still in ODrive's default POSITION_CONTROL
    d.on_frame(command("Set_Controller_Mode", Control_Mode=TORQUE_CONTROL, Input_Mode=PASSTHROUGH), 0.02)
    d.on_frame(command("Set_Input_Torque", Input_Torque=1.0), 0.02)
    d.update(0.03, 0.0, 0.0)
    assert d.torque == pytest.approx(1.0, abs=1e-3)
    assert [e[1] for e in d.events] == ["armed", "mode"]


def test_first_order_current_loop_reaches_63_percent_after_one_time_constant() -> None:
    d = armed_drive()
    d.on_frame(command("Set_Input_Torque", Input_Torque=2.0), 0.0)
    d.update(TAU, 0.0, 0.0)
    assert d.torque == pytest.approx(2.0 * (1 - math.exp(-1)), rel=1e-6)
    d.update(5 * TAU, 0.0, 0.0)
    assert d.torque == pytest.approx(2.0 * (1 - math.exp(-5)), rel=1e-6)
    torques = last(d.on_frame(rtr("Get_Torques"), 5 * TAU), "Get_Torques")
    iq = last(d.on_frame(rtr("Get_Iq"), 5 * TAU), "Get_Iq")
    assert torques["Torque_Target"] == pytest.approx(2.0)
    assert torques["Torque_Estimate"] == pytest.approx(d.torque, rel=1e-6)
    assert iq["Iq_Setpoint"] == pytest.approx(2.0 / 0.5) and iq["Iq_Measured"] == pytest.approx(
        d.torque / 0.5, rel=1e-6
    )


def test_lag_is_independent_of_how_often_the_drive_is_updated() -> None:
    coarse, fine = armed_drive(), armed_drive()
    for d in (coarse, fine):
        d.on_frame(command("Set_Input_Torque", Input_Torque=3.0), 0.0)
    coarse.update(0.002, 0.0, 0.0)
    for t in np.linspace(0.0001, 0.002, 20):
        fine.update(float(t), 0.0, 0.0)
    assert coarse.torque == pytest.approx(fine.torque, rel=1e-9)


def test_torque_is_clamped_to_current_limit_times_torque_constant() -> None:
    d = armed_drive()
    d.on_frame(command("Set_Limits", Velocity_Limit=10.0, Current_Limit=4.0), 0.0)
    assert d.torque_limit == pytest.approx(2.0)
    d.on_frame(command("Set_Input_Torque", Input_Torque=100.0), 0.0)
    d.update(0.02, 0.0, 0.0)
    assert d.torque == pytest.approx(2.0, rel=1e-6)
    d.on_frame(command("Set_Input_Torque", Input_Torque=-math.inf), 0.02)
    d.update(0.04, 0.0, 0.0)
    assert d.torque == pytest.approx(-2.0, rel=1e-6) and d.armed
    assert last(d.on_frame(rtr("Get_Torques"), 0.04), "Get_Torques")["Torque_Target"] == pytest.approx(-2.0)
    assert d.counters["torque_clamped"] == 2


def test_nan_torque_is_rejected_and_disarms_with_missing_input() -> None:
    d = armed_drive()
    d.on_frame(command("Set_Input_Torque", Input_Torque=1.0), 0.0)
    d.update(0.01, 0.0, 0.0)
    d.on_frame(command("Set_Input_Torque", Input_Torque=math.nan), 0.01)
    assert not d.armed and d.torque == 0.0
    assert d.active_errors & MISSING_INPUT and d.disarm_reason & MISSING_INPUT
    assert d.input_torque == 1.0 and d.counters["torque_rejected"] == 1


def test_watchdog_drops_to_idle_after_the_timeout_and_clear_errors_recovers() -> None:
    d = armed_drive()
    d.on_frame(command("Set_Input_Torque", Input_Torque=1.0), 0.0)
    d.update(0.049, 0.0, 0.0)
    assert d.armed and d.torque > 0.99
    d.on_frame(rtr("Get_Iq"), 0.049)  # polling does not feed the watchdog
    frames = d.update(0.2, 0.0, 0.0)
    assert not d.armed and d.torque == 0.0
    assert d.events[-1][:2] == (pytest.approx(0.05), "watchdog")
    errors = last(frames, "Get_Error")
    assert errors["Active_Errors"] & WATCHDOG_TIMER_EXPIRED and errors["Disarm_Reason"] & WATCHDOG_TIMER_EXPIRED
    heartbeat = last(frames, "Heartbeat")
    assert heartbeat["Axis_State"] == IDLE and heartbeat["Axis_Error"] & WATCHDOG_TIMER_EXPIRED
    d.on_frame(command("Set_Axis_State", Axis_Requested_State=CLOSED_LOOP_CONTROL), 0.2)
    assert not d.armed and d.events[-1][1] == "arm_refused"  # the error is latched
    d.on_frame(command("Clear_Errors", Identify=0), 0.21)
    d.on_frame(command("Set_Input_Torque", Input_Torque=0.5), 0.21)
    d.on_frame(command("Set_Axis_State", Axis_Requested_State=CLOSED_LOOP_CONTROL), 0.21)
    d.update(0.25, 0.0, 0.0)
    assert d.armed and d.torque == pytest.approx(0.5, rel=1e-6)
    assert last(d.on_frame(rtr("Heartbeat"), 0.25), "Heartbeat")["Axis_Error"] == 0


def test_torque_commands_keep_the_watchdog_fed() -> None:
    d = armed_drive()
    for k in range(100):
        t = k * 0.005
        d.on_frame(command("Set_Input_Torque", Input_Torque=0.2), t)
        d.update(t + 0.004, 0.0, 0.0)
    assert d.armed and d.counters["watchdog"] == 0


def test_estop_disarms_with_estop_requested() -> None:
    d = armed_drive()
    d.on_frame(command("Set_Input_Torque", Input_Torque=1.0), 0.0)
    d.update(0.01, 0.0, 0.0)
    d.on_frame(command("Estop"), 0.01)
    assert not d.armed and d.torque == 0.0
    assert d.active_errors & ESTOP_REQUESTED and d.events[-1][1] == "estop"
    heartbeat = last(d.on_frame(rtr("Heartbeat"), 0.02), "Heartbeat")
    assert heartbeat["Axis_State"] == IDLE and heartbeat["Axis_Error"] & ESTOP_REQUESTED


def test_rtr_polls_of_every_get_frame_are_answered_at_once() -> None:
    d = drive()
    for name in ("Heartbeat", "Get_Error", "Get_Encoder_Estimates", "Get_Iq", "Get_Bus_Voltage_Current", "Get_Torques"):
        answer = d.on_frame(rtr(name), 0.123)
        assert len(answer) == 1 and answer[0].timestamp == 0.123 and not answer[0].is_remote_frame
        assert decode(answer[0])[0] == name
    assert d.on_frame(rtr("Set_Input_Torque"), 0.2) == []  # not a frame the drive sends
    assert d.on_frame(rtr("Heartbeat", node_id=9), 0.2) == []  # the other drive's
    empty = can.Message(arbitration_id=DBC.get_message_by_name("Axis8_Get_Iq").frame_id, is_extended_id=False, data=b"")
    assert decode(d.on_frame(empty, 0.3)[0])[0] == "Get_Iq"  # a DLC 0 data frame polls too
    assert d.counters["rtr_answered"] == 7


def test_feedback_runs_on_the_drives_own_timer() -> None:
    d = drive(phase=0.0013, periods={"Get_Iq": 0.004, "Get_Torques": None})
    stamps: dict[str, list[float]] = {}
    t = 0.0
    rng = np.random.default_rng(3)
    while t < 0.5:  # the controller's ticks are irregular; the drive's are not
        t += float(rng.uniform(0.0005, 0.003))
        for frame in d.update(t, 0.0, 0.0):
            assert frame.timestamp <= t
            stamps.setdefault(decode(frame)[0], []).append(frame.timestamp)
    for name, period in (
        ("Get_Encoder_Estimates", 0.005),
        ("Get_Iq", 0.004),
        ("Heartbeat", 0.1),
        ("Get_Bus_Voltage_Current", 0.1),
    ):
        assert stamps[name][0] == pytest.approx(0.0013)
        assert np.diff(stamps[name]) == pytest.approx(period)
    assert "Get_Torques" not in stamps


def test_clock_drift_stretches_the_drives_periods() -> None:
    d = drive(clock_drift_ppm=100.0)
    stamps = [f.timestamp for f in d.update(1.0, 0.0, 0.0) if decode(f)[0] == "Get_Encoder_Estimates"]
    assert np.diff(stamps) == pytest.approx(0.005 * (1 + 100e-6), rel=1e-9)


def test_encoder_quantisation_step_is_one_count() -> None:
    cpr = 8192
    d = drive(counts_per_rev=cpr)
    positions, truths = [], []
    for k in range(4000):
        phi = -0.3 + k * 1e-4  # rad, finer than a count (7.7e-4 rad)
        positions.append(last(d.on_frame(rtr("Get_Encoder_Estimates"), 0.0), "Get_Encoder_Estimates")["Pos_Estimate"])
        d.update(0.0, phi, 0.0)
        truths.append(phi / math.tau)
    positions, truths = np.array(positions[1:]), np.array(truths[:-1])
    counts = positions * cpr
    assert np.array_equal(counts, np.round(counts))  # whole counts only
    assert set(np.unique(np.diff(counts))) == {0.0, 1.0}  # a slow sweep steps one count at a time
    assert np.all((truths - positions >= 0) & (truths - positions < 1 / cpr))  # a counter floors


def test_encoder_velocity_and_mirrored_motor() -> None:
    d = drive(velocity_window=0.005, direction=-1)
    frames = d.update(0.0, 2.0, 3.0)  # rad, rad/s: the wheel turns forward
    estimate = last(frames, "Get_Encoder_Estimates")
    assert estimate["Pos_Estimate"] == pytest.approx(-2.0 / math.tau, abs=1 / 8192)
    assert estimate["Vel_Estimate"] == pytest.approx(-3.0 / math.tau, abs=1 / (8192 * 0.005))
    d = armed_drive(direction=-1)
    d.on_frame(command("Set_Input_Torque", Input_Torque=1.0), 0.0)
    d.update(0.02, 0.0, 0.0)
    assert d.torque == pytest.approx(-1.0, rel=1e-6)  # motor forward = wheel backward


def test_encoder_frames_sample_the_wheel_at_their_own_time() -> None:
    d = drive(phase=0.001)
    frames = d.update(0.006, 1.0, 10.0)  # the encoder frames fell due at 1 ms and 6 ms
    positions = [values["Pos_Estimate"] for name, values in map(decode, frames) if name == "Get_Encoder_Estimates"]
    expected = [(1.0 - 10.0 * (0.006 - tk)) / math.tau for tk in (0.001, 0.006)]
    assert positions == pytest.approx(expected, abs=1 / 8192)


def test_bus_current_is_power_over_bus_voltage() -> None:
    d = armed_drive(bus_voltage=48.0)
    d.on_frame(command("Set_Input_Torque", Input_Torque=2.0), 0.0)
    d.update(0.02, 0.0, 5.0)
    bus = last(d.on_frame(rtr("Get_Bus_Voltage_Current"), 0.02), "Get_Bus_Voltage_Current")
    assert bus["Bus_Voltage"] == 48.0
    assert bus["Bus_Current"] == pytest.approx(d.torque * 5.0 / 48.0, rel=1e-6)


def test_drive_over_a_python_can_virtual_bus() -> None:
    """Controller and drive talk through python-can, the drive answering its RTR polls."""
    channel = f"odrive-{uuid.uuid4()}"
    controller = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    drive_side = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    try:
        d = ODriveAxis("ODrive_R", torque_constant=0.5, current_time_constant=TAU)
        for msg in (
            command("Set_Controller_Mode", node_id=9, Control_Mode=TORQUE_CONTROL, Input_Mode=PASSTHROUGH),
            command("Set_Axis_State", node_id=9, Axis_Requested_State=CLOSED_LOOP_CONTROL),
            command("Set_Input_Torque", node_id=9, Input_Torque=1.5),
            rtr("Get_Torques", node_id=9),
        ):
            controller.send(msg)
            received = drive_side.recv(timeout=1.0)
            for answer in d.on_frame(received, 0.0):
                drive_side.send(answer)
        for frame in d.update(0.02, 0.0, 0.0):
            drive_side.send(frame)
        replies = []
        while (msg := controller.recv(timeout=0.1)) is not None:
            replies.append(msg)
        assert DBC.get_message_by_frame_id(replies[0].arbitration_id).name == "Axis9_Get_Torques"
        assert decode(replies[0])[1]["Torque_Target"] == pytest.approx(1.5)
        assert last(replies, "Get_Torques")["Torque_Estimate"] == pytest.approx(1.5, rel=1e-6)
        assert last(replies, "Heartbeat")["Axis_State"] == CLOSED_LOOP_CONTROL
    finally:
        controller.shutdown()
        drive_side.shutdown()


def test_unknown_periods_and_nodes_are_refused() -> None:
    with pytest.raises(ValueError, match="sends no frames"):
        drive(periods={"Set_Input_Torque": 0.01})
    with pytest.raises(ValueError, match="node 'ODrive_X'"):
        ODriveAxis("ODrive_X")
