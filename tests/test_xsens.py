"""The emulated Xsens MTi: frames decode (with cantools, from the DBC) to the plant's truth."""

from __future__ import annotations

import math

import cantools
import numpy as np
import pytest

from can_dbc import DBC_DIR
from rig.devices.xsens import XsensMTi

DBC = cantools.database.load_file(DBC_DIR / "xsens_mti.dbc")
LSB = {
    "Roll": 2**-7,
    "Pitch": 2**-7,
    "Yaw": 2**-7,
    "GyrX": 2**-9,
    "GyrY": 2**-9,
    "GyrZ": 2**-9,
    "AccX": 2**-8,
    "AccY": 2**-8,
    "AccZ": 2**-8,
    "Q": 2**-15,
}
GYRO, ACCEL = [0.1, -0.4, 0.25], [0.3, -0.2, 9.7]


def samples(frames) -> list[dict[str, float]]:
    """Group the frames by sample (GroupCounter), as a receiver would; one dict per sample."""
    out: list[dict[str, float]] = []
    for frame in frames:
        m = DBC.get_message_by_frame_id(frame.arbitration_id)
        values = m.decode(frame.data)
        if m.name == "SampleTime":
            out.append({"t": frame.timestamp})
        assert out[-1]["t"] == frame.timestamp  # every frame of a sample carries its time
        out[-1].update(values)
    return out


