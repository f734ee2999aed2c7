"""Fault injection at the injector level, in a loop that calls its hooks in the master's order.

The devices are the rig's (two ODrive axes, the Xsens MTi), the controller is the real
ControllerNode runtime with a trivial law, and every frame crosses real python-can virtual
buses in both directions. Frames are decoded with cantools straight from the DBC files, so a
fault is judged by what a controller would see on the bus.
"""

from __future__ import annotations

import heapq
import itertools
import math
import re
import uuid

import can
import cantools
import numpy as np
import pytest

from can_dbc import DBC_DIR
from can_dbc.timing import frame_bits
from controllers.node import ControllerNode
from rig.devices.odrive import ODriveAxis
from rig.devices.xsens import XsensMTi
from rig.faults import FaultError, FaultInjector, format_fault, parse_fault
from rig.faults.base import KINDS
from rig.faults.bus import CAN_ERR_BUSOFF, CAN_ERR_CRTL_ACTIVE, CAN_ERR_PROT, CAN_ERR_RESTARTED
from rig.faults.frames import Drop
from rig.plant.fmu import Plant
from rig.record.metrics import Metrics

DB = cantools.database.Database()
for _f in sorted(DBC_DIR.glob("*.dbc")):
    DB.add_dbc_file(_f)
ID = {m.name: m.frame_id for m in DB.messages}
ENC_L, ENC_R = ID["Axis8_Get_Encoder_Estimates"], ID["Axis9_Get_Encoder_Estimates"]
TORQUE_L, TORQUE_R = ID["Axis8_Set_Input_Torque"], ID["Axis9_Set_Input_Torque"]
STEP = 1e-3
WHEEL_RATE = math.pi  # rad/s: 0.5 rev/s, so every encoder frame carries a new position
DC_BUS_UNDER_VOLTAGE, WATCHDOG_TIMER_EXPIRED, ESTOP_REQUESTED = 0x200, 0x01000000, 0x02000000
IDLE, CLOSED_LOOP = 1, 8
EIGHT_BYTE_FRAME = frame_bits(8) / 1e6  # [s] at 1 Mbit/s


def decode(msg: can.Message) -> dict:
    return DB.get_message_by_frame_id(msg.arbitration_id).decode(msg.data, decode_choices=False)


def command(name: str, **values: float) -> can.Message:
    m = DB.get_message_by_name(name)
    return can.Message(arbitration_id=m.frame_id, is_extended_id=False, data=m.encode(values))


class Steady:
    """A control law that always asks for the same small torques."""

    name = "steady"

    def control(self, x, ref) -> tuple[float, float]:
        return 0.2, -0.2


class Loop:
    """The master's lockstep loop reduced to its hooks: deliver, device faults, device frames,
    tx, due; the controller node serves the bus; its frames come back through rx."""

    def __init__(self, faults, seed: int = 0, alpha=lambda t: 0.0, **drive) -> None:
        channel = f"faults-{uuid.uuid4()}"
        self.rig_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
        self.ctl_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
        kw = {"watchdog_timeout": 0.05, "torque_constant": 0.5, "current_limit": 10.0} | drive
        self.drives = {"L": ODriveAxis("ODrive_L", **kw), "R": ODriveAxis("ODrive_R", **kw)}
        self.inj = FaultInjector(faults, seed=seed, drives=self.drives)
        self.imu = XsensMTi()
        self.node = ControllerNode(Steady(), self.ctl_bus, r_wheel=0.5, imu_period=0.005)
        self.alpha = alpha
        self.pending: list = []  # controller frames on their way to the drives (time, seq, frame)
        self.seq = itertools.count()
        self.received: list[can.Message] = []  # what the controller got, in order
        self.sent_at: list[tuple[float, can.Message]] = []  # (step time, frame) of every frame on the bus
        self.from_controller: list[tuple[float, can.Message]] = []
        self.node.start(0.0)

    def close(self) -> None:
        self.rig_bus.shutdown()
        self.ctl_bus.shutdown()

    def send(self, frames, t: float) -> None:
        for msg in frames:
            self.rig_bus.send(msg)
            self.sent_at.append((t, msg))

    def step(self, t: float) -> None:
        inj = self.inj
        while self.pending and self.pending[0][0] <= t + 1e-12:
            t_rx, _, msg = heapq.heappop(self.pending)
            for side in ("L", "R"):
                drive = self.drives[side]
                if msg.arbitration_id in drive._rx_ids or msg.arbitration_id in drive._tx_ids:
                    self.send(
                        itertools.chain.from_iterable(
                            inj.tx(a, t) for a in inj.device_frames(drive.node, drive.on_frame(msg, t_rx), t)
                        ),
                        t,
                    )
        inj.apply_device_faults(t, self.drives)
        phi = WHEEL_RATE * t
        frames = inj.device_frames("ODrive_L", self.drives["L"].update(t, phi, WHEEL_RATE), t)
        frames += inj.device_frames("ODrive_R", self.drives["R"].update(t, -2 * phi, -2 * WHEEL_RATE), t)
        theta, alpha, gyro, acc = inj.imu_truth(t, 0.0, self.alpha(t), (0.0, 0.0, 0.0), (0.0, 0.0, 9.81))
        frames += inj.device_frames("MTi", self.imu.update(t, theta, alpha, gyro, acc), t)
        for msg in frames:
            self.send(inj.tx(msg, t), t)
        self.send(inj.due(t), t)
        while (msg := self.ctl_bus.recv(timeout=0.0)) is not None:
            self.received.append(msg)
            self.node.handle(msg, t)
        self.node.check_stale(t)
        while (msg := self.rig_bus.recv(timeout=0.0)) is not None:
            msg.timestamp = t
            self.from_controller.append((t, msg))
            for m in inj.rx(msg, t):
                heapq.heappush(self.pending, (m.timestamp, next(self.seq), m))

    def run(self, t_end: float, t_start: float = 0.0) -> Loop:
        for k in range(round(t_start / STEP), round(t_end / STEP)):
            self.step(k * STEP)
        return self

    def frames(self, arbitration_id: int) -> list[can.Message]:
        return [m for m in self.received if m.arbitration_id == arbitration_id and not m.is_error_frame]


