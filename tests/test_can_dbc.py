"""The DBC files against the devices' published protocols, and the fast codec against cantools.

The expected IDs, DLCs, rates and enum values below are typed from the ODrive
CANSimple and Xsens MTi CAN documentation on purpose: they are the independent
check of the DBC, which the rig's code then reads instead of restating them.
"""

from __future__ import annotations

import copy
import math
import random
import struct
import subprocess
import sys
import uuid

import can
import cantools
import pytest

from can_dbc import DBC_DIR
from can_dbc.codec import Codec, Frame, RigDatabase, load_database, rig_database

ODRIVE_NODES = {"ODrive_L": 8, "ODrive_R": 9}
CANSIMPLE = {  # command: (cmd_id, DLC, sent by the drive, cycle time ms or None)
    "Heartbeat": (0x01, 8, True, 100),
    "Estop": (0x02, 0, False, None),
    "Get_Error": (0x03, 8, True, 100),
    "Set_Axis_State": (0x07, 8, False, None),
    "Get_Encoder_Estimates": (0x09, 8, True, 5),
    "Set_Controller_Mode": (0x0B, 8, False, None),
    "Set_Input_Torque": (0x0E, 8, False, 5),
    "Set_Limits": (0x0F, 8, False, None),
    "Get_Iq": (0x14, 8, True, 10),
    "Get_Bus_Voltage_Current": (0x17, 8, True, 100),
    "Clear_Errors": (0x18, 1, False, None),
    "Get_Torques": (0x1C, 8, True, 10),
}
XSENS = {  # message: (ID, DLC, cycle time ms, {signal: scale})
    "SampleTime": (0x005, 4, 5, {"SampleTime": 1e-4}),
    "GroupCounter": (0x006, 2, 5, {"GroupCounter": 1}),
    "StatusWord": (0x011, 4, 100, {"StatusWord": 1}),
    "Quaternion": (0x021, 8, 5, {f"Q{i}": 2**-15 for i in range(4)}),
    "EulerAngles": (0x022, 6, 5, {"Roll": 2**-7, "Pitch": 2**-7, "Yaw": 2**-7}),
    "RateOfTurn": (0x032, 6, 5, {"GyrX": 2**-9, "GyrY": 2**-9, "GyrZ": 2**-9}),
    "Acceleration": (0x034, 6, 5, {"AccX": 2**-8, "AccY": 2**-8, "AccZ": 2**-8}),
}
ODRIVE_ERRORS = {"WATCHDOG_TIMER_EXPIRED": 0x01000000, "ESTOP_REQUESTED": 0x02000000, "MISSING_INPUT": 0x40}
AXIS_STATES = {
    "UNDEFINED": 0,
    "IDLE": 1,
    "STARTUP_SEQUENCE": 2,
    "FULL_CALIBRATION_SEQUENCE": 3,
    "MOTOR_CALIBRATION": 4,
    "ENCODER_INDEX_SEARCH": 6,
    "ENCODER_OFFSET_CALIBRATION": 7,
    "CLOSED_LOOP_CONTROL": 8,
    "LOCKIN_SPIN": 9,
    "ENCODER_DIR_FIND": 10,
    "HOMING": 11,
}
CONTROL_MODES = {"VOLTAGE_CONTROL": 0, "TORQUE_CONTROL": 1, "VELOCITY_CONTROL": 2, "POSITION_CONTROL": 3}
INPUT_MODES = {"INACTIVE": 0, "PASSTHROUGH": 1}


@pytest.fixture(scope="module")
def odrive_db() -> cantools.database.can.Database:
    return cantools.database.load_file(DBC_DIR / "odrive_cansimple.dbc", strict=True)


@pytest.fixture(scope="module")
def xsens_db() -> cantools.database.can.Database:
    return cantools.database.load_file(DBC_DIR / "xsens_mti.dbc", strict=True)


def test_the_files_define_the_rigs_nodes(odrive_db, xsens_db) -> None:
    assert {n.name for n in odrive_db.nodes} == {"Controller", *ODRIVE_NODES}
    assert {n.name for n in xsens_db.nodes} == {"Controller", "MTi"}


def test_odrive_ids_are_node_shifted_by_5_or_cmd(odrive_db) -> None:
    expected = set()
    for node, node_id in ODRIVE_NODES.items():
        for command, (cmd_id, dlc, from_drive, _) in CANSIMPLE.items():
            m = odrive_db.get_message_by_name(f"Axis{node_id}_{command}")
            assert m.frame_id == node_id << 5 | cmd_id, m.name
            assert not m.is_extended_frame
            assert m.length == dlc, m.name
            assert m.senders == ([node] if from_drive else ["Controller"]), m.name
            expected.add(m.name)
    assert {m.name for m in odrive_db.messages} == expected


