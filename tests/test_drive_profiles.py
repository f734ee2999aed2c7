"""Every shipped control law balances the default robot and tracks on every drive profile: the
profiles change the wire and the drives, never what the controller can do with them. And the rest
of the rig sees every profile's frames: the record reader, the frame faults, the run assertions."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from can_dbc.codec import rig_database
from controllers.config import NodeConfig
from controllers.drives import ADAPTERS, DriveProfileError
from rig.devices.profiles import PROFILES, build_drives, frame_profiles
from rig.errors import FaultError, ScenarioError
from rig.faults.frames import bus_frames
from rig.faults.injector import FaultInjector
from rig.faults.parse import parse_fault
from rig.loop.run import run_scenario
from rig.record.reader import RunReader, read_csv
from rig.scenario import load_scenario
from rig.scenario.files import with_faults
from rig.testing.assertions import RequirementError, Run


def test_the_rig_and_the_controllers_know_the_same_profiles() -> None:
    assert set(PROFILES) == set(ADAPTERS) == {"odrive", "mit", "cia402"}


def test_a_node_config_names_the_profile_it_cannot_speak() -> None:
    doc = load_scenario("default", ["rig.telemetry=false"]).model_dump()
    with pytest.raises(DriveProfileError, match=r"drives.profile: the controllers speak .*, not 'cheetah'"):
        NodeConfig.from_scenario({**doc, "drives": {**doc["drives"], "profile": "cheetah"}})


# A drive-off at 1 s and a turn from 4 s, within 8 s. Li & Zhang's law tracks the tilt and the
# heading only (its reference has no speed: section 6), and runs its 200 Hz retune AT_200HZ: the
# published gains, the law's defaults, diverge at the rig's 200 Hz and leave the robot to the
# drives' clipped bang-bang (that, not the profile, was the "2 m/s off on MIT": its drift is
# chaotic and differs from profile to profile). Measured (odrive, mit, cia402): tilt max 0.077-0.114
# (li-zhang 0.0004), heading error after 6 s under 0.0021 rad, speed error after 6 s under 0.101 m/s.
TRACKING = ["rig.duration=8", "rig.telemetry=false", "reference.steps=[{t = 1.0, v = 0.5}, {t = 4.0, omega = 0.2}]"]
LI_ZHANG_AT_200HZ = "controller.params={Kp = [200.0, 30.0], Lambda1 = [5.0, 1.0], boundary_layer = 0.2}"


@pytest.mark.parametrize("profile", ["odrive", "mit", "cia402"])
@pytest.mark.parametrize("law", ["lqr", "pid", "li-zhang", "dao"])
def test_every_law_balances_and_tracks_on_every_profile(
    built_fmus: None, tmp_path: Path, profile: str, law: str
) -> None:
    params = [LI_ZHANG_AT_200HZ] if law == "li-zhang" else []
    scenario = load_scenario("default", [*TRACKING, f"drives.profile={profile}", f"controller.name={law}", *params])
    result = run_scenario(scenario, out=tmp_path / "run", report=False)
    s = result.summary
    assert s["status"] == "completed" and not s["metrics"]["fell"], s["metrics"]
    assert all(d["armed"] and d["counters"]["arms"] == 1 for d in s["drives"].values())
    plant = read_csv(result.folder / "plant.csv", ["time", "alpha", "theta", "v"])
    ref = scenario.references_at(plant["time"])
    late = plant["time"] >= 6.0
    heading = np.remainder(plant["theta"] - ref[:, 2] + math.pi, 2 * math.pi) - math.pi
    assert np.abs(plant["alpha"]).max() < (0.01 if law == "li-zhang" else 0.15)
    assert np.abs(heading[late]).max() < 0.01, "tracks the turn"
    if law != "li-zhang":
        assert np.abs(plant["v"] - ref[:, 1])[late].max() < 0.15, "tracks the speed"


def _plant_after(plant: dict[str, np.ndarray], t: np.ndarray, column: str) -> np.ndarray:
    """plant.csv's `column` 2 ms after each time: a frame at t reaches the drives at the next
    step, whose inputs plant.csv writes at that step's end."""
    return plant[column][np.searchsorted(plant["time"], t - 1e-9) + 2]


def _stream(record: RunReader, name: str, *signals: str) -> tuple[np.ndarray, ...]:
    frames = [(t, v) for t, v in record.frames[name] if signals[0] in v]
    return np.array([t for t, _ in frames]), *(np.array([v[s] for _, v in frames]) for s in signals)