def run(faults, t_end: float = 3.0, seed: int = 0, **kw) -> Loop:
    loop = Loop([parse_fault(f) if isinstance(f, str) else f for f in faults], seed=seed, **kw)
    try:
        return loop.run(t_end)
    finally:
        loop.close()


@pytest.fixture(scope="module")
def reference() -> Loop:
    return run([], t_end=10.0)


def by_payload(frames) -> dict[bytes, can.Message]:
    return {bytes(m.data): m for m in frames}


# -- frame faults ------------------------------------------------------------------------------------


def test_drop_half_the_encoder_frames_in_the_window_reproducibly(reference):
    loop = run(["drop:Get_Encoder_Estimates:p=0.5:t=2-8"], t_end=10.0, seed=7)
    ref = [m for m in reference.received if m.arbitration_id in (ENC_L, ENC_R)]
    got = by_payload(loop.frames(ENC_L) + loop.frames(ENC_R))
    missing = [m for m in ref if bytes(m.data) not in got]
    in_window = [m for m in ref if 2.0 <= m.timestamp < 8.0]
    assert all(2.0 <= m.timestamp < 8.0 for m in missing)
    assert len(in_window) == 2400 and abs(len(missing) - 1200) < 100  # 4 sigma of Binomial(2400, 0.5)
    assert len(missing) == loop.inj.slots[0].affected
    again = run(["drop:Get_Encoder_Estimates:p=0.5:t=2-8"], t_end=10.0, seed=7)
    other = run(["drop:Get_Encoder_Estimates:p=0.5:t=2-8"], t_end=10.0, seed=8)
    assert [bytes(m.data) for m in again.frames(ENC_L)] == [bytes(m.data) for m in loop.frames(ENC_L)]
    assert [bytes(m.data) for m in other.frames(ENC_L)] != [bytes(m.data) for m in loop.frames(ENC_L)]


def test_a_burst_drops_exactly_the_next_n_frames(reference):
    loop = run(["drop:Axis8_Get_Encoder_Estimates:count=5:t=1"])
    ref = [m for m in reference.frames(ENC_L) if m.timestamp < 3.0]
    got = by_payload(loop.frames(ENC_L))
    missing = [m.timestamp for m in ref if bytes(m.data) not in got]
    assert missing == pytest.approx([1.0, 1.005, 1.01, 1.015, 1.02])
    assert len(loop.frames(ENC_R)) == len([m for m in reference.frames(ENC_R) if m.timestamp < 3.0])


