"""Scenarios: what one rig run simulates, read from a TOML file and validated.

A scenario names every value a run depends on (plant parameters and initial
state, references, disturbances, sensor and drive emulation, bus, stepping,
controller), so that a run folder's resolved `scenario.toml` is enough to repeat
it. Validation is strict (unknown keys and ill-typed values are errors that name
the field) because a misspelt key that is silently ignored makes a test pass
for the wrong robot.

The `[plant]` table's keys are the FMU's parameters, read from
`fmu/variables.toml`, so a new FMU parameter is a scenario field without
touching this module.
"""

from __future__ import annotations

import difflib
import functools
import math
import re
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Annotated, Any, Literal

if TYPE_CHECKING:
    import numpy as np

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    NonNegativeFloat,
    NonNegativeInt,
    PositiveFloat,
    PositiveInt,
    PrivateAttr,
    create_model,
    model_validator,
)

from can_dbc.bus import INPROC
from can_dbc.codec import rig_database
from controllers.laws import ControllerError, check_params
from controllers.reference import Reference, ReferenceProfile
from rig.devices.profiles import PROFILES
from rig.faults import Fault
from rig.plant.fmu import refusal
from rig.plant.resources import variables_path
from rig.plant.variables import ModelInfo, load_model_info


@functools.cache
def model_info() -> ModelInfo:
    """The plant FMU's interface, which the `[plant]` table and the disturbance inputs follow."""
    return load_model_info(variables_path())


def plant_inputs() -> tuple[str, ...]:
    return tuple(v.name for v in model_info().variables if v.kind == "input")


class _Table(BaseModel):
    """A scenario table: unknown keys are errors, and no silent coercion ("1" is not 1)."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


def _field_error(field: str, message: str) -> ValueError:
    """A cross-field error from a table's validator, formatted as `table.field: message`."""
    return ValueError(f"{field}: {message}")


# -- [plant] -----------------------------------------------------------------------------------


def _plant_table() -> type[_Table]:
    fields: dict[str, Any] = {}
    for v in model_info().variables:
        if v.kind == "parameter":
            unit = f" [{v.unit}]" if v.unit else ""
            fields[v.name] = (bool if v.type == "boolean" else float, Field(v.start, description=v.description + unit))
    return create_model(
        "PlantParameters", __base__=_Table, __doc__="The FMU's parameters, defaulting to its start values.", **fields
    )


PlantParameters = _plant_table()


# -- [reference] -------------------------------------------------------------------------------


class ReferenceStepTable(_Table):
    """From time t on, the speed and/or yaw-rate reference takes a new value."""

    t: NonNegativeFloat
    v: float | None = None
    omega: float | None = None

    @model_validator(mode="after")
    def _changes_something(self) -> ReferenceStepTable:
        if self.v is None and self.omega is None:
            raise _field_error("v", "a reference step sets v, omega or both")
        return self


class TiltStepTable(_Table):
    """A tilt step test: at time t the rig pushes the body's pitch for TILT_STEP_PULSE s, hard
    enough that a body with no motor torque would have tilted by `alpha` [rad] at its end."""

    t: NonNegativeFloat
    alpha: float


class ReferenceTable(_Table):
    v: float = 0.0  # forward speed [m/s] from t = 0
    omega: float = 0.0  # yaw rate [rad/s] from t = 0
    s_0: float = 0.0  # distance reference at t = 0 [m] (the robot starts at distance 0)
    theta_0: float | None = None  # heading reference at t = 0 [rad]; default: the plant's theta_0
    steps: list[ReferenceStepTable] = []
    tilt_step: TiltStepTable | None = None

    @model_validator(mode="after")
    def _steps_in_order(self) -> ReferenceTable:
        times = [s.t for s in self.steps]
        if times != sorted(times):
            raise _field_error("steps", f"times must not decrease, got {times}")
        return self


# -- [[disturbance]] ---------------------------------------------------------------------------

# The timing fields each kind uses; giving another is an error, not silently ignored.
_KIND_FIELDS = {
    "constant": (),
    "step": ("t_start",),
    "pulse": ("t_start", "t_end"),
    "sine": ("t_start", "t_end", "frequency_hz", "phase"),
}
_KIND_REQUIRES = {"pulse": ("t_end",), "sine": ("frequency_hz",)}


