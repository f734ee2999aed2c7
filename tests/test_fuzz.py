"""Property-based tests (hypothesis): what arrives from a bus or a file is arbitrary, and the rig
and the controller must take any of it without an exception they do not document.

- `Codec.decode` decodes any payload at least as long as its message exactly as cantools does,
  and refuses a shorter one with struct.error (its callers check the DLC first);
- `ControllerNode.handle` takes any frame a bus can carry (any ID, standard or extended, remote
  or error, DLC 0-8 with as many bytes) without raising, counting what it drops;
- `load_scenario` loads any TOML document or raises ScenarioError naming a field (or saying the
  TOML is bad); `--set` overrides likewise;
- `parse_fault` parses any string or raises FaultError naming the fault.
"""

from __future__ import annotations

import math
import struct
import tempfile
import uuid
from pathlib import Path

import can
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from can_dbc.codec import rig_database
from can_dbc.protected import protected_database
from rig.faults import FaultError, format_fault, parse_fault
from rig.loop.run import controller_node
from rig.scenario import PlantParameters, Scenario, ScenarioError, load_scenario

FAST = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
DB = protected_database()  # the rig's messages and the protected profile's
CODECS = [DB.codec(m.name) for m in DB.messages]
CANTOOLS = {m.name: m for m in DB.messages}
SCENARIO = load_scenario("default")
NODE_IDS = sorted({m.frame_id for m in rig_database().messages})


def same(a: float, b: float) -> bool:
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))


@FAST
@given(st.sampled_from(CODECS), st.data())
def test_codec_decodes_any_payload_as_cantools_does(codec, data):
    payload = data.draw(st.binary(min_size=codec.length, max_size=max(codec.length, 8)))
    got = codec.decode(payload)
    expected = CANTOOLS[codec.name].decode(payload[: codec.length], decode_choices=False)
    assert got.keys() == expected.keys()
    assert all(same(got[k], expected[k]) for k in got), (got, expected)


@FAST
@given(st.sampled_from([c for c in CODECS if c.length]), st.data())
def test_codec_refuses_a_short_payload_clearly(codec, data):
    payload = data.draw(st.binary(max_size=codec.length - 1))
    with pytest.raises(struct.error, match="requires a buffer of at least"):
        codec.decode(payload)


def frames() -> st.SearchStrategy[can.Message]:
    """Any frame a CAN bus can deliver: its DLC is its data length (0-8)."""

    @st.composite
    def frame(draw) -> can.Message:
        extended = draw(st.booleans())
        arbitration_id = draw(st.sampled_from(NODE_IDS) | st.integers(0, 0x1FFFFFFF if extended else 0x7FF))
        remote = draw(st.booleans())
        data = b"" if remote else draw(st.binary(max_size=8))
        return can.Message(
            arbitration_id=arbitration_id,
            is_extended_id=extended,
            is_remote_frame=remote,
            is_error_frame=draw(st.booleans()) and not remote,
            data=data,
            dlc=draw(st.integers(0, 8)) if remote else None,
        )

    return frame()


@FAST
@given(st.lists(frames(), max_size=40))
def test_the_controller_node_takes_any_frame(msgs):
    with can.Bus(interface="virtual", channel=f"fuzz-{uuid.uuid4()}") as bus:
        node = controller_node(SCENARIO, bus)
        node.start(0.0)
        for k, msg in enumerate(msgs):
            node.handle(msg, 0.001 * k)
            node.check_stale(0.001 * k)


def test_a_frame_with_fewer_bytes_than_its_dlc_is_counted_not_decoded():
    """A python-can Message whose DLC field exceeds its data (no real bus delivers one)."""
    with can.Bus(interface="virtual", channel=f"fuzz-{uuid.uuid4()}") as bus:
        node = controller_node(SCENARIO, bus)
        encoder = rig_database().message("Axis8_Get_Encoder_Estimates").frame_id  # an 8-byte message
        node.handle(can.Message(arbitration_id=encoder, is_extended_id=False, dlc=8, data=b"\x01"), 0.0)
        assert node.counters["bad_dlc:Axis8_Get_Encoder_Estimates"] == 1


# -- scenario files -------------------------------------------------------------------------------------