@pytest.mark.parametrize("keep_order", [False, True])
def test_delay_with_jitter_shifts_timestamps_within_bounds(reference, keep_order):
    loop = run(
        [f"delay:Axis8_Get_Encoder_Estimates:delay=0.003:jitter=0.008:t=1-2:keep_order={str(keep_order).lower()}"]
    )
    ref = by_payload(m for m in reference.frames(ENC_L) if m.timestamp < 3.0)
    got = loop.frames(ENC_L)
    assert by_payload(got).keys() == ref.keys()  # nothing lost
    shifts = np.array([m.timestamp - ref[bytes(m.data)].timestamp for m in got])
    original = np.array([ref[bytes(m.data)].timestamp for m in got])
    window = (original >= 1.0) & (original < 2.0)
    assert np.all(shifts[window] >= 0.003 - 1e-12)
    assert np.all(shifts[original >= 2.015] == 0.0) and np.all(shifts[original < 1.0] == 0.0)
    times = [m.timestamp for m in got]
    if keep_order:
        assert times == sorted(times)  # no frame of the ID overtakes another...
        assert [ref[bytes(m.data)].timestamp for m in got] == sorted(original)
        assert np.all(shifts[original >= 2.0] <= 0.011 + 1e-12)  # ...so the first ones after the window wait
    else:
        assert np.all(shifts[~window] == 0.0)
        assert np.all(shifts[window] <= 0.011 + 1e-12)
        assert shifts[window].std() > 0.001  # jittered, not a constant delay
        assert list(original) != sorted(original)  # a jitter larger than the period reorders them on the bus
    for t_step, msg in loop.sent_at:  # released by `due` in the step its time fell in
        assert msg.timestamp - 1e-9 <= t_step < msg.timestamp + STEP + 1e-9


def test_duplicate_sends_the_copies_back_to_back(reference):
    loop = run(["duplicate:Axis8_Get_Encoder_Estimates:copies=2:count=3:t=1"])
    got = loop.frames(ENC_L)
    payloads = [bytes(m.data) for m in got]
    dup = [p for p in set(payloads) if payloads.count(p) > 1]
    assert len(dup) == 3 and all(payloads.count(p) == 3 for p in dup)
    for p in dup:
        times = [m.timestamp for m in got if bytes(m.data) == p]
        assert np.diff(times) == pytest.approx([EIGHT_BYTE_FRAME] * 2)
    assert len(got) == len([m for m in reference.frames(ENC_L) if m.timestamp < 3.0]) + 6


def test_reorder_swaps_a_frame_with_the_next_of_its_id():
    loop = run(["reorder:Axis8_Get_Encoder_Estimates:count=1:t=1"])
    positions = [decode(m)["Pos_Estimate"] for m in loop.frames(ENC_L)]
    inversions = [k for k in range(len(positions) - 1) if positions[k + 1] < positions[k]]
    assert len(inversions) == 1
    k = inversions[0]
    assert loop.frames(ENC_L)[k].timestamp == pytest.approx(1.005)  # the frame after it went first
    assert sorted(positions) == sorted(set(positions))  # none lost, none doubled


def test_reorder_with_any_id_releases_the_frame_after_the_next_frame():
    loop = run(["reorder:Axis8_Get_Encoder_Estimates:swap=any:count=1:t=1"])
    ids = [m.arbitration_id for m in loop.received if not m.is_error_frame]
    times = [m.timestamp for m in loop.received]
    k = next(i for i, m in enumerate(loop.received) if m.arbitration_id == ENC_L and m.timestamp > 1.0)
    assert ids[k - 1] != ENC_L and times[k - 1] == pytest.approx(1.0)  # the held frame follows the next one of any ID


@pytest.mark.parametrize(
    "fault, bit",
    [
        ("bitflip:Axis8_Get_Encoder_Estimates:count=20:t=1", None),
        ("bitflip:Axis8_Get_Encoder_Estimates:bit=12:count=20:t=1", 12),
    ],
)
def test_bitflip_changes_exactly_one_bit(reference, fault, bit):
    loop = run([fault], t_end=1.2)
    ref = {round(m.timestamp, 9): bytes(m.data) for m in reference.frames(ENC_L)}
    flipped = 0
    for m in loop.frames(ENC_L):
        diff = int.from_bytes(bytes(a ^ b for a, b in zip(m.data, ref[round(m.timestamp, 9)])), "little")
        if m.timestamp < 1.0:
            assert diff == 0
        elif diff:
            flipped += 1
            assert diff & (diff - 1) == 0  # one bit
            if bit is not None:
                assert diff == 1 << bit
    assert flipped == 20


def test_corrupt_replaces_one_byte(reference):
    loop = run(["corrupt:Axis8_Get_Encoder_Estimates:byte=2:value=0xAA:count=4:t=1"], t_end=1.2)
    ref = {round(m.timestamp, 9): bytes(m.data) for m in reference.frames(ENC_L)}
    hit = [m for m in loop.frames(ENC_L) if bytes(m.data) != ref[round(m.timestamp, 9)]]
    assert len(hit) == 4 and all(m.data[2] == 0xAA for m in hit)
    assert all(
        bytes(m.data[:2]) + bytes(m.data[3:]) == ref[round(m.timestamp, 9)][:2] + ref[round(m.timestamp, 9)][3:]
        for m in hit
    )