class DisturbanceTable(_Table):
    """offset + amplitude * shape(t), added to one FMU input.

    constant: shape 1 always; step: 1 from t_start; pulse: 1 on [t_start, t_end);
    sine: sin(2 pi frequency_hz (t - t_start) + phase) on [t_start, t_end) (t_end optional).
    The offset applies at all times.
    """

    input: str
    kind: Literal["constant", "step", "pulse", "sine"]
    amplitude: float
    offset: float = 0.0
    t_start: NonNegativeFloat | None = None  # default 0
    t_end: float | None = None  # default: the end of the run
    frequency_hz: PositiveFloat | None = None
    phase: float | None = None  # [rad], default 0

    @model_validator(mode="after")
    def _fields_fit_kind(self) -> DisturbanceTable:
        if self.input not in plant_inputs():
            raise _field_error("input", f"{self.input!r} is not an FMU input; one of {list(plant_inputs())}")
        for name in ("t_start", "t_end", "frequency_hz", "phase"):
            if getattr(self, name) is not None and name not in _KIND_FIELDS[self.kind]:
                raise _field_error(name, f"not used by a {self.kind} disturbance")
        for name in _KIND_REQUIRES.get(self.kind, ()):
            if getattr(self, name) is None:
                raise _field_error(name, f"required by a {self.kind} disturbance")
        if self.t_end is not None and self.t_end <= (self.t_start or 0.0):
            raise _field_error("t_end", f"must be after t_start ({self.t_start or 0.0})")
        return self


class _DisturbanceBank:
    """All disturbances, precomputed as plain tuples: an evaluation runs at every plant step,
    and for the few signals a scenario has, a Python loop beats NumPy's per-call overhead."""

    def __init__(self, disturbances: Sequence[DisturbanceTable], inputs: Sequence[str]) -> None:
        self.inputs = tuple(inputs)
        self._terms = tuple(
            (
                d.input,
                d.offset,
                d.amplitude,
                -math.inf if d.kind == "constant" else d.t_start or 0.0,  # on from
                math.inf if d.t_end is None else d.t_end,  # off from
                d.kind == "sine",
                2 * math.pi * (d.frequency_hz or 0.0),
                d.t_start or 0.0,  # the sine's time origin
                d.phase or 0.0,
            )
            for d in disturbances
        )

    def at(self, t: float) -> dict[str, float]:
        values = dict.fromkeys(self.inputs, 0.0)
        for name, offset, amplitude, on, off, sine, w, origin, phase in self._terms:
            shape = (math.sin(w * (t - origin) + phase) if sine else 1.0) if on <= t < off else 0.0
            values[name] += offset + amplitude * shape
        return values


# -- sensor, drives, bus, stepping, controller -------------------------------------------------

Vector3 = Annotated[list[float], Field(min_length=3, max_length=3)]  # body x, y, z


class ImuNoiseTable(_Table):
    """Standard deviation of white noise added to each channel group."""

    gyro: NonNegativeFloat = 0.0  # [rad/s]
    acc: NonNegativeFloat = 0.0  # [m/s^2]
    euler: NonNegativeFloat = 0.0  # [rad]


class ImuBiasTable(_Table):
    gyro: Vector3 = [0.0, 0.0, 0.0]  # [rad/s]
    acc: Vector3 = [0.0, 0.0, 0.0]  # [m/s^2]


class ImuTable(_Table):
    rate_hz: PositiveFloat = 200.0
    noise_ratio: NonNegativeFloat = 0.0  # noise std as a fraction of each signal's magnitude
    noise_std: ImuNoiseTable = ImuNoiseTable()
    bias: ImuBiasTable = ImuBiasTable()


