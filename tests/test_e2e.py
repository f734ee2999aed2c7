"""Protected frames: the CRC-8s against published check values and the devices' own code, the
AUTOSAR E2E receiver rules one by one, and the sender's disturbance modes."""

from __future__ import annotations

import uuid

import can
import cantools
import pytest

from can_dbc.codec import rig_database
from can_dbc.protected import (
    COMMA_BODY,
    SAE_J1850,
    Disturbance,
    E2EReceiver,
    E2EStatus,
    ProtectedSender,
    crc8,
    profiles,
    protect,
    protected_database,
    protected_dir,
)

PROFILES = profiles()
BODY = PROFILES["TORQUE_CMD"]
MM7 = PROFILES["MM7_TX1"]
CHECK = b"123456789"


def bitwise_crc8(data: bytes, poly: int, init: int, xorout: int) -> int:
    """A CRC-8 written out bit by bit, independent of the table in rig.e2e."""
    crc = init
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ xorout


def body_firmware_crc(dat: bytes, length: int) -> int:
    """commaai/body board/util.c crc_checksum(dat, len, 0xD5), line for line."""
    crc = 0xFF
    for i in range(length - 1, -1, -1):
        crc ^= dat[i]
        for _ in range(8):
            crc = ((crc << 1) ^ 0xD5) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def opendbc_body_checksum(d: bytes) -> int:
    """opendbc's body_checksum: bytes len(d) - 2 down to 0 of the whole frame."""
    crc = 0xFF
    for i in range(len(d) - 2, -1, -1):
        crc ^= d[i]
        for _ in range(8):
            crc = ((crc << 1) ^ 0xD5) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def mm7_emulator_crc(data: bytes) -> int:
    """Crc8Saej1850(data, 7) of the public MM7.10 emulator firmware: init 0xFF, poly 0x1D, ~crc."""
    return bitwise_crc8(data[:7], 0x1D, 0xFF, 0xFF)


# -- CRC-8 ---------------------------------------------------------------------------------------------


def test_crc8_check_values_of_the_crc_catalogue():
    assert crc8(CHECK, 0x1D, 0xFF, 0xFF) == SAE_J1850(CHECK) == 0x4B  # CRC-8/SAE-J1850
    assert crc8(CHECK, 0x07) == 0xF4  # CRC-8/SMBUS
    assert crc8(CHECK, 0xD5) == 0xBC  # CRC-8/DVB-S2, the body's polynomial from init 0
    assert crc8(CHECK, 0x2F, 0xFF, 0xFF) == 0xDF  # CRC-8/AUTOSAR (8H2F)


@pytest.mark.parametrize(
    "data, crc",
    [
        ("00000000", 0x59),
        ("F20183", 0x37),
        ("0FAA0055", 0x79),
        ("00FF5511", 0xB8),
        ("332255AABBCCDDEEFF", 0xCB),
        ("926B55", 0x8C),
        ("FFFFFFFF", 0x74),
    ],
)
def test_sae_j1850_against_the_autosar_crc_library_examples(data, crc):
    assert SAE_J1850(bytes.fromhex(data)) == crc


def test_the_comma_body_crc_is_its_firmwares():
    check = COMMA_BODY(CHECK)
    assert check == body_firmware_crc(CHECK, len(CHECK)) == bitwise_crc8(CHECK[::-1], 0xD5, 0xFF, 0x00) == 0xA4
    for value in range(0, 256 * 4, 7):  # payloads as the body receives them
        payload = protect(BODY, {"TORQUE_L": value - 500, "TORQUE_R": 300 - value}, value)
        assert payload[5] == body_firmware_crc(payload, 5) == opendbc_body_checksum(payload)


def test_the_mm7_crc_is_its_emulators():
    for k in range(64):
        payload = protect(
            MM7,
            {
                "YAW_RATE": k - 30.0,
                "CLU_STAT": 0,
                "YAW_RATE_STAT": 0,
                "TEMP_RATE_Z": k,
                "AY": 0.5 * k - 10.0,
                "AY_STAT": 0,
            },
            k,
        )
        assert payload[7] == mm7_emulator_crc(payload)
        assert payload[6] & 0x0F == k % 16  # MSG_CNT in the low nibble of byte 6


def test_profiles_come_from_the_protected_dbcs_only():
    assert set(PROFILES) == {"MM7_TX1", "MM7_TX2", "MM7_TX3", "TORQUE_CMD"}
    assert (BODY.codec.frame_id, BODY.crc_byte, BODY.counter_modulo, BODY.max_delta_counter, BODY.timeout) == (
        0x250,
        5,
        16,
        1,
        0.1,
    )
    assert [PROFILES[n].codec.frame_id for n in ("MM7_TX1", "MM7_TX2", "MM7_TX3")] == [0x174, 0x178, 0x17C]
    assert MM7.crc == SAE_J1850 and BODY.crc == COMMA_BODY
    assert not {0x174, 0x178, 0x17C, 0x250} & {
        m.frame_id for m in rig_database().messages
    }  # the default set is unchanged
    for f in protected_dir().glob("*.dbc"):
        cantools.database.load_file(f, strict=True)
    assert len(protected_database().messages) == len(rig_database().messages) + 4