def test_a_short_dlc_is_refused_by_the_controller():
    loop = run(["dlc:Axis8_Get_Encoder_Estimates:dlc=4:t=1-2"])
    short = [m for m in loop.frames(ENC_L) if m.dlc != 8]
    assert len(short) == 200 and all(m.dlc == 4 and len(m.data) == 4 for m in short)
    assert loop.node.counters["bad_dlc:Axis8_Get_Encoder_Estimates"] == 200


def test_freeze_repeats_the_payload_before_the_window(reference):
    loop = run(["freeze:Axis8_Get_Encoder_Estimates:t=1-1.5"])
    before = [m for m in reference.frames(ENC_L) if m.timestamp < 1.0][-1]
    during = [m for m in loop.frames(ENC_L) if 1.0 <= m.timestamp < 1.5]
    after = [m for m in loop.frames(ENC_L) if m.timestamp >= 1.5]
    assert len(during) == 100 and all(bytes(m.data) == bytes(before.data) for m in during)
    assert decode(after[0])["Pos_Estimate"] > decode(before)["Pos_Estimate"]


def test_rx_faults_act_on_the_commands_the_drives_get():
    loop = run(["drop:Set_Input_Torque:t=1-1.2"])  # its default direction follows the DBC's sender: rx
    assert loop.inj.slots[0].directions == ("rx",)
    sent = [m for t, m in loop.from_controller if m.arbitration_id in (TORQUE_L, TORQUE_R) and 1.0 <= t < 1.2]
    assert len(sent) >= 80 and loop.inj.slots[0].affected == len(sent)  # both axes, a command per 5 ms sample
    # no torque command for 50 ms trips the watchdog; the controller re-arms on the 1.1 s heartbeat
    # (Set_Axis_State gets through), and the still missing torque commands trip it again
    trips = [t for t, name, _ in loop.drives["L"].events if name == "watchdog"]
    assert trips == pytest.approx([1.045, 1.15], abs=2 * STEP)
    assert loop.drives["L"].armed  # re-armed once commands got through again


# -- bus faults ---------------------------------------------------------------------------------------


def test_babble_floods_at_its_rate_and_delays_the_others(reference):
    loop = run(["babble:0x001:rate=2000:t=1-1.5"])
    flood = [m for m in loop.received if m.arbitration_id == 0x001]
    assert len(flood) == 1000
    assert [e[3]["affected"] for e in loop.inj.events if e[2] == "fault_end"] == [1000]
    assert np.median(np.diff([m.timestamp for m in flood])) == pytest.approx(1 / 2000)
    ref = by_payload(reference.frames(ENC_L))
    lag = {
        round(ref[bytes(m.data)].timestamp, 6): m.timestamp - ref[bytes(m.data)].timestamp
        for m in loop.frames(ENC_L)
        if 1.0 <= ref[bytes(m.data)].timestamp < 1.5
    }
    # at odd multiples of 5 ms only the two encoder frames are due: a babble frame falls due at the
    # same instant and wins the arbitration, so the left encoder (sent first) waits exactly one frame
    odd = [lag[t] for t in lag if round(t / 0.005) % 2]
    assert odd == pytest.approx([EIGHT_BYTE_FRAME] * 50)
    assert 0 < max(lag.values()) <= 8 * EIGHT_BYTE_FRAME  # behind the drives' frames that share its instant
    after = [m.timestamp - ref[bytes(m.data)].timestamp for m in loop.frames(ENC_L) if m.timestamp >= 1.6]
    assert max(after) == 0.0


def test_a_saturating_babble_starves_the_bus_until_it_ends(reference):
    capacity = 1e6 / frame_bits(8)
    loop = run([f"babble:0x001:rate={capacity * 1.2}:t=1-1.2"], t_end=2.0)
    ref = by_payload(reference.frames(ENC_L))
    starved = [m for m in loop.frames(ENC_L) if 1.0 < ref[bytes(m.data)].timestamp < 1.2]
    assert starved and all(m.timestamp >= 1.2 for m in starved)
    metrics = Metrics(bitrate=1e6)
    for m in loop.received:
        metrics.frame(m.timestamp, m.arbitration_id, m.dlc, m.is_remote_frame, m.is_error_frame)
    assert metrics.summary()["bus"]["load_worst"] > 0.99
    with pytest.raises(FaultError, match="must end"):
        FaultInjector([parse_fault(f"babble:rate={capacity * 1.2}:t=1")])


