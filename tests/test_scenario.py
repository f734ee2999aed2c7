"""Scenario files: loading, strict validation with errors that name the field, --set
overrides, the resolved TOML's round trip, and the reference and disturbance signals."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from rig.scenario import (
    SCENARIOS,
    ScenarioError,
    list_scenarios,
    load_scenario,
    plant_inputs,
    scenario_to_toml,
)


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def error_of(*args, **kwargs) -> str:  # noqa: ANN002, ANN003 - load_scenario's arguments
    with pytest.raises(ScenarioError) as info:
        load_scenario(*args, **kwargs)
    message = str(info.value)
    assert "\n" not in message
    return message


# -- the shipped scenarios -----------------------------------------------------------------------


def test_default_is_the_li_zhang_robot_under_lqr() -> None:
    s = load_scenario("default")
    p = s.plant
    assert (p.m_body, p.l_com, p.I_body_pitch, p.m_wheel, p.I_wheel, p.r_wheel, p.track) == (10, 1, 1, 0.2, 0.5, 0.5, 1)
    assert p.reaction_torque is True
    assert (s.controller.name, s.controller.rate_hz) == ("lqr", 200)
    assert (s.rig.mode, s.rig.duration, s.rig.step, s.bus.interface) == ("lockstep", 60, 0.001, "inproc")
    assert s.imu.noise_ratio == 0.01
    assert [(d.input, d.kind) for d in s.disturbance] == [("tau_dist_pitch", "sine")]


@pytest.mark.parametrize("name", list_scenarios())
def test_every_shipped_scenario_loads(name: str) -> None:
    s = load_scenario(name)
    assert s.name
    assert load_scenario(SCENARIOS / f"{name}.toml") == s


def test_the_scenarios_folder_is_not_empty() -> None:
    assert "default" in list_scenarios()


def test_every_value_in_the_default_file_is_commented() -> None:
    for line in (SCENARIOS / "default.toml").read_text().splitlines():
        if "=" in line and not line.lstrip().startswith("#"):
            assert "#" in line, line


# -- errors name the field -------------------------------------------------------------------------


def test_unknown_scenario_name() -> None:
    assert "unknown scenario 'nosuch'" in error_of("nosuch")


def test_missing_file() -> None:
    assert "not found" in error_of(Path("/nonexistent/s.toml"))


def test_toml_syntax_error_names_the_file(tmp_path: Path) -> None:
    assert "s.toml" in error_of(write(tmp_path, 'name = "x"\n[rig\n'))


def test_unknown_field(tmp_path: Path) -> None:
    path = write(tmp_path, 'name = "x"\n[rig]\ndurration = 3.0\n')
    assert "scenario field rig.durration: unknown field" in error_of(path)
    assert "scenario field colour: unknown field" in error_of(write(tmp_path, 'name = "x"\ncolour = 1\n'))


def test_unknown_plant_parameter(tmp_path: Path) -> None:
    message = error_of(write(tmp_path, 'name = "x"\n[plant]\nm_bdy = 3.0\n'))
    assert "scenario field plant.m_bdy: unknown plant parameter (did you mean m_body?)" in message


def test_ill_typed_values(tmp_path: Path) -> None:
    assert "scenario field rig.duration: Input should be a valid number" in error_of(
        write(tmp_path, 'name = "x"\n[rig]\nduration = "long"\n')
    )
    assert "scenario field plant.reaction_torque: Input should be a valid boolean" in error_of(
        write(tmp_path, 'name = "x"\n[plant]\nreaction_torque = 1\n')
    )
    assert "scenario field rig.seed: Input should be a valid integer" in error_of("default", ["rig.seed=1.5"])
    assert "scenario field rig.mode:" in error_of("default", ["rig.mode=fast"])
    assert "scenario field imu.bias.gyro:" in error_of("default", ["imu.bias.gyro=[0.0, 0.0]"])


def test_every_error_is_reported_in_one_line() -> None:
    message = error_of("default", ["plant.m_bdy=1", "rig.step=-1"])
    assert "plant.m_bdy" in message and "rig.step" in message


@pytest.mark.parametrize(
    ("table", "expected"),
    [
        (
            '{input = "F_dist_L", kind = "sine", amplitude = 1.0}',
            "disturbance.0.frequency_hz: required by a sine disturbance",
        ),
        (
            '{input = "F_dist_L", kind = "step", amplitude = 1.0, t_end = 3.0}',
            "disturbance.0.t_end: not used by a step disturbance",
        ),
        (
            '{input = "F_dist_L", kind = "pulse", amplitude = 1.0}',
            "disturbance.0.t_end: required by a pulse disturbance",
        ),
        (
            '{input = "F_dist_L", kind = "constant", amplitude = 1.0, phase = 1.0}',
            "disturbance.0.phase: not used by a constant",
        ),
        (
            '{input = "F_dist_L", kind = "pulse", amplitude = 1.0, t_start = 2.0, t_end = 1.0}',
            "disturbance.0.t_end: must be after",
        ),
        ('{input = "tau_X", kind = "constant", amplitude = 1.0}', "disturbance.0.input: 'tau_X' is not an FMU input"),
        ('{input = "F_dist_L", kind = "ramp", amplitude = 1.0}', "disturbance.0.kind: Input should be"),
    ],
)
def test_disturbance_fields_must_fit_the_kind(table: str, expected: str) -> None:
    assert f"scenario field {expected}" in error_of("default", [f"disturbance=[{table}]"])


def test_reference_steps_must_be_in_time_order() -> None:
    assert "scenario field reference.steps:" in error_of("default", ["reference.steps.0.t=30.0"])


# -- overrides -------------------------------------------------------------------------------------


def test_overrides_of_every_type() -> None:
    s = load_scenario(
        "default",
        [
            "plant.m_body=13",
            "rig.mode=realtime",  # a bare word is a string
            "reference.v=0.3",
            "plant.reaction_torque=false",
            'bus.channel="vcan0"',
            "bus.interface=socketcan",
            "controller.params.torque_limit=100",
            "disturbance.0.amplitude=2.5",
            "reference.tilt_step={t = 1.0, alpha = 0.05}",
        ],
    )
    assert s.plant.m_body == 13.0 and isinstance(s.plant.m_body, float)
    assert s.rig.mode == "realtime"
    assert s.reference.v == 0.3
    assert s.plant.reaction_torque is False
    assert (s.bus.interface, s.bus.channel) == ("socketcan", "vcan0")
    assert s.controller.params == {"torque_limit": 100}
    assert s.disturbance[0].amplitude == 2.5
    assert (s.reference.tilt_step.t, s.reference.tilt_step.alpha) == (1.0, 0.05)


def test_override_creates_a_missing_table() -> None:
    message = error_of("default", ["reference.tilt_step.t=1.0"])
    assert "scenario field reference.tilt_step.alpha: Field required" in message


@pytest.mark.parametrize(
    ("item", "expected"),
    [
        ("rig.duration", "expected section.key=value"),
        ("=3", "expected section.key=value"),
        ("rig..duration=3", "expected section.key=value"),
        ("rig.mode.x=1", "rig.mode is a value, not a table"),
        ("disturbance.5.amplitude=1", "disturbance has 1 item(s), no item '5'"),
    ],
)
def test_malformed_overrides(item: str, expected: str) -> None:
    assert expected in error_of("default", [item])


# -- the resolved scenario -------------------------------------------------------------------------

ALL_KINDS = """
name = "all-kinds"
[plant]
theta_0 = 0.5
[reference]
v = 1.0
steps = [{t = 1.0, v = -1.0}, {t = 1.0, omega = 0.25}]
tilt_step = {t = 2.0, alpha = 0.05}
[[disturbance]]
input = "F_dist_L"
kind = "constant"
amplitude = 1.5
[[disturbance]]
input = "F_dist_L"
kind = "step"
amplitude = 2.0
t_start = 1.0
[[disturbance]]
input = "F_dist_lat"
kind = "pulse"
amplitude = -30.0
t_start = 2.0
t_end = 2.1
offset = 0.5
[[disturbance]]
input = "tau_dist_pitch"
kind = "sine"
amplitude = 3.0
frequency_hz = 0.25
phase = 0.5
t_start = 1.0
t_end = 5.0
[controller]
name = "external"
params = {gains = [1.0, 2.0], mode = "fast", nested = {a = true}}
"""


@pytest.mark.parametrize("source", ["default", "all-kinds"])
def test_resolved_toml_round_trips(tmp_path: Path, source: str) -> None:
    path = "default" if source == "default" else write(tmp_path, ALL_KINDS)
    s = load_scenario(path, ["rig.seed=7", "imu.bias.acc=[0.1, -0.2, 0.3]"])
    text = scenario_to_toml(s)
    again = load_scenario(write(tmp_path, text, "resolved.toml"))
    assert again == s
    assert scenario_to_toml(again) == text
    assert "m_body = 10.0" in text  # resolved: the FMU defaults are written out


# -- signals ---------------------------------------------------------------------------------------


def test_reference_integrates_v_and_omega_over_the_default_steps() -> None:
    s = load_scenario("default")
    # v: 0 until 2 s, then 0.5; omega: 0.1 from 20 s to 40 s; theta_0 = 0.
    expected = {
        0.0: (0.0, 0.0, 0.0, 0.0),
        1.0: (0.0, 0.0, 0.0, 0.0),
        2.0: (0.0, 0.5, 0.0, 0.0),
        12.0: (5.0, 0.5, 0.0, 0.0),
        30.0: (14.0, 0.5, 1.0, 0.1),
        40.0: (19.0, 0.5, 2.0, 0.0),
        50.0: (24.0, 0.5, 2.0, 0.0),
    }
    for t, values in expected.items():
        assert s.reference_at(t) == pytest.approx(values), t


def test_reference_with_a_reversal_and_a_heading_start(tmp_path: Path) -> None:
    s = load_scenario(write(tmp_path, ALL_KINDS))
    # v = 1 until 1 s, then -1; omega 0 until 1 s, then 0.25; theta starts at the plant's theta_0 = 0.5.
    assert s.reference_at(0.5) == pytest.approx((0.5, 1.0, 0.5, 0.0))
    assert s.reference_at(3.0) == pytest.approx((1.0 - 2.0, -1.0, 0.5 + 0.5, 0.25))
    assert s.reference_at(3.0).s == pytest.approx(-1.0)


def test_disturbances_of_every_kind(tmp_path: Path) -> None:
    s = load_scenario(write(tmp_path, ALL_KINDS))
    zero = {name: 0.0 for name in plant_inputs()}

    def at(t: float) -> dict[str, float]:
        return {k: v for k, v in s.disturbances_at(t).items() if v != 0.0}

    assert set(s.disturbances_at(0.0)) == set(zero)
    assert at(0.0) == {"F_dist_L": 1.5, "F_dist_lat": 0.5}
    assert at(1.0) == pytest.approx({"F_dist_L": 3.5, "F_dist_lat": 0.5, "tau_dist_pitch": 3.0 * math.sin(0.5)})
    t = 2.05
    assert at(t) == pytest.approx(
        {
            "F_dist_L": 3.5,
            "F_dist_lat": 0.5 - 30.0,
            "tau_dist_pitch": 3.0 * math.sin(2 * math.pi * 0.25 * (t - 1.0) + 0.5),
        }
    )
    assert at(2.1)["F_dist_lat"] == 0.5  # the pulse ends at t_end
    assert "tau_dist_pitch" not in at(5.0)  # so does the sine


def test_no_disturbances_gives_zeros() -> None:
    s = load_scenario("default", ["disturbance=[]"])
    assert s.disturbances_at(3.0) == {name: 0.0 for name in plant_inputs()}


def test_references_at_many_times_are_reference_at_each() -> None:
    """The record's tracking metrics take the references of all rows at once: the same numbers,
    to the bit, as the controller's one-at-a-time profile, at and around every step time."""
    s = load_scenario("default")
    steps = [step.t for step in s.reference.steps]
    assert steps, "the default scenario has reference steps"
    t = np.sort(np.concatenate([np.linspace(-0.5, s.rig.duration + 1, 3001), steps, np.nextafter(steps, 0)]))
    one_by_one = np.array([s.reference_at(x) for x in t])
    assert np.array_equal(s.references_at(t), one_by_one)