@pytest.mark.parametrize("profile", ["mit", "cia402"])
def test_the_bus_log_decodes_with_the_profiles_description_and_agrees_with_the_plant(
    built_fmus: None, tmp_path: Path, profile: str
) -> None:
    """bus.blf read back (RunReader: can_dbc.mit for MIT, the EDS's PDO mapping for CiA 402) says
    what plant.csv says of each wheel, to the frame's resolution: the encoder's angle and rate
    relative to the body, and the torque the drive gave."""
    scenario = load_scenario("default", [f"drives.profile={profile}", "rig.duration=4", "rig.telemetry=false"])
    record = RunReader(run_scenario(scenario, out=tmp_path / "run", report=False).folder)
    plant = record.plant.read(["time", "phi_L", "phi_dot_L", "tau_L"])
    if profile == "mit":
        t, p, v = _stream(record, "MIT_L_reply", "p", "v")
        rows = np.searchsorted(plant["time"], t - 1e-9)
        wrapped = (plant["phi_L"][rows] + 12.5) % 25.0 - 12.5
        assert np.abs(p - wrapped).max() < 1e-3  # 16 bits over 25 rad and a 16384-count encoder
        assert np.abs(v - plant["phi_dot_L"][rows]).max() < 0.0123  # half a 12-bit step over 100 rad/s
        t, t_ff = _stream(record, "MIT_L_command", "t_ff")
        torque = t_ff
    else:
        cpr, rated = scenario.drives.encoder_cpr, scenario.drives.cia402.rated_torque
        t, position, velocity = _stream(record, "CiA402_L_TPDO2", "Position actual value", "Velocity actual value")
        rows = np.searchsorted(plant["time"], t - 1e-9)
        assert np.abs(position / cpr * math.tau - plant["phi_L"][rows]).max() < 1.01 * math.tau / cpr
        assert np.abs(velocity / cpr * math.tau - plant["phi_dot_L"][rows]).max() < math.tau / cpr
        t, actual = _stream(record, "CiA402_L_TPDO1", "Torque actual value")
        torque = actual / 1000 * rated  # per mille of the rated torque
    assert np.abs(plant["phi_L"]).max() > 0.5 and np.abs(torque).max() > 1.0, "the wheel moved, under torque"
    assert np.abs(torque - _plant_after(plant, t, "tau_L")).max() < 1e-9


@pytest.mark.parametrize("profile", ["mit", "cia402"])
def test_the_drives_go_idle_when_the_controller_stops_on_every_profile(
    built_fmus: None, tmp_path: Path, profile: str
) -> None:
    """The pytest plugin's `run.drive(side).is_idle_within` by the profile's own sign: a CiA 402
    drive's fault and its EMCY (its SYNC lost for 3 periods: 15 ms, before the 0.1 s RPDO
    deadline), the MIT motor's CAN timeout (no torque, 0.1 s)."""
    overrides = [f"drives.profile={profile}", "rig.duration=3", "rig.telemetry=false", "controller.stop_sending_at=2.0"]
    run = Run(run_scenario(load_scenario("default", overrides), out=tmp_path / "run", report=False).folder)
    for side in ("left", "right"):
        run.drive(side).is_idle_within(0.11, after=2.0)
    with pytest.raises(RequirementError, match=rf"the left drive \({profile}\) must be .* within 5 ms after t = 2 s"):
        run.drive("left").is_idle_within(0.005, after=2.0)
    with pytest.raises(KeyError, match="no drive 'L'"):
        run.drive("L")


def _drives(profile: str) -> dict:
    doc = load_scenario("default", [f"drives.profile={profile}"]).drives.model_dump()
    return build_drives(doc, rig_database())


@pytest.mark.parametrize(
    "profile, fault, ids, direction",
    [
        ("cia402", "drop:TPDO2", {0x281, 0x282}, ("tx",)),
        ("cia402", "delay:CiA402_R_RPDO1:delay=0.001", {0x202}, ("rx",)),
        ("cia402", "drop:SYNC", {0x080}, ("rx",)),
        ("cia402", "corrupt:0x181", {0x181}, ("tx",)),
        ("mit", "drop:reply", {0x000}, ("tx",)),
        ("mit", "corrupt:MIT_L_command", {0x001}, ("rx",)),
        ("odrive", "drop:Get_Encoder_Estimates", {0x109, 0x129}, ("tx",)),
    ],
)
def test_frame_faults_name_the_frames_of_the_runs_profile(profile: str, fault: str, ids: set, direction: tuple) -> None:
    slot = FaultInjector([parse_fault(fault)], drives=_drives(profile)).slots[0]
    assert (set(slot.ids), slot.directions) == (ids, direction)


def test_frame_faults_of_another_profile_are_refused_naming_it() -> None:
    with pytest.raises(
        ScenarioError,
        match=r"fault.0.message: 'Get_Encoder_Estimates' is a frame of drives.profile 'odrive', not of 'cia402'",
    ):
        with_faults(load_scenario("default", ["drives.profile=cia402"]), ["drop:Get_Encoder_Estimates"])
    with pytest.raises(ScenarioError, match=r"'TPDO2' is a frame of drives.profile 'cia402', not of 'mit'"):
        with_faults(load_scenario("default", ["drives.profile=mit"]), ["drop:TPDO2"])
    with pytest.raises(FaultError, match=r"'Axis8_Heartbeat' is a frame of drives.profile 'odrive', not of this run's"):
        FaultInjector([parse_fault("drop:Axis8_Heartbeat")], drives=_drives("cia402"))
    with pytest.raises(FaultError, match=r"no frame 'MIT_L_reply' on this run's bus .*\(did you mean reply\?\)"):
        FaultInjector([parse_fault("drop:MIT_L_reply")], drives=_drives("mit"))  # one ID for both motors
    with pytest.raises(FaultError, match="no frame with ID 0x109 on this run's bus"):
        FaultInjector([parse_fault("drop:0x109")], drives=_drives("cia402"))


@pytest.mark.parametrize("profile", ["odrive", "mit", "cia402"])
def test_a_profiles_frame_names_are_its_drives_frames(profile: str) -> None:
    """What a scenario checks a fault's message against before the run is what the run's drives have."""
    db = rig_database()
    names = set(bus_frames(db, _drives(profile))) - {m.name for m in db.messages if "MTi" in m.senders}
    assert names <= PROFILES[profile].frame_names(db)
    assert all(frame_profiles(db, name) == (profile,) for name in names)