def test_bus_off_silences_both_directions_and_sends_error_frames(reference):
    loop = run(["bus_off:stuff:t=1-1.5"])
    data = [m for m in loop.received if not m.is_error_frame]
    assert not [m for m in data if 1.0 <= m.timestamp < 1.5]
    errors = [m for m in loop.received if m.is_error_frame]
    assert [m.timestamp for m in errors] == pytest.approx([1.0, 1.5])
    assert errors[0].arbitration_id & (CAN_ERR_BUSOFF | CAN_ERR_PROT) == CAN_ERR_BUSOFF | CAN_ERR_PROT
    assert errors[0].data[2] & 0x04  # CAN_ERR_PROT_STUFF
    assert errors[1].arbitration_id & CAN_ERR_RESTARTED and errors[1].data[1] == CAN_ERR_CRTL_ACTIVE
    assert loop.node.counters["error_frames"] == 2
    names = [(e[2], e[3].get("status") or e[3].get("error_code")) for e in loop.inj.events if e[1] == "bus"]
    assert names == [
        ("fault_start", None),
        ("can_bus_error", "BIT_STUFFING_ERROR"),
        ("can_status", "ERROR_PASSIVE"),
        ("can_status", "BUS_OFF"),
        ("fault_end", None),
        ("can_status", "ERROR_ACTIVE"),
    ]
    # the controller's commands did not reach the drives either: 0.5 s without one trips the watchdog
    assert loop.drives["L"].counters["watchdog"] >= 1 and loop.drives["R"].counters["watchdog"] >= 1
    assert [m for m in data if m.timestamp >= 1.5]  # traffic is back


def test_interface_down_silences_the_bus_without_error_frames():
    loop = run(["interface_down:t=1-1.2"])
    assert not [m for m in loop.received if 1.0 <= m.timestamp < 1.2]
    assert not [m for m in loop.received if m.is_error_frame]


# -- device faults ----------------------------------------------------------------------------------


def test_encoder_stuck_holds_the_position_of_one_drive():
    loop = run(["encoder_stuck:L:t=1-2"])
    stuck = [decode(m) for m in loop.frames(ENC_L) if 1.0 <= m.timestamp < 2.0]
    before = decode([m for m in loop.frames(ENC_L) if m.timestamp < 1.0][-1])
    assert len(stuck) == 200
    assert {v["Pos_Estimate"] for v in stuck} == {before["Pos_Estimate"]} and {v["Vel_Estimate"] for v in stuck} == {
        0.0
    }
    right = [decode(m)["Pos_Estimate"] for m in loop.frames(ENC_R) if 1.0 <= m.timestamp < 2.0]
    assert right == sorted(right, reverse=True) and right[-1] < right[0]  # the right wheel turns on
    assert decode(next(m for m in loop.frames(ENC_L) if m.timestamp >= 2.0))["Pos_Estimate"] > before["Pos_Estimate"]


def test_encoder_noise_has_its_standard_deviation(reference):
    loop = run(["encoder_noise:R:pos_std=0.01:t=1-3"])
    ref = {round(m.timestamp, 9): decode(m)["Pos_Estimate"] for m in reference.frames(ENC_R)}
    err = np.array(
        [decode(m)["Pos_Estimate"] - ref[round(m.timestamp, 9)] for m in loop.frames(ENC_R) if m.timestamp >= 1.0]
    )
    assert err.std() == pytest.approx(0.01, rel=0.15)


def test_under_voltage_reports_the_sag_sets_the_error_and_disarms():
    loop = Loop([parse_fault("under_voltage:L:voltage=6:t=1-2")])
    try:
        loop.run(0.9)
        assert loop.drives["L"].armed
        loop.run(1.5, t_start=0.9)
        volts = [
            decode(m)["Bus_Voltage"] for m in loop.frames(ID["Axis8_Get_Bus_Voltage_Current"]) if m.timestamp >= 1.0
        ]
        assert volts and set(volts) == {6.0}
        heartbeat = [decode(m) for m in loop.frames(ID["Axis8_Heartbeat"]) if m.timestamp >= 1.05]
        assert all(h["Axis_Error"] & DC_BUS_UNDER_VOLTAGE and h["Axis_State"] == IDLE for h in heartbeat)
        assert any(e[1] == "rearm" and e[0] > 1.0 for e in loop.node.events)  # the controller tried, in vain
        assert not loop.drives["L"].armed and loop.drives["R"].armed
        loop.run(2.5, t_start=1.5)  # the sag is over: the controller's Clear_Errors and re-arm succeed
        assert loop.drives["L"].armed and loop.drives["L"].bus_voltage == 24.0
    finally:
        loop.close()


def test_a_sag_above_the_trip_level_only_reports():
    loop = run(["under_voltage:L:voltage=10:t=1-2"])
    assert loop.drives["L"].armed and not loop.drives["L"].active_errors
    assert {
        decode(m)["Bus_Voltage"] for m in loop.frames(ID["Axis8_Get_Bus_Voltage_Current"]) if 1.0 <= m.timestamp < 2.0
    } == {10.0}