# -- the receiver --------------------------------------------------------------------------------------


def frame(counter: int, torque: int = 10) -> bytes:
    return protect(BODY, {"TORQUE_L": torque, "TORQUE_R": -torque}, counter)


def statuses(receiver: E2EReceiver, counters: list[int], t0: float = 0.0) -> list[str]:
    return [receiver.check(frame(c), t0 + 0.01 * k).status.value for k, c in enumerate(counters)]


def test_first_frame_sets_the_reference_then_in_sequence_frames_are_ok():
    r = E2EReceiver(BODY)
    assert r.state is E2EStatus.INITIAL
    results = [r.check(frame(c, torque=c), 0.01 * c) for c in (3, 4, 5)]
    assert [x.status for x in results] == [E2EStatus.INITIAL, E2EStatus.OK, E2EStatus.OK]
    assert [x.accepted for x in results] == [False, True, True]
    assert results[1].values["TORQUE_L"] == 4 and results[1].values["COUNTER"] == 4


def test_a_repeated_counter_is_discarded():
    r = E2EReceiver(BODY)
    assert statuses(r, [1, 2, 2, 3]) == ["INITIAL", "OK", "REPEATED", "OK"]


def test_a_gap_up_to_max_delta_counter_is_accepted_and_counted():
    r = E2EReceiver(BODY, max_delta_counter=3)
    assert statuses(r, [1, 2, 4, 7, 8]) == ["INITIAL", "OK", "OK_SOME_LOST", "OK_SOME_LOST", "OK"]
    assert r.lost == 1 + 2


def test_a_larger_jump_resynchronises():
    r = E2EReceiver(BODY, max_delta_counter=2)
    assert statuses(r, [1, 2, 6, 7, 8]) == ["INITIAL", "OK", "WRONG_SEQUENCE", "OK", "OK"]
    r = E2EReceiver(BODY, max_delta_counter=2, sync_frames=2)
    assert statuses(r, [1, 2, 3, 9, 10, 11, 12]) == ["INITIAL", "SYNC", "SYNC", "WRONG_SEQUENCE", "SYNC", "SYNC", "OK"]


def test_the_counter_wraps():
    r = E2EReceiver(BODY)
    assert statuses(r, [14, 15, 0, 1]) == ["INITIAL", "OK", "OK", "OK"]


def test_a_bad_crc_or_length_is_discarded_without_touching_the_reference():
    r = E2EReceiver(BODY)
    statuses(r, [4, 5])
    bad = bytearray(frame(6))
    bad[0] ^= 0x01
    assert r.check(bad, 0.1).status is E2EStatus.ERROR
    assert r.check(frame(6)[:5], 0.11).status is E2EStatus.ERROR
    assert r.check(frame(6), 0.12).status is E2EStatus.OK  # 6 follows 5: the bad frames taught it nothing
    assert r.counters[E2EStatus.ERROR] == 2


def test_no_valid_frame_within_the_timeout_is_stale():
    r = E2EReceiver(BODY)  # the body's 100 ms
    statuses(r, [1, 2])  # the last accepted at 0.01
    assert r.poll(0.1) is E2EStatus.OK and not r.stale(0.11)
    for k in range(10):  # a frozen counter: every frame repeats, none is accepted
        r.check(frame(2), 0.02 + 0.01 * k)
    assert r.poll(0.111) is E2EStatus.NO_NEW_DATA and r.stale(0.111)
    assert r.check(frame(3), 0.12).accepted and not r.stale(0.13)


# -- the sender's disturbances --------------------------------------------------------------------------


def sent_counters(sender: ProtectedSender, n: int) -> list[int]:
    return [sender.payload({"TORQUE_L": 1, "TORQUE_R": 1})[4] & 0x0F for _ in range(n)]


@pytest.mark.parametrize(
    "mode, value, expected",
    [
        ("value", 9, [0, 1, 9, 9, 4, 5]),
        ("freeze", 0, [0, 1, 1, 1, 4, 5]),
        ("offset", 5, [0, 1, 7, 8, 4, 5]),
    ],
)
def test_counter_disturbances(mode, value, expected):
    s = ProtectedSender(BODY)
    got = sent_counters(s, 2)
    s.disturb(Disturbance("counter", mode, value=value, count=2))
    assert got + sent_counters(s, 4) == expected