class DriveFeedbackTable(_Table):
    """Cycle time [s] of each cyclic frame of a drive; 0 turns the frame off (ODrive's rate 0)."""

    encoder: NonNegativeFloat = 0.005  # Get_Encoder_Estimates
    torques: NonNegativeFloat = 0.01  # Get_Torques
    iq: NonNegativeFloat = 0.01  # Get_Iq
    heartbeat: NonNegativeFloat = 0.1  # Heartbeat
    error: NonNegativeFloat = 0.1  # Get_Error
    bus_voltage: NonNegativeFloat = 0.1  # Get_Bus_Voltage_Current


CanId = Annotated[int, Field(ge=0, le=0x7FF)]  # a standard (11-bit) CAN ID


class MitTable(_Table):
    """The MIT-mode motors (profile "mit"): their CAN IDs and their vendor's ranges (the
    defaults: CubeMars AK80-9), and the drive's own loop."""

    node_L: CanId = 1  # the left motor's ID: its commands, and byte 0 of its replies
    node_R: CanId = 2
    master_id: CanId = 0  # the ID both motors reply on
    p_max: PositiveFloat = 12.5  # [rad] position range +-p_max
    v_max: PositiveFloat = 50.0  # [rad/s]
    kp_max: PositiveFloat = 500.0  # [N m/rad] kp range 0..kp_max
    kd_max: PositiveFloat = 5.0  # [N m s/rad]
    t_max: PositiveFloat = 18.0  # [N m]
    loop_hz: PositiveFloat = 10_000.0  # the drive's torque-law rate
    counts_per_rev: PositiveInt = 16384  # its encoder

    @model_validator(mode="after")
    def _ids_distinct(self) -> MitTable:
        if self.node_R == self.node_L:
            raise _field_error("node_R", f"CAN ID {self.node_R} is also node_L")
        for name in ("node_L", "node_R"):
            if getattr(self, name) == self.master_id:
                raise _field_error("master_id", f"CAN ID {self.master_id} is also {name}")
        imu = {m.frame_id: m.name for m in rig_database().messages if "MTi" in m.senders}
        for name in ("node_L", "node_R", "master_id"):
            if getattr(self, name) in imu:
                raise _field_error(name, f"CAN ID {getattr(self, name)} is the IMU's {imu[getattr(self, name)]} frame")
        return self


class Cia402Table(_Table):
    """The CiA 402 drives (profile "cia402"): their CANopen node ids and the EDS values this
    rig's drive is configured with (can_dbc/wiprig_cia402.eds; the RPDO deadline is
    drives.watchdog_timeout, the encoder drives.encoder_cpr)."""

    node_L: Annotated[int, Field(ge=1, le=127)] = 1  # CANopen node id
    node_R: Annotated[int, Field(ge=1, le=127)] = 2
    rated_torque: PositiveFloat = 10.0  # [N m] 0x6076
    max_torque: Annotated[int, Field(ge=0, le=0xFFFF)] = 2000  # [per mille of rated] 0x6072
    sync_period: PositiveFloat = 0.005  # [s] 0x1006: the SYNC period the drive expects
    sync_loss_periods: PositiveInt = 3  # SYNC periods without one before a fault
    heartbeat: NonNegativeFloat = 0.1  # [s] 0x1017 producer heartbeat time; 0 turns it off

    @model_validator(mode="after")
    def _ids_distinct(self) -> Cia402Table:
        if self.node_R == self.node_L:
            raise _field_error("node_R", f"node id {self.node_R} is also node_L")
        return self


_PROFILE_TABLES = ("mit", "cia402")  # the profiles with a table of their own, named as the profile