TOML_SCALARS = (
    st.booleans()
    | st.integers(-(2**63), 2**63 - 1)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12)
)
ONE_LINE = st.characters(blacklist_categories=("Cc", "Zl", "Zp", "Cs"))
KEYS = st.text(ONE_LINE, min_size=1, max_size=8)
TOML_VALUES = st.recursive(
    TOML_SCALARS,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(KEYS, inner, max_size=4),
    max_leaves=12,
)
# Field names of the real schema, so that the documents reach the validators, not only "unknown field".
FIELDS = {
    "plant": list(PlantParameters.model_fields),
    "reference": ["v", "omega", "steps", "tilt_step"],
    "imu": ["rate_hz", "noise_ratio", "noise_std", "bias"],
    "drives": [
        "watchdog_timeout",
        "current_limit",
        "torque_constant",
        "current_time_constant",
        "encoder_cpr",
        "bus_voltage",
        "phase_L",
        "phase_R",
        "feedback",
    ],
    "bus": ["interface", "channel", "bitrate", "log_format"],
    "rig": ["mode", "step", "duration", "seed", "command_latency", "lockstep_timeout", "overrun", "telemetry"],
    "controller": ["name", "rate_hz", "params", "stop_sending_at"],
}
DISTURBANCE = st.fixed_dictionaries(
    {
        "input": st.sampled_from(["F_dist_L", "tau_dist_pitch", "nope"]) | st.text(max_size=6),
        "kind": st.sampled_from(["constant", "step", "pulse", "sine", "ramp"]),
        "amplitude": TOML_SCALARS,
    },
    optional={
        "t_start": TOML_SCALARS,
        "t_end": TOML_SCALARS,
        "frequency_hz": TOML_SCALARS,
        "phase": TOML_SCALARS,
        "offset": TOML_SCALARS,
    },
)


def table(section: str) -> st.SearchStrategy[dict]:
    keys = st.sampled_from(FIELDS[section]) | KEYS
    return st.dictionaries(keys, TOML_VALUES, max_size=4)


DOCUMENTS = st.fixed_dictionaries(
    {},
    optional={
        "name": TOML_SCALARS,
        "description": TOML_SCALARS,
        "disturbance": st.lists(DISTURBANCE, max_size=3),
        **{section: table(section) for section in FIELDS},
        "extra": TOML_VALUES,
    },
)


@pytest.fixture(scope="module")
def scenario_file():
    with tempfile.TemporaryDirectory() as folder:
        yield Path(folder) / "fuzz.toml"


def check_loads_or_names_a_field(path: Path, overrides: list[str] = ()) -> None:
    try:
        scenario = load_scenario(path, overrides)
    except ScenarioError as e:
        message = str(e)
        assert "\n" not in message
        assert "scenario field " in message or "not valid TOML" in message or message.startswith("--set "), message
    else:
        assert isinstance(scenario, Scenario)


@FAST
@given(DOCUMENTS | DOCUMENTS.map(lambda doc: doc | {"name": "fuzz"}))
def test_load_scenario_takes_any_toml_document(scenario_file, doc):
    scenario_file.write_text(tomli_w.dumps(doc))
    check_loads_or_names_a_field(scenario_file)


def test_an_unknown_key_with_a_line_break(scenario_file):
    scenario_file.write_text(tomli_w.dumps({"name": "x", "plant": {"m_\nbody": 1.0}}))
    check_loads_or_names_a_field(scenario_file)


@FAST
@given(st.text(max_size=200))
def test_load_scenario_takes_any_text(scenario_file, text):
    scenario_file.write_text(text)
    check_loads_or_names_a_field(scenario_file)


@FAST
@given(
    st.lists(
        st.text(ONE_LINE, max_size=30)
        | st.builds(
            lambda k, v: f"{k}={v}",
            st.sampled_from(
                [
                    "plant.m_body",
                    "rig.duration",
                    "disturbance.0.amplitude",
                    "bus",
                    "rig.mode.x",
                    "imu.bias.gyro",
                    "a.b.c",
                ]
            ),
            st.text(max_size=10),
        ),
        max_size=3,
    )
)
def test_overrides_load_or_name_a_field(scenario_file, overrides):
    scenario_file.write_text('name = "fuzz"\n[[disturbance]]\ninput = "F_dist_L"\nkind = "constant"\namplitude = 1.0\n')
    check_loads_or_names_a_field(scenario_file, overrides)


# -- fault strings --------------------------------------------------------------------------------------


@FAST
@given(
    st.text(max_size=60)
    | st.builds(
        ":".join,
        st.lists(
            st.sampled_from(
                [
                    "drop",
                    "delay",
                    "babble",
                    "push",
                    "ice",
                    "Get_Torques",
                    "L",
                    "p=0.5",
                    "p=2",
                    "t=1-2",
                    "t=2-1",
                    "count=0",
                    "rate=10",
                    "delay=0.1",
                    "force=3",
                    "mu_static=0.2",
                    "mu_kinetic=0.3",
                    "x=1",
                    "",
                ]
            ),
            min_size=1,
            max_size=5,
        ),
    )
)
def test_parse_fault_parses_or_names_the_fault(text):
    try:
        fault = parse_fault(text)
    except FaultError as e:
        assert str(e).startswith(f"fault {text.strip()!r}: ") or str(e).startswith("fault ")  # noqa: PT017 - hypothesis: the exception's message is the property
    else:
        assert parse_fault(format_fault(fault)) == fault