def test_odrive_payloads_are_little_endian_float32_where_odrive_uses_floats(odrive_db) -> None:
    floats = {
        "Pos_Estimate",
        "Vel_Estimate",
        "Input_Torque",
        "Velocity_Limit",
        "Current_Limit",
        "Iq_Setpoint",
        "Iq_Measured",
        "Bus_Voltage",
        "Bus_Current",
        "Torque_Target",
        "Torque_Estimate",
    }
    seen = set()
    for m in odrive_db.messages:
        for s in m.signals:
            assert s.byte_order == "little_endian"
            assert s.is_float == (s.name in floats), s.name
            if s.is_float:
                assert s.length == 32 and s.scale == 1 and s.offset == 0
                seen.add(s.name)
    assert seen == floats
    heartbeat = odrive_db.get_message_by_name("Axis8_Heartbeat")
    layout = {s.name: (s.start, s.length) for s in heartbeat.signals}
    assert layout == {
        "Axis_Error": (0, 32),
        "Axis_State": (32, 8),
        "Procedure_Result": (40, 8),
        "Trajectory_Done_Flag": (48, 1),
    }
    units = {s.name: s.unit for m in odrive_db.messages for s in m.signals if s.unit}
    assert units["Pos_Estimate"] == "rev" and units["Vel_Estimate"] == "rev/s" and units["Input_Torque"] == "Nm"
    assert units["Current_Limit"] == "A" and units["Bus_Voltage"] == "V"


def test_odrive_value_tables(odrive_db) -> None:
    def table(message: str, signal: str) -> dict[str, int]:
        choices = odrive_db.get_message_by_name(message).get_signal_by_name(signal).choices
        return {str(v): k for k, v in choices.items()}

    for node_id in ODRIVE_NODES.values():
        states = table(f"Axis{node_id}_Heartbeat", "Axis_State")
        assert AXIS_STATES.items() <= states.items()
        assert AXIS_STATES.items() <= table(f"Axis{node_id}_Set_Axis_State", "Axis_Requested_State").items()
        assert CONTROL_MODES.items() <= table(f"Axis{node_id}_Set_Controller_Mode", "Control_Mode").items()
        assert INPUT_MODES.items() <= table(f"Axis{node_id}_Set_Controller_Mode", "Input_Mode").items()
        for message, signal in (
            ("Heartbeat", "Axis_Error"),
            ("Get_Error", "Active_Errors"),
            ("Get_Error", "Disarm_Reason"),
        ):
            assert ODRIVE_ERRORS.items() <= table(f"Axis{node_id}_{message}", signal).items()


def test_xsens_ids_layout_and_scaling(xsens_db) -> None:
    assert {m.name for m in xsens_db.messages} == set(XSENS)
    for name, (frame_id, dlc, _, scales) in XSENS.items():
        m = xsens_db.get_message_by_name(name)
        assert (m.frame_id, m.length, m.senders) == (frame_id, dlc, ["MTi"])
        assert {s.name: s.scale for s in m.signals} == pytest.approx(scales)
        for s in m.signals:
            assert s.byte_order == "big_endian" and not s.is_float
            assert s.is_signed == (name not in ("SampleTime", "GroupCounter", "StatusWord"))
    sample_time = xsens_db.get_message_by_name("SampleTime").get_signal_by_name("SampleTime")
    assert sample_time.unit == "s" and "100 us" in sample_time.comment  # the unit decision is written down


def test_every_cyclic_frame_has_its_cycle_time_and_no_event_frame_has_one(odrive_db, xsens_db) -> None:
    for node_id in ODRIVE_NODES.values():
        for command, (*_, cycle) in CANSIMPLE.items():
            assert odrive_db.get_message_by_name(f"Axis{node_id}_{command}").cycle_time == cycle, command
    for name, (_, _, cycle, _) in XSENS.items():
        assert xsens_db.get_message_by_name(name).cycle_time == cycle, name


def test_rig_database_indexes_both_files_and_rejects_clashes(odrive_db, xsens_db) -> None:
    db = rig_database()
    assert len(db.messages) == len(odrive_db.messages) + len(xsens_db.messages)
    assert db.message_by_id(0x109).name == "Axis8_Get_Encoder_Estimates"
    assert db.cycle_time("Axis9_Get_Iq") == pytest.approx(0.010)
    assert db.cycle_time("Axis9_Estop") is None
    assert db.choice("Axis8_Heartbeat", "Axis_State", "CLOSED_LOOP_CONTROL") == 8
    with pytest.raises(ValueError, match="defined twice"):
        RigDatabase([odrive_db, odrive_db])