def rotation(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


def quaternion_matrix(q0: float, q1: float, q2: float, q3: float) -> np.ndarray:
    return np.array(
        [
            [1 - 2 * (q2 * q2 + q3 * q3), 2 * (q1 * q2 - q0 * q3), 2 * (q1 * q3 + q0 * q2)],
            [2 * (q1 * q2 + q0 * q3), 1 - 2 * (q1 * q1 + q3 * q3), 2 * (q2 * q3 - q0 * q1)],
            [2 * (q1 * q3 - q0 * q2), 2 * (q2 * q3 + q0 * q1), 1 - 2 * (q1 * q1 + q2 * q2)],
        ]
    )


def test_a_sample_is_the_seven_frames_with_status_at_10_hz() -> None:
    imu = XsensMTi()
    frames = imu.update(0.2, 0.0, 0.0, GYRO, ACCEL)
    got = samples(frames)
    assert len(got) == 41  # 0, 5, ..., 200 ms
    assert [s["t"] for s in got] == pytest.approx([k * 0.005 for k in range(41)])
    assert [s["GroupCounter"] for s in got] == list(range(41))
    assert [s["SampleTime"] for s in got] == pytest.approx([k * 0.005 for k in range(41)])  # 100 us ticks
    with_status = [k for k, s in enumerate(got) if "StatusWord" in s]
    assert with_status == [0, 20, 40] and got[0]["StatusWord"] == 0b11
    ids = [f.arbitration_id for f in frames[:7]]
    assert ids == sorted(ids) == [0x005, 0x006, 0x011, 0x021, 0x022, 0x032, 0x034]


def test_frames_decode_to_the_truth_within_quantisation() -> None:
    theta, alpha = 2.5, 0.2
    s = samples(XsensMTi().update(0.0, theta, alpha, GYRO, ACCEL))[0]
    truth = {
        "Roll": 0.0,
        "Pitch": math.degrees(alpha),
        "Yaw": math.degrees(theta),
        "GyrX": GYRO[0],
        "GyrY": GYRO[1],
        "GyrZ": GYRO[2],
        "AccX": ACCEL[0],
        "AccY": ACCEL[1],
        "AccZ": ACCEL[2],
    }
    for channel, value in truth.items():
        assert abs(s[channel] - value) <= LSB[channel] / 2 + 1e-12, channel


def test_pitch_sign_tilt_forward_is_positive_pitch() -> None:
    """alpha > 0: CoM ahead of the axle, a right-handed rotation about the left (y) axis, nose down."""
    alpha = 0.3
    s = samples(XsensMTi().update(0.0, 0.0, alpha, GYRO, ACCEL))[0]
    assert s["Pitch"] == pytest.approx(math.degrees(alpha), abs=LSB["Pitch"])
    assert (s["Q0"], s["Q1"], s["Q2"], s["Q3"]) == pytest.approx(
        (math.cos(alpha / 2), 0, math.sin(alpha / 2), 0), abs=LSB["Q"]
    )
    r = quaternion_matrix(s["Q0"], s["Q1"], s["Q2"], s["Q3"])
    body_up, body_forward = r @ [0, 0, 1], r @ [1, 0, 0]
    assert body_up[0] > 0 and body_forward[2] < 0  # the body leans forward (east), its nose points down


def test_quaternion_matches_euler_angles() -> None:
    rng = np.random.default_rng(5)
    imu = XsensMTi(noise_std={"Roll": 2.0, "Pitch": 2.0, "Yaw": 2.0})
    for k in range(50):
        theta, alpha = float(rng.uniform(-10, 10)), float(rng.uniform(-1.2, 1.2))
        for s in samples(imu.update(k * 0.01, theta, alpha, GYRO, ACCEL)):
            from_euler = rotation(*(math.radians(s[a]) for a in ("Roll", "Pitch", "Yaw")))
            from_q = quaternion_matrix(s["Q0"], s["Q1"], s["Q2"], s["Q3"])
            assert from_q == pytest.approx(from_euler, abs=2e-4)
            assert -180 <= s["Yaw"] < 180 and -90 <= s["Pitch"] <= 90


def test_quaternion_keeps_q0_non_negative_across_the_yaw_wrap() -> None:
    imu = XsensMTi(noise_std={"Yaw": 1.0})
    got = samples(imu.update(1.0, math.pi - 1e-3, 0.0, GYRO, ACCEL))
    assert {s["Yaw"] > 0 for s in got} == {True, False}  # the noisy heading straddles +-180 deg
    assert all(s["Q0"] >= 0 for s in got)


def test_quaternion_and_rates_saturate_instead_of_wrapping() -> None:
    s = samples(XsensMTi().update(0.0, 0.0, 0.0, [100.0, -100.0, 0.0], [0.0, 0.0, 200.0]))[0]
    assert s["Q0"] == 32767 * LSB["Q"]  # q0 = 1 does not fit int16 at 2^-15: it clips, not wraps to -1
    assert s["GyrX"] == 32767 * LSB["GyrX"] and s["GyrY"] == -32768 * LSB["GyrY"]
    assert s["AccZ"] == 32767 * LSB["AccZ"]


def test_noise_bias_and_noise_to_signal_ratio() -> None:
    imu = XsensMTi(seed=1, noise_ratio=0.05, noise_std={"GyrX": 0.02}, bias={"AccX": 0.5})
    got = samples(imu.update(20.0, 0.0, 0.1, [0.0, 2.0, 0.0], [0.0, 0.0, 9.81]))
    gyr_x = np.array([s["GyrX"] for s in got])
    gyr_y = np.array([s["GyrY"] for s in got])
    acc_x = np.array([s["AccX"] for s in got])
    assert len(got) == 4001
    assert gyr_x.mean() == pytest.approx(0.0, abs=0.002) and gyr_x.std() == pytest.approx(0.02, rel=0.05)
    assert gyr_y.mean() == pytest.approx(2.0, abs=0.01) and gyr_y.std() == pytest.approx(0.05 * 2.0, rel=0.05)
    assert acc_x.mean() == pytest.approx(0.5, abs=LSB["AccX"]) and acc_x.std() < LSB["AccX"]


def test_same_seed_gives_identical_frames() -> None:
    def run(seed: int) -> list[tuple[float, int, bytes]]:
        imu = XsensMTi(seed=seed, noise_ratio=0.05, noise_std={"Yaw": 0.5})
        return [(f.timestamp, f.arbitration_id, bytes(f.data)) for f in imu.update(1.0, 0.4, 0.1, GYRO, ACCEL)]

    assert run(7) == run(7)
    assert run(7) != run(8)


def test_sample_clock_is_the_imus_own() -> None:
    imu = XsensMTi(rate_hz=400, phase=0.0007)
    stamps = []
    t = 0.0
    for dt in np.random.default_rng(2).uniform(0.0002, 0.004, 400):
        t += float(dt)
        stamps += [f.timestamp for f in imu.update(t, 0.0, 0.0, GYRO, ACCEL) if f.arbitration_id == 0x005]
    assert stamps[0] == pytest.approx(0.0007)
    assert np.diff(stamps) == pytest.approx(0.0025)


def test_unknown_noise_channel_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown channels"):
        XsensMTi(noise_std={"GyroX": 0.1})