def test_random_counter_is_never_the_right_one_and_the_crc_stays_valid():
    s = ProtectedSender(BODY, seed=1)
    s.disturb(Disturbance("counter", "random", count=None))
    payloads = [s.payload({"TORQUE_L": 1, "TORQUE_R": 1}) for _ in range(200)]
    assert all(p[4] & 0x0F != k % 16 for k, p in enumerate(payloads))
    assert all(p[5] == body_firmware_crc(p, 5) for p in payloads)


@pytest.mark.parametrize("mode", ["value", "freeze", "random", "offset"])
def test_crc_disturbances_are_caught_by_the_receiver(mode):
    s = ProtectedSender(BODY, seed=2)
    r = E2EReceiver(BODY)
    values = {"TORQUE_L": 1, "TORQUE_R": 1}
    seen = [r.check(s.payload(values | {"TORQUE_L": k}), 0.01 * k).status.value for k in range(3)]
    s.disturb(Disturbance("crc", mode, value=1, count=3))
    seen += [r.check(s.payload(values | {"TORQUE_L": k}), 0.01 * k).status.value for k in range(3, 8)]
    # the frames after the disturbance skip the three lost counters: more than the body's MaxDeltaCounter 1
    assert seen == ["INITIAL", "OK", "OK", "ERROR", "ERROR", "ERROR", "WRONG_SEQUENCE", "OK"]


def test_a_frozen_counter_ends_in_a_resync():
    s, r = ProtectedSender(BODY), E2EReceiver(BODY, max_delta_counter=2)
    got = [r.check(s.payload({"TORQUE_L": 0, "TORQUE_R": 0}), 0.01 * k).status.value for k in range(4)]
    s.disturb(Disturbance("counter", "freeze", count=3))
    got += [r.check(s.payload({"TORQUE_L": 0, "TORQUE_R": 0}), 0.01 * k).status.value for k in range(4, 9)]
    assert got == ["INITIAL", "OK", "OK", "OK", "REPEATED", "REPEATED", "REPEATED", "WRONG_SEQUENCE", "OK"]


def test_the_receiver_accepts_what_the_body_firmware_accepts():
    """Differential: a port of the body's receive code (commaai/body board/comms.h) and an
    E2EReceiver set like it (MaxDeltaCounter 1, no sync frames) under a mix of disturbances."""
    sender, receiver = ProtectedSender(BODY, seed=5), E2EReceiver(BODY)
    modes = [
        ("counter", "value", 3),
        ("counter", "freeze", 0),
        ("counter", "random", 0),
        ("counter", "offset", 2),
        ("crc", "value", 0),
        ("crc", "freeze", 0),
        ("crc", "random", 0),
        ("crc", "offset", 1),
    ]
    current_idx = None
    for k in range(800):
        if k % 10 == 5:
            f, mode, value = modes[(k // 10) % len(modes)]
            sender.disturb(Disturbance(f, mode, value=value, count=1 + k % 3))
        dat = sender.payload({"TORQUE_L": k % 1000, "TORQUE_R": -(k % 1000)})
        mine = receiver.check(dat, 0.01 * k).accepted
        body = False
        if body_firmware_crc(dat, 5) == dat[5]:
            idx = dat[4] & 0x0F
            body = current_idx is not None and ((current_idx + 1) & 0x0F) == idx
            current_idx = idx
        assert mine == body, k


def test_protected_frames_over_a_real_bus():
    channel = f"e2e-{uuid.uuid4()}"
    with can.Bus(interface="virtual", channel=channel) as tx, can.Bus(interface="virtual", channel=channel) as rx:
        sender, receiver = ProtectedSender(PROFILES["MM7_TX3"]), E2EReceiver(PROFILES["MM7_TX3"])
        values = {"PITCH_RATE": 12.5, "HW_INDEX": 0, "PITCH_RATE_STAT": 0, "RESERVED": 0, "AZ": 9.81, "AZ_STAT": 0}
        for k in range(20):
            if k == 10:
                sender.disturb(Disturbance("crc", "offset", value=1, count=1))
            tx.send(sender.frame(values, 0.01 * k))
        got = [receiver.check(msg.data, 0.01 * k) for k in range(20) if (msg := rx.recv(timeout=1.0)) is not None]
    assert [g.status for g in got].count(E2EStatus.ERROR) == 1 and got[10].status is E2EStatus.ERROR
    assert got[11].status is E2EStatus.OK_SOME_LOST  # MM7 profile: MaxDeltaCounter 2, one frame lost
    assert got[12].values["PITCH_RATE"] == pytest.approx(12.5, abs=0.005) and got[12].values["AZ"] == pytest.approx(
        9.81, abs=0.00125
    )