def test_cantools_dump_shows_every_file(tmp_path) -> None:
    for f in sorted(DBC_DIR.glob("*.dbc")):
        out = subprocess.run(
            [sys.executable, "-m", "cantools", "dump", str(f)], capture_output=True, text=True, check=True
        )
        db = cantools.database.load_file(f)
        for m in db.messages:
            assert f"Name:           {m.name}" in out.stdout
        assert "Cycle time:     5 ms" in out.stdout


def _random_values(message, rng: random.Random) -> dict[str, float]:
    """Values every encoder must represent exactly: float32 numbers, or whole raw steps."""
    values = {}
    for s in message.signals:
        if s.is_float:
            values[s.name] = struct.unpack("<f", struct.pack("<f", rng.uniform(-1e4, 1e4)))[0]
        else:
            low = -(1 << (s.length - 1)) if s.is_signed else 0
            high = (1 << (s.length - 1)) - 1 if s.is_signed else (1 << s.length) - 1
            values[s.name] = rng.randint(low, high) * s.scale + s.offset
    return values


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(
        (isinstance(a[k], float) and math.isnan(a[k]) and math.isnan(b[k]))
        or (a[k] == b[k] and type(a[k]) is type(b[k]))
        for k in a
    )


@pytest.mark.parametrize("name", [m.name for m in rig_database().messages])
def test_fast_codec_matches_cantools(name: str) -> None:
    db = rig_database()
    message, codec = db.message(name), db.codec(name)
    rng = random.Random(name)
    for _ in range(200):
        values = _random_values(message, rng)
        data = codec.encode(values)
        assert data == message.encode(values, strict=True), values
        assert _same(codec.decode(data), message.decode(data, decode_choices=False))
        payload = bytes(rng.getrandbits(8) for _ in range(message.length))
        assert _same(codec.decode(payload), message.decode(payload, decode_choices=False)), payload.hex()


def test_fast_codec_saturates_instead_of_wrapping() -> None:
    db = rig_database()
    codec = db.codec("RateOfTurn")
    decoded = codec.decode(codec.encode({"GyrX": 1000.0, "GyrY": -1000.0, "GyrZ": 0.0}))
    assert decoded["GyrX"] == 32767 * 2**-9 and decoded["GyrY"] == -32768 * 2**-9
    heartbeat = db.codec("Axis8_Heartbeat")
    assert heartbeat.decode(
        heartbeat.encode({"Axis_Error": -5, "Axis_State": 300, "Procedure_Result": 0, "Trajectory_Done_Flag": 7})
    ) == {"Axis_Error": 0, "Axis_State": 255, "Procedure_Result": 0, "Trajectory_Done_Flag": 1}


def test_fast_codec_refuses_layouts_it_cannot_compile(tmp_path) -> None:
    dbc = (DBC_DIR / "xsens_mti.dbc").read_text().replace("SG_ GyrY : 23|16@0-", "SG_ GyrY : 19|12@0-")
    (tmp_path / "odd.dbc").write_text(dbc)
    with pytest.raises(NotImplementedError, match="RateOfTurn.GyrY"):  # noqa: RUF043 - a regular expression on purpose
        load_database(tmp_path)


@pytest.fixture
def bus_pair():
    channel = f"test-{uuid.uuid4()}"
    a = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    b = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    yield a, b
    a.shutdown()
    b.shutdown()


def test_every_message_survives_a_python_can_bus(bus_pair) -> None:
    sender, receiver = bus_pair
    db = rig_database()
    rng = random.Random(1)
    for message in db.messages:
        codec: Codec = db.codec(message.name)
        values = _random_values(message, rng)
        sender.send(can.Message(arbitration_id=codec.frame_id, is_extended_id=False, data=codec.encode(values)))
        got = receiver.recv(timeout=1.0)
        assert got is not None and got.arbitration_id == message.frame_id and got.dlc == message.length
        assert _same(message.decode(got.data, decode_choices=False), values)


def test_a_frame_is_the_message_python_can_would_make_and_copies_deeply() -> None:
    """Frame fills can.Message's slots itself (speed); every slot must come out as the checked
    constructor makes it, and the virtual bus's deep copy must not share the payload."""
    made = Frame.of(0.125, 0x109, b"\x01\x02\x03")
    expected = can.Message(timestamp=0.125, arbitration_id=0x109, is_extended_id=False, data=b"\x01\x02\x03")
    assert {s: getattr(made, s) for s in Frame._SLOTS} == {s: getattr(expected, s) for s in Frame._SLOTS}
    twin = copy.deepcopy(made)
    assert twin.equals(made) and type(twin) is Frame and twin.data is not made.data
    twin.data[0] = 0xFF
    assert made.data[0] == 0x01