class DrivesTable(_Table):
    """The two wheel drives, of the family `profile` names (rig.devices.profiles). Each runs on
    its own free-running clock, started phase_L / phase_R after t = 0: two devices are not
    phase-locked to the controller nor to each other. The fields above `feedback` apply to
    every profile (MIT: encoder_cpr and current_time_constant do not); each profile's own
    are in its table."""

    profile: str = "odrive"  # "odrive" (CANSimple), "mit" (the mini-cheetah frame) or "cia402" (CANopen)
    watchdog_timeout: PositiveFloat = 0.1  # [s]
    current_limit: PositiveFloat = 40.0  # [A]
    torque_constant: PositiveFloat = 0.5  # [Nm/A]
    current_time_constant: NonNegativeFloat = 0.0005  # [s]
    encoder_cpr: PositiveInt = 8192  # counts per revolution
    bus_voltage: PositiveFloat = 24.0  # [V]
    phase_L: NonNegativeFloat = 0.0  # [s]
    phase_R: NonNegativeFloat = 0.0  # [s]
    feedback: DriveFeedbackTable = DriveFeedbackTable()  # ODrive's cyclic frames
    mit: MitTable | None = None  # profile "mit" only: its defaults when not given
    cia402: Cia402Table | None = None  # profile "cia402" only

    @model_validator(mode="before")
    @classmethod
    def _profile_table(cls, data: Any) -> Any:
        """The chosen profile's own table, with its defaults when the scenario gives none: a
        resolved scenario names every value the run used, and only those."""
        profile = data.get("profile") if isinstance(data, dict) else None
        if profile in _PROFILE_TABLES and data.get(profile) is None:
            return {**data, profile: {}}
        return data

    @model_validator(mode="after")
    def _known_profile(self) -> DrivesTable:
        if self.profile not in PROFILES:
            raise _field_error("profile", f"unknown profile {self.profile!r}; one of {sorted(PROFILES)}")
        for table in _PROFILE_TABLES:
            if getattr(self, table) is not None and self.profile != table:
                raise _field_error(table, f"only for profile {table!r}, not {self.profile!r}")
        return self


class BusTable(_Table):
    interface: str = Field(INPROC, min_length=1)  # any python-can interface name; inproc: the rig's own bus
    channel: str = Field("wiprig", min_length=1)
    bitrate: PositiveInt = 1_000_000  # [bit/s]
    log_format: Literal["blf", "asc", "mf4"] = "blf"


class RealtimeTable(_Table):
    """`[rig] realtime = {...}` (or `wiprig run --rt`): what a real-time run asks of the machine
    (rig.loop.hygiene). Each request the machine refuses is reported, never fatal; docs/realtime.md
    says what a host must allow."""

    priority: int = Field(80, ge=1, le=99)  # SCHED_FIFO priority of the loop's thread
    cpus: list[NonNegativeInt] = []  # the loop's CPU affinity; empty: the machine's last CPU
    lock_memory: bool = True  # mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT): nothing swapped out
    freeze_gc: bool = True  # gc.collect(), gc.freeze(), gc.disable() after set-up; restored after
    spin_us: PositiveFloat = 50.0  # sleep on clock_nanosleep to the deadline minus this, then spin [us]


class RigTable(_Table):
    mode: Literal["lockstep", "realtime"] = "lockstep"
    step: PositiveFloat = 0.001  # plant communication step [s]
    duration: PositiveFloat = 60.0  # simulated time [s]
    seed: NonNegativeInt = 0  # of every random draw (sensor noise)
    command_latency: NonNegativeFloat = 0.0  # lockstep: delay from a command frame to the plant input [s]
    lockstep_timeout: PositiveFloat = 1.0  # lockstep: wall-clock wait for the controller [s]
    start_timeout: PositiveFloat = (
        30.0  # lockstep, controller in another process: wall-clock wait for its first frame [s]
    )
    overrun: Literal["catch-up", "skip", "re-anchor"] = "catch-up"  # realtime: what a late step does
    telemetry: bool = True  # publish over Zenoh (where: the run's TelemetryConfig, loopback by default)
    realtime: RealtimeTable | None = None  # realtime mode: real-time hygiene, asked for (None: not asked)

    @model_validator(mode="after")
    def _duration_covers_a_step(self) -> RigTable:
        if self.duration < self.step:
            raise _field_error("duration", f"shorter than one step ({self.step})")
        return self


class ControllerTable(_Table):
    name: str = (
        "lqr"  # a law (controllers.laws: a shipped name, an entry point, module:Class, file.py:Class) or "external"
    )
    rate_hz: PositiveFloat = 200.0
    params: dict[str, Any] = {}  # passed to the controller as is
    stop_sending_at: NonNegativeFloat | None = None  # the node goes silent then (a crash), for watchdog tests [s]

    @model_validator(mode="after")
    def _known_law(self) -> ControllerTable:
        if self.name == "external":
            return self
        try:
            check_params(self.name, self.params)
        except ControllerError as e:
            field = "params" if "parameter" in str(e) else "name"
            raise _field_error(field, str(e)) from None
        return self