def test_a_silent_drive_sends_nothing_and_ignores_commands():
    loop = run(["silent:L:t=1-1.5"])
    left = {m.arbitration_id for m in loop.received if 1.0 <= m.timestamp < 1.5}
    assert not left & {ID[n] for n in ID if n.startswith("Axis8_")} and ENC_R in left
    assert loop.drives["L"].counters["watchdog"] == 1  # its commands never arrived
    assert loop.drives["R"].counters["watchdog"] == 0


def test_watchdog_expiry_is_forced_once():
    loop = run(["watchdog:L:t=1"])
    trips = [e for e in loop.drives["L"].events if e[1] == "watchdog"]
    assert len(trips) == 1 and 1.0 - STEP <= trips[0][0] <= 1.0  # stamped with the drive's last update
    assert loop.drives["L"].watchdog_timeout == 0.05 and loop.drives["L"].armed  # restored, re-armed by the controller
    assert not [e for e in loop.drives["R"].events if e[1] == "watchdog"]


def test_a_watchdog_window_trips_every_re_arm():
    loop = run(["watchdog:L:t=1-1.5"])
    trips = [e[0] for e in loop.drives["L"].events if e[1] == "watchdog"]
    assert len(trips) >= 3 and all(1.0 - STEP <= t < 1.5 + STEP for t in trips)
    assert loop.drives["L"].armed


def test_estop_disarms_with_estop_requested():
    loop = Loop([parse_fault("estop:R:t=1")])
    try:
        loop.run(1.05)
        beats = [decode(m) for m in loop.frames(ID["Axis9_Heartbeat"]) if m.timestamp >= 1.0]
        assert beats and beats[0]["Axis_Error"] & ESTOP_REQUESTED and beats[0]["Axis_State"] == IDLE
    finally:
        loop.close()


def test_current_limit_drop_clamps_the_torque_target():
    loop = Loop([parse_fault("current_limit:L:limit=0.2:t=1-2")])
    try:
        loop.run(1.5)
        targets = [decode(m)["Torque_Target"] for m in loop.frames(ID["Axis8_Get_Torques"]) if 1.05 < m.timestamp < 1.5]
        assert targets and max(targets) == pytest.approx(0.1)  # 0.2 A x 0.5 N.m/A, the law asks 0.2 N.m
        loop.run(2.5, t_start=1.5)
        assert loop.drives["L"].current_limit == 10.0
    finally:
        loop.close()


def samples(loop: Loop, name: str) -> list[tuple[float, dict]]:
    return [(m.timestamp, decode(m)) for m in loop.frames(ID[name])]


def test_imu_bias_and_drift_move_the_reported_tilt():
    loop = run(["imu_bias:alpha:value=0.01:t=1", "imu_drift:gyro_y:rate=0.1:t=2"])
    pitch = {round(t, 6): v["Pitch"] for t, v in samples(loop, "EulerAngles")}
    assert pitch[0.995] == 0.0 and pitch[1.0] == pytest.approx(math.degrees(0.01), abs=2**-7)
    gyro = [(t, v["GyrY"]) for t, v in samples(loop, "RateOfTurn") if t >= 2.0]
    slope = np.polyfit([t for t, _ in gyro], [g for _, g in gyro], 1)[0]
    assert slope == pytest.approx(0.1, rel=0.02)


def test_imu_noise_burst():
    loop = run(["imu_noise:acc_x:std=0.5:t=1-2"])
    acc = [(t, v["AccX"]) for t, v in samples(loop, "Acceleration")]
    assert np.std([a for t, a in acc if 1.0 <= t < 2.0]) == pytest.approx(0.5, rel=0.2)
    assert {a for t, a in acc if t < 1.0 or t >= 2.0} == {0.0}


def test_imu_stuck_freezes_the_data_but_not_the_counter():
    loop = run(["imu_stuck:t=1-1.5"], alpha=lambda t: 0.1 * math.sin(5 * t))
    during = [v for t, v in samples(loop, "EulerAngles") if 1.0 <= t < 1.5]
    assert len(during) == 100 and len({v["Pitch"] for v in during}) == 1
    counters = [v["GroupCounter"] for t, v in samples(loop, "GroupCounter") if 1.0 <= t < 1.5]
    assert counters == list(range(counters[0], counters[0] + 100))
    assert len({v["Pitch"] for t, v in samples(loop, "EulerAngles") if t >= 1.5}) > 50


def test_imu_dropout_makes_the_controller_go_safe():
    loop = run(["imu_dropout:t=1-1.2"])
    assert not [m for m in loop.received if 1.0 <= m.timestamp < 1.2 and m.arbitration_id <= 0x034]
    names = [(round(t, 3), name) for t, name, _ in loop.node.events if name in ("stale_input", "input_resumed")]
    assert names[0][1] == "stale_input" and 1.01 <= names[0][0] <= 1.02  # 3 sample periods after the last (0.995)
    assert names[1] == (1.2, "input_resumed")