class Scenario(_Table):  # noqa: PLW1641 - pydantic models are not hashed: equality by value only
    name: str = Field(min_length=1)
    description: str = ""
    plant: PlantParameters = PlantParameters()  # type: ignore[valid-type]
    reference: ReferenceTable = ReferenceTable()
    disturbance: list[DisturbanceTable] = []
    imu: ImuTable = ImuTable()
    drives: DrivesTable = DrivesTable()
    bus: BusTable = BusTable()
    rig: RigTable = RigTable()
    controller: ControllerTable = ControllerTable()
    fault: list[Fault] = []  # timed faults, see docs/faults.md
    fault_seed: NonNegativeInt = 0  # of the faults' random draws (rig.seed seeds the sensor noise)

    _reference: ReferenceProfile = PrivateAttr()
    _disturbances: _DisturbanceBank = PrivateAttr()

    def model_post_init(self, context: Any) -> None:
        self._reference = ReferenceProfile.from_table(self.reference.model_dump(), self.plant.theta_0)
        self._disturbances = _DisturbanceBank(self.disturbance, plant_inputs())

    @model_validator(mode="after")
    def _controller_model_names_plant_parameters(self) -> Scenario:
        """`[controller] params.model` is what the law believes of the plant: FMU parameter names only."""
        model = self.controller.params.get("model", {})
        if not isinstance(model, dict):
            raise _field_error("controller.params.model", "must be a table of plant parameters")
        for name in model:
            if name not in PlantParameters.model_fields:
                close = difflib.get_close_matches(name, PlantParameters.model_fields, n=1)
                hint = f" (did you mean {close[0]}?)" if close else ""
                raise _field_error(f"controller.params.model.{name}", "unknown plant parameter" + hint)
        return self

    @model_validator(mode="after")
    def _faults_fit_the_drives(self) -> Scenario:
        """A fault made for one drive profile says so when given for another."""
        profile = self.drives.profile
        for i, f in enumerate(self.fault):
            refusal = f.profile_refusal(profile)
            if refusal is not None:
                field, message = refusal.split(": ", 1)
                raise _field_error(f"fault.{i}.{field}", message)
        return self

    @model_validator(mode="after")
    def _plant_the_fmu_takes(self) -> Scenario:
        """Ask the FMU itself whether it takes these parameters (its rule, not a copy of it),
        so a conflict is a scenario error naming the fields, not a failure at the first step."""
        problem = refusal(self.plant.model_dump())
        if problem is None:
            return self
        names = [n for n in PlantParameters.model_fields if re.search(rf"\b{n}\b", problem)]
        fields = ", ".join(f"plant.{n}" for n in names) or "plant"
        hint = f"; set {' and '.join(f'plant.{n}' for n in names)} together" if len(names) > 1 else ""
        raise _field_error(fields, f"the plant FMU refuses these values: {problem}{hint}")

    def __eq__(self, other: object) -> bool:
        """Equal values: the precomputed signal tables are derived from them, not compared."""
        return isinstance(other, Scenario) and self.model_dump() == other.model_dump()

    def reference_at(self, t: float) -> Reference:
        """(s_ref, v_ref, theta_ref, omega_ref) at time t; theta_ref starts at the plant's theta_0."""
        return self._reference.at(t)

    def references_at(self, t: np.ndarray) -> np.ndarray:
        """`reference_at` for an array of times, as rows (s_ref, v_ref, theta_ref, omega_ref)."""
        return self._reference.at_times(t)

    def disturbances_at(self, t: float) -> dict[str, float]:
        """The sum of the disturbances on each of the FMU's inputs at time t (every input, zeros included)."""
        return self._disturbances.at(t)

    def signal_functions(self) -> tuple[Callable[[float], Reference], Callable[[float], dict[str, float]]]:
        """(reference_at, disturbances_at) without the model in between, for loops that call them
        every step: each access to a pydantic private attribute goes through __getattr__."""
        return self._reference.at, self._disturbances.at