# -- plant events --------------------------------------------------------------------------------------


def test_ice_patch_sets_both_friction_coefficients_at_its_edges():
    inj = FaultInjector(
        [parse_fault("ice:mu_static=0.1:mu_kinetic=0.05:t=2-4")], plant={"mu_static": 0.8, "mu_kinetic": 0.7}
    )
    changes = {t: p for t in np.arange(0, 5, STEP).round(6) if (p := inj.plant_parameters(float(t)))}
    assert changes == {2.0: {"mu_static": 0.1, "mu_kinetic": 0.05}, 4.0: {"mu_static": 0.8, "mu_kinetic": 0.7}}
    assert [(e[0], e[2]) for e in inj.events] == [(2.0, "fault_start"), (4.0, "fault_end")]


def test_the_fmu_takes_the_ice_patch_mid_run(plant_fmu2):
    with Plant(plant_fmu2) as plant:
        plant.setup({})
        plant.step(0.01)
        plant.set(FaultInjector([parse_fault("ice:mu_static=0.1:mu_kinetic=0.05")]).plant_parameters(0.0))
        plant.step(0.01)
        assert plant.get(["mu_static", "mu_kinetic"]) == {"mu_static": 0.1, "mu_kinetic": 0.05}


def test_push_payload_and_slope_add_to_the_disturbance_inputs():
    plant = {"m_body": 10.0, "m_chassis": 2.0, "m_wheel": 0.5, "g": 9.81}
    inj = FaultInjector(
        [
            parse_fault(f)
            for f in (
                "push:force=40:torque=3:t=1+0.1",
                "payload:mass=2:height=0.5:offset=0.1:t=2",
                "slope:angle=0.1:t=3-4",
            )
        ],
        plant=plant,
    )

    def inputs(t: float, alpha: float = 0.0) -> dict[str, float]:
        u = dict.fromkeys(("tau_L", "tau_R", "F_dist_L", "F_dist_R", "tau_dist_pitch", "F_dist_lat"), 0.0)
        inj.plant_inputs(t, u, {"alpha": alpha})
        return u

    assert inputs(0.999)["F_dist_L"] == 0.0
    assert inputs(1.0) | {} == {**inputs(0.0), "F_dist_L": 20.0, "F_dist_R": 20.0, "tau_dist_pitch": 3.0}
    assert inputs(1.1)["tau_dist_pitch"] == 0.0
    assert inputs(2.5, alpha=0.2)["tau_dist_pitch"] == pytest.approx(
        2 * 9.81 * (0.5 * math.sin(0.2) + 0.1 * math.cos(0.2))
    )
    u = inputs(3.5)
    assert u["F_dist_L"] == u["F_dist_R"] == pytest.approx(-13 * 9.81 * math.sin(0.1) / 2)
    assert inputs(4.0)["F_dist_L"] == 0.0


# -- parsing, events, seeds ---------------------------------------------------------------------------

EXAMPLES = [
    "drop:Get_Encoder_Estimates:p=0.5:t=2-8",
    "drop:0x109:count=5:t=1",
    "delay:Axis9_Get_Torques:delay=0.002:jitter=0.001:t=1+2",
    "duplicate:Heartbeat:copies=3",
    "reorder:*:swap=any:direction=both",
    "bitflip:Get_Iq:bit=7:p=0.1",
    "corrupt:Set_Input_Torque:byte=3",
    "dlc:Get_Torques:dlc=0",
    "freeze:EulerAngles:t=1-2",
    "babble:0x010:rate=500.5:dlc=2:t=1-2",
    "bus_off:crc:t=1-1.1",
    "interface_down:t=3+0.2",
    "watchdog:R:t=1",
    "estop:t=2",
    "current_limit:L:limit=5.0",
    "encoder_stuck:R:t=1",
    "encoder_noise:pos_std=0.001:vel_std=0.01",
    "under_voltage:L:voltage=6.5:trip_level=7.0:t=2-3",
    "silent:R:t=1-2",
    "nmt_stop:L:t=3",
    "drive_error:R:code=0x3210:t=2",
    "sync_lost:t=4-4.1",
    "imu_bias:gyro_y:value=0.02",
    "imu_drift:alpha:rate=-0.001:t=5",
    "imu_noise:acc_z:std=0.2:t=1-2",
    "imu_stuck:t=1-2",
    "imu_dropout:t=1+0.05",
    "ice:t=2-4:mu_static=0.1:mu_kinetic=0.1",
    "push:torque=-2.5:t=1+0.05",
    "payload:mass=3:height=0.8",
    "slope:angle=-0.05:t=10",
]


def test_the_examples_cover_every_kind():
    assert {e.split(":")[0] for e in EXAMPLES} == set(KINDS)


@pytest.mark.parametrize("text", EXAMPLES)
def test_parse_fault_round_trips(text):
    fault = parse_fault(text)
    assert parse_fault(format_fault(fault)) == fault
    assert type(fault).model_validate(fault.model_dump()) == fault  # the scenario's [[fault]] table form


@pytest.mark.parametrize(
    "text, message",
    [
        ("dorp:Get_Torques", "unknown kind 'dorp' (did you mean drop?)"),
        ("drop:Get_Torques:pp=0.5", "'pp' is not a drop parameter (did you mean p?)"),
        ("drop:Get_Torques:p=1.5", "field p: Input should be less than or equal to 1"),
        ("drop:Get_Torques:p=high", "field p: Input should be a valid number"),
        ("drop:Get_Torques:Heartbeat", "'Heartbeat' is not key=value"),
        ("ice:mu_static=0.1", "field mu_kinetic: Field required"),
        ("ice:mu_static=0.1:mu_kinetic=0.2", "field mu_kinetic: must not exceed mu_static"),
        ("drop:t=4-2", "field t_end: must be after t_start"),
        ("drop:t=soon", "t='soon' is not a window"),
        ("drop:t=1:t_start=2", "t_start is given twice"),
        ("estop:t=1-2", "field t_end: estop faults are instants"),
        ("push:force=10:t=1", "field duration: push faults need t_end or duration"),
        ("imu_bias:beta:value=1", "field channel: Input should be"),
        ("bus_off:parity", "field error: Input should be"),
        ("babble:0x800:rate=10:t=1-2", "field id: Input should be less than or equal to 2047"),
        ("estop:L:R", "'R' is not key=value"),
        ("imu_dropout:L", "imu_dropout fault takes no target"),
    ],
)
def test_parse_fault_rejects_bad_strings_naming_what_is_wrong(text, message):
    with pytest.raises(FaultError, match="^fault '.*': .*" + _escape(message)):
        parse_fault(text)


def _escape(text: str) -> str:
    return re.escape(text)


def test_unknown_messages_are_refused_when_the_injector_is_built():
    with pytest.raises(FaultError, match=r"fault 1 \(drop:Get_Torque\): message: .* \(did you mean Get_Torques\?\)"):
        FaultInjector([parse_fault("drop:Get_Torques"), parse_fault("drop:Get_Torque")])
    with pytest.raises(FaultError, match="no frame with ID 0x7FF"):
        FaultInjector([Drop(message=0x7FF)])


def test_every_fault_has_its_events_and_windows():
    faults = ["drop:Get_Torques:t=1-2", "watchdog:t=0.5", "imu_dropout:t=0.2+0.1", "slope:angle=0.1:t=2"]
    loop = run(faults, t_end=2.5)
    events = sorted((round(e[0], 9), e[1], e[2], e[3]["fault"]) for e in loop.inj.events if e[2].startswith("fault_"))
    assert events == [
        (0.2, "MTi", "fault_start", "imu_dropout:t=0.2+0.1"),
        (0.3, "MTi", "fault_end", "imu_dropout:t=0.2+0.1"),
        (0.5, "ODrive_L", "fault_start", "watchdog:t=0.5"),
        (0.5, "ODrive_R", "fault_start", "watchdog:t=0.5"),
        (1.0, "bus", "fault_start", "drop:Get_Torques:t=1.0-2.0"),
        (2.0, "bus", "fault_end", "drop:Get_Torques:t=1.0-2.0"),
        (2.0, "plant", "fault_start", "slope:t=2.0:angle=0.1"),
    ]
    assert loop.inj.active(1.5) == ["drop:Get_Torques:t=1.0-2.0"] and loop.inj.active(0.5) == []
    loop.inj.finish(2.5)
    assert loop.inj.events[-1][:3] == (2.5, "plant", "fault_end") and loop.inj.events[-1][3]["at_run_end"]
    summary = {s["fault"]: s for s in loop.inj.summary()}
    assert (
        summary["drop:Get_Torques:t=1.0-2.0"]["affected"] == 2 * 100
        and summary["slope:t=2.0:angle=0.1"]["t_end"] is None
    )


def test_same_seed_same_faults():
    faults = [
        "drop:*:p=0.1:t=0.5-1.5",
        "delay:Get_Encoder_Estimates:delay=0.001:jitter=0.003:t=0.5-1.5",
        "bitflip:Get_Torques:p=0.3",
        "imu_noise:gyro_y:std=0.1",
    ]

    def trace(seed: int) -> list[tuple]:
        return [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in run(faults, t_end=1.6, seed=seed).received]

    assert trace(3) == trace(3)
    assert trace(3) != trace(4)
