"""Fault injection: what goes wrong on a real robot, on purpose, on time and reproducibly.

Faults are timed entries: `[[fault]]` tables in a scenario, or `--fault` strings on the
command line (`parse_fault`). Each has a window [t_start, t_end) (or t_start + duration;
without either it lasts to the end of the run, except the instants noted below) and draws
its random numbers from its own numpy Generator, seeded by (seed, its index), so adding a
fault does not change the draws of the others.

A `FaultInjector` sits between the emulated devices, the plant and the bus. The master
calls it at fixed points of its loop; it needs no change in the device modules, because it
wraps what they emit and sets their public attributes:

- frame faults (drop, delay, duplicate, reorder, bitflip, corrupt, dlc, freeze) act on the
  frames of one message - a DBC name, a CANSimple command of both axes ("Get_Encoder_Estimates"),
  an ID, or "*" - on the way to the controller (`tx`) or to the drives (`rx`);
- bus faults (babble, bus_off, interface_down) act on every frame; their events use the
  FMI-LS-BUS CAN vocabulary (Status: ERROR_ACTIVE, ERROR_PASSIVE, BUS_OFF; Bus Error codes:
  BIT_ERROR, BIT_STUFFING_ERROR, FORM_ERROR, CRC_ERROR, ACK_ERROR), and bus-off's error
  frames are python-can error frames laid out as SocketCAN reports them (linux/can/error.h);
- drive faults (watchdog, estop, current_limit, encoder_stuck, encoder_noise, under_voltage,
  silent) and IMU faults (imu_bias, imu_drift, imu_noise, imu_stuck, imu_dropout);
- plant events (ice, push, payload, slope) through the FMU's tunable parameters and its
  disturbance inputs.

Every fault emits `fault_start` and `fault_end` events (instants only the first); bus faults
add their FMI-LS-BUS events (`can_bus_error`, `can_status`).

Babble and bus time. The rig does not model arbitration between its own frames (its load
stays under 50 %). While a babbling node floods the bus the injector does: the bus is one
resource with non-preemptive priority arbitration, the babbler's ID wins every arbitration
it takes part in, every other frame (the rig's and the controller's) waits until the bus is
idle with no babble frame pending, and each frame occupies its worst-case stuffed bit time
(`metrics.frame_bits`) at the bitrate. A frame's timestamp becomes the time it starts on the
bus, so the added latency shows in the log, in the metrics' per-ID periods and in what the
controller receives; the flood's own frames count in the bus load. A flood at the bus
capacity starves every other frame until it ends, which is why such a flood must end.
"""

from __future__ import annotations

import difflib
import heapq
import itertools
import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Annotated, Any, ClassVar, Literal

import can
import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    NonNegativeFloat,
    PositiveFloat,
    PositiveInt,
    TypeAdapter,
    ValidationError,
    model_validator,
)

from can_dbc.codec import Frame, RigDatabase, rig_database
from rig.errors import FaultError
from rig.plant.resources import variables_path
from rig.plant.variables import load_model_info
from rig.record.metrics import frame_bits

if TYPE_CHECKING:
    from rig.devices.odrive import ODriveAxis



# FMI-LS-BUS Bus Error codes, by the short names the `bus_off` fault takes.
BUS_ERRORS = {"bit": "BIT_ERROR", "stuff": "BIT_STUFFING_ERROR", "form": "FORM_ERROR", "crc": "CRC_ERROR",
              "ack": "ACK_ERROR"}  # fmt: skip
# SocketCAN error frames (linux/can/error.h): class bits in the ID, details in data[1..3].
CAN_ERR_CRTL, CAN_ERR_PROT, CAN_ERR_ACK, CAN_ERR_BUSOFF, CAN_ERR_RESTARTED = 0x04, 0x08, 0x20, 0x40, 0x100
CAN_ERR_CRTL_TX_PASSIVE, CAN_ERR_CRTL_ACTIVE, CAN_ERR_PROT_TX = 0x20, 0x40, 0x80
_PROT_TYPE = {"bit": 0x01, "form": 0x02, "stuff": 0x04, "crc": 0x00, "ack": 0x00}  # data[2]
_PROT_LOCATION = {"bit": 0x00, "form": 0x00, "stuff": 0x00, "crc": 0x08, "ack": 0x19}  # data[3]: CRC sequence, ACK slot

IMU_CHANNELS = ("theta", "alpha", "gyro_x", "gyro_y", "gyro_z", "acc_x", "acc_y", "acc_z")  # plant output names
FORCED_WATCHDOG = 1e-9  # [s] the watchdog timeout that makes a drive trip at its next check
_EPS = 1e-12


# -- the fault entries -----------------------------------------------------------------------------


class _Fault(BaseModel):
    """A timed fault. Without t_end or duration it lasts to the end of the run (WITHOUT_END)."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)

    TARGET: ClassVar[str | None] = None  # the field the CLI's positional second part sets
    WITHOUT_END: ClassVar[Literal["forever", "instant", "required"]] = "forever"
    INSTANT_ONLY: ClassVar[bool] = False

    kind: str  # each fault narrows it to its Literal name: the union's tag
    t_start: NonNegativeFloat = 0.0  # [s]
    t_end: PositiveFloat | None = None  # [s]
    duration: PositiveFloat | None = None  # [s]

    @model_validator(mode="after")
    def _window(self) -> _Fault:
        kind = self.kind
        if self.t_end is not None and self.duration is not None:
            raise ValueError("duration: give t_end or duration, not both")
        if self.t_end is not None and self.t_end <= self.t_start:
            raise ValueError(f"t_end: must be after t_start ({self.t_start})")
        given = self.t_end is not None or self.duration is not None
        if self.INSTANT_ONLY and given:
            raise ValueError(f"t_end: {kind} faults are instants: give t_start only")
        if self.WITHOUT_END == "required" and not given:
            raise ValueError(f"duration: {kind} faults need t_end or duration")
        return self

    @property
    def end(self) -> float:
        """End of the window; an instant's is its start."""
        if self.t_end is not None:
            return self.t_end
        if self.duration is not None:
            return self.t_start + self.duration
        return self.t_start if self.WITHOUT_END == "instant" else math.inf


CanId = Annotated[int, Field(ge=0, le=0x7FF)]
Probability = Annotated[float, Field(ge=0.0, le=1.0)]


class _FrameFault(_Fault):
    """Acts on the frames of `message`: a DBC name, a CANSimple command (both axes), an ID, or
    "*". `direction`: "tx" (devices to controller), "rx" (controller to drives) or "both";
    default: from the DBC's sender ("*": both). Each matching frame in the window is affected
    with probability `p`, up to `count` frames in all."""

    TARGET: ClassVar[str | None] = "message"
    PAYLOAD: ClassVar[bool] = False  # changes the payload, so leaves remote frames alone

    message: str | CanId = "*"
    direction: Literal["tx", "rx", "both"] | None = None
    p: Probability = 1.0
    count: PositiveInt | None = None


class Drop(_FrameFault):
    """The frame never reaches the bus: p for random loss, count for a burst of N."""

    kind: Literal["drop"] = "drop"


class Delay(_FrameFault):
    """The frame leaves `delay` + U(0, jitter) later. keep_order: frames of one ID never overtake
    each other (a CAN controller's queue for an ID is FIFO), so later frames wait behind it."""

    kind: Literal["delay"] = "delay"
    delay: NonNegativeFloat  # [s]
    jitter: NonNegativeFloat = 0.0  # [s]
    keep_order: bool = True


class Duplicate(_FrameFault):
    """The frame is sent `copies` more times back to back (a retransmission after a lost ACK)."""

    kind: Literal["duplicate"] = "duplicate"
    copies: PositiveInt = 1


class Reorder(_FrameFault):
    """The frame is held and sent right after the next frame of the same ID (swap = "same_id")
    or of any ID (swap = "any"); one still held when the fault ends is sent then."""

    kind: Literal["reorder"] = "reorder"
    swap: Literal["same_id", "any"] = "same_id"


class BitFlip(_FrameFault):
    """Exactly one payload bit is inverted: `bit` (0 = LSB of byte 0), or a random one."""

    PAYLOAD: ClassVar[bool] = True
    kind: Literal["bitflip"] = "bitflip"
    bit: Annotated[int, Field(ge=0, le=63)] | None = None


class Corrupt(_FrameFault):
    """One payload byte (`byte`, or a random one) takes `value`, or a random different value."""

    PAYLOAD: ClassVar[bool] = True
    kind: Literal["corrupt"] = "corrupt"
    byte: Annotated[int, Field(ge=0, le=7)] | None = None
    value: Annotated[int, Field(ge=0, le=255)] | None = None


class Dlc(_FrameFault):
    """The frame is sent with `dlc` bytes: cut short, or padded with zeros."""

    PAYLOAD: ClassVar[bool] = True
    kind: Literal["dlc"] = "dlc"
    dlc: Annotated[int, Field(ge=0, le=8)]


class Freeze(_FrameFault):
    """The frame repeats the last payload its ID carried before the fault started."""

    PAYLOAD: ClassVar[bool] = True
    kind: Literal["freeze"] = "freeze"


class Babble(_Fault):
    """A babbling node floods the bus with one (high-priority) ID at `rate` frames/s."""

    TARGET: ClassVar[str | None] = "id"
    kind: Literal["babble"] = "babble"
    id: CanId = 0x001
    rate: PositiveFloat  # [frames/s]
    dlc: Annotated[int, Field(ge=0, le=8)] = 8


class BusOff(_Fault):
    """The rig's CAN interface goes bus-off after a run of `error` bus errors: no frame either
    way in the window; an error frame at its start (error class, passive, bus-off) and at its
    end (restarted, error-active)."""

    TARGET: ClassVar[str | None] = "error"
    kind: Literal["bus_off"] = "bus_off"
    error: Literal["bit", "stuff", "form", "crc", "ack"] = "bit"


class InterfaceDown(_Fault):
    """The rig's CAN interface is down: no frame either way, and no error frame (a downed
    interface reports nothing on the bus)."""

    kind: Literal["interface_down"] = "interface_down"


class _DriveFault(_Fault):
    """Acts on one drive ("L", "R") or both."""

    TARGET: ClassVar[str | None] = "drive"
    drive: Literal["L", "R", "both"] = "both"


class Watchdog(_DriveFault):
    """The drive's watchdog expires: at its next check after t_start (an instant), or whenever it
    is armed within the window. It goes through the drive's own watchdog path."""

    WITHOUT_END: ClassVar[Literal["forever", "instant", "required"]] = "instant"
    kind: Literal["watchdog"] = "watchdog"


class Estop(_DriveFault):
    """An Estop frame reaches the drive at t_start, as if another node had sent it."""

    WITHOUT_END: ClassVar[Literal["forever", "instant", "required"]] = "instant"
    INSTANT_ONLY: ClassVar[bool] = True
    kind: Literal["estop"] = "estop"


class CurrentLimit(_DriveFault):
    """The drive's current limit drops to `limit` (a derating), restored at the end."""

    kind: Literal["current_limit"] = "current_limit"
    limit: NonNegativeFloat  # [A]


class EncoderStuck(_DriveFault):
    """Get_Encoder_Estimates holds the last position before the fault, velocity 0."""

    kind: Literal["encoder_stuck"] = "encoder_stuck"


class EncoderNoise(_DriveFault):
    """White noise on Get_Encoder_Estimates."""

    kind: Literal["encoder_noise"] = "encoder_noise"
    pos_std: NonNegativeFloat = 0.0  # [rev]
    vel_std: NonNegativeFloat = 0.0  # [rev/s]


class UnderVoltage(_DriveFault):
    """The DC bus sags to `voltage`: Get_Bus_Voltage_Current reports it and, below ODrive's
    trip level, the drive sets DC_BUS_UNDER_VOLTAGE and disarms (again after any Clear_Errors
    while the sag lasts). The error stays latched after the window, as on ODrive."""

    kind: Literal["under_voltage"] = "under_voltage"
    voltage: NonNegativeFloat  # [V]
    trip_level: NonNegativeFloat = 8.0  # [V] ODrive's dc_bus_undervoltage_trip_level default


class Silent(_DriveFault):
    """The drive stops answering: none of its frames reach the bus, none reach it (so its
    watchdog, not a command, disarms it)."""

    kind: Literal["silent"] = "silent"


class _ImuChannelFault(_Fault):
    """Acts on one channel of the truth the IMU measures (plant output names and units)."""

    TARGET: ClassVar[str | None] = "channel"
    channel: Literal["theta", "alpha", "gyro_x", "gyro_y", "gyro_z", "acc_x", "acc_y", "acc_z"]


class ImuBias(_ImuChannelFault):
    """A bias step of `value` [rad, rad/s, m/s^2]."""

    kind: Literal["imu_bias"] = "imu_bias"
    value: float


class ImuDrift(_ImuChannelFault):
    """A bias growing at `rate` per second from t_start."""

    kind: Literal["imu_drift"] = "imu_drift"
    rate: float


class ImuNoise(_ImuChannelFault):
    """A burst of white noise of standard deviation `std`."""

    kind: Literal["imu_noise"] = "imu_noise"
    std: NonNegativeFloat


class ImuStuck(_Fault):
    """The IMU's data frames repeat the last payloads before the fault; SampleTime and
    GroupCounter keep counting, so a receiver cannot tell by them."""

    kind: Literal["imu_stuck"] = "imu_stuck"


class ImuDropout(_Fault):
    """The IMU sends nothing."""

    kind: Literal["imu_dropout"] = "imu_dropout"


class Ice(_Fault):
    """An ice patch: the FMU's tunable friction coefficients, set together (the FMU checks
    mu_kinetic <= mu_static), restored at the end. Overlapping patches: the latest wins."""

    kind: Literal["ice"] = "ice"
    mu_static: NonNegativeFloat
    mu_kinetic: NonNegativeFloat

    @model_validator(mode="after")
    def _kinetic_below_static(self) -> Ice:
        if self.mu_kinetic > self.mu_static:
            raise ValueError(f"mu_kinetic: must not exceed mu_static ({self.mu_static})")
        return self


class Push(_Fault):
    """A push: a forward force at the hubs (split equally), a pitch torque on the body and/or a
    lateral force at the axle, for the window (a pulse, so it must end)."""

    WITHOUT_END: ClassVar[Literal["forever", "instant", "required"]] = "required"
    kind: Literal["push"] = "push"
    force: float = 0.0  # [N] forward
    torque: float = 0.0  # [N.m] on the pitch, positive tilts forward
    lateral: float = 0.0  # [N] left positive

    @model_validator(mode="after")
    def _pushes(self) -> Push:
        if not (self.force or self.torque or self.lateral):
            raise ValueError("force: a push needs a force, a torque or a lateral force")
        return self


class Payload(_Fault):
    """A payload of `mass` on the body, `height` above the axle along the body axis and `offset`
    ahead of it: its weight's moment about the axle, m g (height sin(alpha) + offset cos(alpha)),
    on tau_dist_pitch. An approximation: its mass and inertia are not added to the plant (the
    FMU's masses are fixed parameters), nor its weight to the wheels' normal force."""

    kind: Literal["payload"] = "payload"
    mass: PositiveFloat  # [kg]
    height: float  # [m]
    offset: float = 0.0  # [m]


class Slope(_Fault):
    """A slope of `angle` (positive: uphill ahead), as the downhill weight component
    m_total g sin(angle) on the hubs (F_dist_L and F_dist_R, half each). An approximation:
    gravity stays vertical to the plant, so the body's upright is not tilted, the normal force
    keeps its cos(angle) = 1 and the IMU's accelerometer does not see the slope."""

    kind: Literal["slope"] = "slope"
    angle: Annotated[float, Field(gt=-math.pi / 2, lt=math.pi / 2)]  # [rad]


Fault = Annotated[
    Drop | Delay | Duplicate | Reorder | BitFlip | Corrupt | Dlc | Freeze | Babble | BusOff | InterfaceDown
    | Watchdog | Estop | CurrentLimit | EncoderStuck | EncoderNoise | UnderVoltage | Silent
    | ImuBias | ImuDrift | ImuNoise | ImuStuck | ImuDropout | Ice | Push | Payload | Slope,
    Field(discriminator="kind"),
]  # fmt: skip
FAULT_ADAPTER: TypeAdapter[Any] = TypeAdapter(Fault)
KINDS: dict[str, type[_Fault]] = {
    cls.model_fields["kind"].default: cls
    for cls in (Drop, Delay, Duplicate, Reorder, BitFlip, Corrupt, Dlc, Freeze, Babble, BusOff, InterfaceDown,
                Watchdog, Estop, CurrentLimit, EncoderStuck, EncoderNoise, UnderVoltage, Silent,
                ImuBias, ImuDrift, ImuNoise, ImuStuck, ImuDropout, Ice, Push, Payload, Slope)
}  # fmt: skip


# -- the command line form ------------------------------------------------------------------------

_NUMBER = r"(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?"
_TIME = re.compile(rf"(?P<start>{_NUMBER})(?:(?P<op>[-+])(?P<end>{_NUMBER}))?")


def parse_fault(text: str) -> Any:
    """A fault from `kind[:target][:key=value]...`, e.g. "drop:Get_Encoder_Estimates:p=0.5:t=2-8".

    The target (optional) is the kind's main field: the message of a frame fault, the drive of
    a drive fault, the channel of an IMU channel fault, the ID of a babble, the bus error of a
    bus-off. `t=A-B` is the window [A, B), `t=A+D` lasts D seconds, `t=A` starts at A. Values are
    TOML literals (0.5, 3, true, 0x001) or bare words (L, Get_Torques).
    """
    parts = [part.strip() for part in text.strip().split(":")]
    kind = parts[0]
    cls = KINDS.get(kind)
    if cls is None:
        raise FaultError(f"fault {text!r}: unknown kind {kind!r}{_did_you_mean(kind, KINDS)}; kinds: {', '.join(KINDS)}")
    values: dict[str, Any] = {"kind": kind}
    for position, part in enumerate(parts[1:], start=1):
        key, sep, raw = part.partition("=")
        if not sep:
            if position != 1 or cls.TARGET is None:
                where = f"only the field after the kind may be its {cls.TARGET}" if cls.TARGET else f"a {kind} fault takes no target"
                raise FaultError(f"fault {text!r}: {part!r} is not key=value ({where})")
            key, raw = cls.TARGET, part
        key, raw = key.strip(), raw.strip()
        if key == "t":
            window = _TIME.fullmatch(raw)
            if window is None:
                raise FaultError(f"fault {text!r}: t={raw!r} is not a window: use t=START, t=START-END or t=START+DURATION")
            new = {"t_start": float(window["start"])}
            if window["op"]:
                new["t_end" if window["op"] == "-" else "duration"] = float(window["end"])
        elif key in cls.model_fields and key != "kind":
            new = {key: _value(raw)}
        else:
            fields = [f for f in cls.model_fields if f != "kind"]
            raise FaultError(f"fault {text!r}: {key!r} is not a {kind} parameter{_did_you_mean(key, [*fields, 't'])}; "
                             f"parameters: {', '.join([*fields, 't'])}")  # fmt: skip
        for name in new:
            if name in values:
                raise FaultError(f"fault {text!r}: {name} is given twice")
        values.update(new)
    return validate_fault(values, f"fault {text!r}")


def validate_fault(table: Any, where: str) -> Any:
    """A fault from its table form (a scenario's `[[fault]]`); a FaultError starting with `where`
    names what is wrong."""
    if not isinstance(table, Mapping):
        raise FaultError(f"{where}: a fault is a table (kind = ..., ...), not {type(table).__name__}")
    kind = table.get("kind")
    if kind not in KINDS:
        what = "no kind" if kind is None else f"unknown kind {kind!r}{_did_you_mean(str(kind), KINDS)}"
        raise FaultError(f"{where}: {what}; kinds: {', '.join(KINDS)}")
    try:
        return FAULT_ADAPTER.validate_python(table)
    except ValidationError as e:
        raise FaultError(f"{where}: " + "; ".join(_describe(err) for err in e.errors())) from None


def format_fault(fault: _Fault) -> str:
    """The command line form of a fault: `parse_fault(format_fault(f)) == f`."""
    data = fault.model_dump(exclude_defaults=True, exclude={"kind"})
    parts = [fault.kind]
    target = type(fault).TARGET
    if target in data:
        parts.append(_text(target, data.pop(target)))
    start = data.pop("t_start", 0.0)
    if "t_end" in data:
        parts.append(f"t={start!r}-{data.pop('t_end')!r}")
    elif "duration" in data:
        parts.append(f"t={start!r}+{data.pop('duration')!r}")
    elif start:
        parts.append(f"t={start!r}")
    parts += [f"{key}={_text(key, value)}" for key, value in data.items()]
    return ":".join(parts)


def _value(raw: str) -> Any:
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw


def _text(key: str, value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int) and key in ("message", "id"):
        return f"0x{value:03X}"
    return repr(value) if isinstance(value, float) else str(value)


def _did_you_mean(word: str, choices: Any) -> str:
    close = difflib.get_close_matches(word, list(choices), n=1)
    return f" (did you mean {close[0]}?)" if close else ""


def _describe(error: Any) -> str:
    """One pydantic error as `field p: Input should be less than or equal to 1`."""
    loc = [str(part) for part in error["loc"][1:]]  # the first part is the kind (the union's tag)
    message = error["msg"]
    if error["type"] == "value_error":
        name, _, message = str(error["ctx"]["error"]).partition(": ")
        loc.append(name)
    elif error["type"] == "extra_forbidden":
        message = "unknown field"
    return f"field {'.'.join(loc) or error['loc'][0]}: {message}"


# -- the injector -----------------------------------------------------------------------------------


@dataclass
class _Slot:
    """One fault at run time: its window, its random stream, what it matched and did."""

    index: int
    fault: Any
    label: str
    sources: tuple[str, ...]  # event sources: bus, ODrive_L, ODrive_R, MTi, plant
    rng: np.random.Generator
    start: float
    end: float
    ids: frozenset[int] | None = None  # frame faults: the IDs matched (None: all)
    directions: tuple[str, ...] = ()
    state: int = 0  # 0 pending, 1 active, 2 over
    affected: int = 0  # frames changed, dropped or sent by this fault
    memo: dict[Any, Any] = field(default_factory=dict)

    def within(self, t: float) -> bool:
        return self.start <= t < self.end


class FaultInjector:
    """The faults of one run, applied where the master calls them (see each hook).

    `plant`: the scenario's plant parameters (the FMU's defaults for those not given), for the
    ice patch's baseline and the slope's and payload's weights; `bitrate`: for bus times.
    """

    def __init__(self, faults: Sequence[Any], seed: int = 0, db: RigDatabase | None = None,
                 plant: Mapping[str, float | bool] | None = None, bitrate: float = 1_000_000.0) -> None:  # fmt: skip
        self.db = db or rig_database()
        self.bitrate = bitrate
        defaults = {v.name: v.start for v in load_model_info(variables_path()).variables if v.kind == "parameter"}
        self.plant = {**defaults, **(plant or {})}
        self.events: list[tuple[float, str, str, dict[str, Any]]] = []
        self._nodes = {"L": "ODrive_L", "R": "ODrive_R"}
        self._prefix = {node: self._axis_prefix(node) for node in self._nodes.values()}
        self._node_ids = {node: frozenset(m.frame_id for m in self.db.messages if m.name.startswith(prefix + "_"))
                          for node, prefix in self._prefix.items()}  # fmt: skip
        self._encoder_ids = {node: self.db.message(f"{prefix}_Get_Encoder_Estimates").frame_id
                             for node, prefix in self._prefix.items()}  # fmt: skip
        self._imu_data_ids = frozenset(m.frame_id for m in self.db.messages
                                       if "MTi" in m.senders and m.name not in ("SampleTime", "GroupCounter"))  # fmt: skip
        self.slots = [self._slot(index, fault, seed) for index, fault in enumerate(faults)]

        def by(*kinds: str) -> list[_Slot]:
            return [s for s in self.slots if s.fault.kind in kinds]

        self._frame = [s for s in self.slots if isinstance(s.fault, _FrameFault)]
        self._babble = by("babble")
        self._down = by("bus_off", "interface_down")
        self._drive = by("watchdog", "estop", "current_limit", "under_voltage")
        self._imu_truth = by("imu_bias", "imu_drift", "imu_noise")
        self._ice = by("ice")
        self._plant_inputs = by("push", "payload", "slope")
        self._silent = by("silent")
        self._device_frames: dict[str, list[_Slot]] = {}
        for s in by("silent", "encoder_stuck", "encoder_noise", "imu_stuck", "imu_dropout"):
            for node in s.sources:
                self._device_frames.setdefault(node, []).append(s)
        self._chains: dict[tuple[str, int], list[_Slot]] = {}
        self._held: list[tuple[float, int, can.Message]] = []  # tx frames waiting for their time on the bus
        self._rx_late: list[can.Message] = []  # rx frames released by a reorder that ended
        self._seq = itertools.count()
        self._bus_free = -math.inf  # the bus model (babble only): when the last frame on it ends
        self._mu_base = (float(self.plant["mu_static"]), float(self.plant["mu_kinetic"]))
        self._mu = self._mu_base
        self._next_change = min((s.start for s in self.slots), default=math.inf)

    def _axis_prefix(self, node: str) -> str:
        prefixes = {m.name.split("_", 1)[0] for m in self.db.messages if node in m.senders}
        if len(prefixes) != 1:
            raise ValueError(f"node {node!r} must send frames named with one Axis<id>_ prefix, found {sorted(prefixes)}")
        return prefixes.pop()

    def _slot(self, index: int, fault: Any, seed: int) -> _Slot:
        label = format_fault(fault)
        try:
            sources: tuple[str, ...] = ("bus",)
            ids, directions = None, ()
            if isinstance(fault, _FrameFault):
                ids = self._resolve(fault.message)
                direction = fault.direction or self._direction(ids)
                directions = ("tx", "rx") if direction == "both" else (direction,)
            elif isinstance(fault, _DriveFault):
                sources = tuple(self._nodes.values()) if fault.drive == "both" else (self._nodes[fault.drive],)
            elif fault.kind.startswith("imu_"):
                sources = ("MTi",)
            elif fault.kind in ("ice", "push", "payload", "slope"):
                sources = ("plant",)
            if fault.kind == "babble":
                self._check_babble(fault)
        except ValueError as e:
            raise FaultError(f"fault {index} ({label}): {e}") from None
        return _Slot(index, fault, label, sources, np.random.default_rng([seed, index]), fault.t_start, fault.end,
                     ids=ids, directions=directions)  # fmt: skip

    def _resolve(self, selector: str | int) -> frozenset[int] | None:
        """The IDs a message selector names: a DBC name, a CANSimple command (every axis), an ID, "*"."""
        if selector == "*":
            return None
        if isinstance(selector, int):
            try:
                self.db.message_by_id(selector)
            except KeyError:
                raise ValueError(f"message: no frame with ID 0x{selector:03X} in the database") from None
            return frozenset({selector})
        names = {m.name: m.frame_id for m in self.db.messages}
        if selector in names:
            return frozenset({names[selector]})
        commands = {name: i for name, i in names.items() if re.fullmatch(rf"Axis\d+_{re.escape(selector)}", name)}
        if commands:
            return frozenset(commands.values())
        choices = [*names, *{n.split("_", 1)[1] for n in names if re.match(r"Axis\d+_", n)}]
        raise ValueError(f"message: no message or CANSimple command {selector!r} in the database{_did_you_mean(selector, choices)}")

    def _direction(self, ids: frozenset[int] | None) -> str:
        """tx for frames the devices send, rx for the controller's, both for a mix or "*"."""
        if ids is None:
            return "both"
        kinds = {"rx" if "Controller" in self.db.message_by_id(i).senders else "tx" for i in ids}
        return kinds.pop() if len(kinds) == 1 else "both"

    def _check_babble(self, fault: Babble) -> None:
        capacity = self.bitrate / frame_bits(fault.dlc)
        if fault.rate >= capacity and fault.end == math.inf:
            raise ValueError(f"rate: {fault.rate:g} frames/s fills the {self.bitrate:g} bit/s bus (at most "
                             f"{capacity:.0f} frames/s): a flood that starves the bus must end (t_end or duration)")  # fmt: skip

    # -- what the master reads -------------------------------------------------------------------------

    def active(self, t: float) -> list[str]:
        """The faults whose window contains t (instants never do; they only have an event)."""
        return [s.label for s in self.slots if s.within(t)]

    def summary(self) -> list[dict[str, Any]]:
        """For summary.json: each fault, its window, how many frames it affected and its events
        (time, source, name and details, as in events.jsonl), so the summary alone tells what
        each fault did and when."""
        events: dict[str, list[dict[str, Any]]] = {}
        for t, source, name, details in self.events:
            rest = {k: v for k, v in details.items() if k != "fault"}
            events.setdefault(details["fault"], []).append({"time": t, "source": source, "name": name, **rest})
        return [{"fault": s.label, "kind": s.fault.kind, "t_start": s.start, "t_end": None if s.end == math.inf else s.end,
                 "affected": s.affected, "events": events.get(s.label, [])} for s in self.slots]  # fmt: skip

    def finish(self, t: float) -> None:
        """The run ends at t: the faults still active get their fault_end event."""
        for s in self.slots:
            if s.state == 1:
                s.state = 2
                self._emit(t, s, "fault_end", affected=s.affected, at_run_end=True)

    # -- frames: devices -> bus -> controller, controller -> bus -> drives ------------------------------

    def tx(self, msg: can.Message, t: float) -> list[can.Message]:
        """What goes on the bus now (t: the step time) for a frame a device sends: nothing, the
        frame, or several, in order; a frame the faults make later is held for `due`."""
        if not self.slots:  # no faults: the frame as it is (every frame of every run comes here)
            return [msg]
        self._tick(t)
        if self._bus_down(msg.timestamp):
            return []
        out: list[can.Message] = []
        for f in self._through(msg, "tx"):
            self._arbitrate(f)
            if f.timestamp > t + _EPS:
                heapq.heappush(self._held, (f.timestamp, next(self._seq), f))
            else:
                out += self._release(f.timestamp)
                out.append(f)
        return out

    def rx(self, msg: can.Message, t: float) -> list[can.Message]:
        """What reaches the drives for a frame the controller sent, stamped with its delivery time
        (msg.timestamp, or later when delayed: keep the delivery queue ordered by time)."""
        if not self.slots:
            return [msg]
        self._tick(t)
        if self._bus_down(msg.timestamp):
            return []
        for s in self._silent:
            if s.within(msg.timestamp) and any(msg.arbitration_id in self._node_ids[n] for n in s.sources):
                s.affected += 1
                return []
        frames = [*self._rx_late, *self._through(msg, "rx")]
        self._rx_late = []
        for f in frames:
            self._arbitrate(f)
        return frames

    def due(self, t: float) -> list[can.Message]:
        """The frames whose time on the bus has come by t: held (delayed) frames, the babbler's
        flood, bus-off's error frames. Call once per step, after the devices' frames went out."""
        if not self.slots:
            return []
        self._tick(t)
        for s in self._babble:
            self._babble_until(s, t, grow=False)
        return self._release(t)

    def device_frames(self, node: str, frames: list[can.Message], t: float) -> list[can.Message]:
        """A device's frames as its fault makes them (node: the DBC node, ODrive_L, ODrive_R, MTi):
        a silent drive or an IMU dropout sends none, a stuck or noisy sensor sends wrong values."""
        slots = self._device_frames.get(node)
        if not slots:
            return frames
        self._tick(t)
        out = []
        for f in frames:
            kept: can.Message | None = f
            for s in slots:
                kept = self._device_frame(s, node, kept)
                if kept is None:
                    break
            if kept is not None:
                out.append(kept)
        return out

    # -- devices and plant ---------------------------------------------------------------------------

    def apply_device_faults(self, t: float, drives: Mapping[str, ODriveAxis]) -> None:
        """Act on the drives (keyed "L", "R"): call before they update at t."""
        if not self._drive:
            return
        self._tick(t)
        for s in self._drive:
            f = s.fault
            for side, node in self._nodes.items():
                if node in s.sources and t >= s.start:
                    self._drive_fault(s, f, drives[side], node, s.memo.setdefault(node, {}), t)

    def imu_truth(self, t: float, theta: float, alpha: float, gyro: Sequence[float],
                  acc: Sequence[float]) -> tuple[float, float, tuple[float, ...], tuple[float, ...]]:  # fmt: skip
        """The truth the IMU measures at t (bias, drift, noise added), as XsensMTi.update takes it."""
        if not self._imu_truth:
            return theta, alpha, tuple(gyro), tuple(acc)
        self._tick(t)
        values = dict(zip(IMU_CHANNELS, (theta, alpha, *gyro, *acc), strict=True))
        for s in self._imu_truth:
            if not s.within(t):
                continue
            f = s.fault
            if f.kind == "imu_bias":
                values[f.channel] += f.value
            elif f.kind == "imu_drift":
                values[f.channel] += f.rate * (t - s.start)
            else:
                values[f.channel] += f.std * s.rng.standard_normal()
        v = [values[c] for c in IMU_CHANNELS]
        return v[0], v[1], tuple(v[2:5]), tuple(v[5:8])

    def plant_inputs(self, t: float, u: dict[str, float], y: Mapping[str, float]) -> None:
        """Add the pushes, payloads and slopes active at t to the disturbance inputs `u` (FMU input
        names); `y`: the plant outputs at t (the payload's moment needs alpha)."""
        if not self._plant_inputs:
            return
        self._tick(t)
        g = float(self.plant["g"])
        for s in self._plant_inputs:
            if not s.within(t):
                continue
            f = s.fault
            if f.kind == "push":
                u["F_dist_L"] += f.force / 2
                u["F_dist_R"] += f.force / 2
                u["tau_dist_pitch"] += f.torque
                u["F_dist_lat"] += f.lateral
            elif f.kind == "payload":
                alpha = y["alpha"]
                u["tau_dist_pitch"] += f.mass * g * (f.height * math.sin(alpha) + f.offset * math.cos(alpha))
            else:
                p = self.plant
                m_total = float(p["m_body"]) + float(p["m_chassis"]) + 2 * float(p["m_wheel"])
                u["F_dist_L"] -= m_total * g * math.sin(f.angle) / 2
                u["F_dist_R"] -= m_total * g * math.sin(f.angle) / 2

    def plant_parameters(self, t: float) -> dict[str, float] | None:
        """The FMU parameters to set now (all in one Plant.set call), or None: an ice patch's
        friction at its start, the scenario's again at its end."""
        if not self._ice:
            return None
        self._tick(t)
        active = [s for s in self._ice if s.within(t)]
        latest = max(active, key=lambda s: (s.start, s.index), default=None)
        mu = (latest.fault.mu_static, latest.fault.mu_kinetic) if latest else self._mu_base
        if mu == self._mu:
            return None
        self._mu = mu
        return {"mu_static": mu[0], "mu_kinetic": mu[1]}

    # -- internals: windows and events --------------------------------------------------------------

    def _tick(self, now: float) -> None:
        """Start and end the faults whose time has come (events at their exact times)."""
        if now < self._next_change:
            return
        upcoming = math.inf
        for s in self.slots:
            if s.state == 0 and now >= s.start:
                s.state = 1
                self._started(s)
            if s.state == 1 and now >= s.end:
                s.state = 2
                self._ended(s)
            upcoming = min(upcoming, s.start if s.state == 0 else s.end if s.state == 1 else math.inf)
        self._next_change = upcoming

    def _started(self, s: _Slot) -> None:
        self._emit(s.start, s, "fault_start", fault=s.label, kind=s.fault.kind)
        if s.fault.kind == "bus_off":
            code = s.fault.error
            self._emit(s.start, s, "can_bus_error", error_code=BUS_ERRORS[code], error_flag="PRIMARY_ERROR_FLAG",
                       is_sender=True)  # fmt: skip
            self._emit(s.start, s, "can_status", status="ERROR_PASSIVE")
            self._emit(s.start, s, "can_status", status="BUS_OFF")
            error_class = CAN_ERR_PROT | CAN_ERR_BUSOFF | CAN_ERR_CRTL | (CAN_ERR_ACK if code == "ack" else 0)
            data = [0, CAN_ERR_CRTL_TX_PASSIVE, _PROT_TYPE[code] | CAN_ERR_PROT_TX, _PROT_LOCATION[code], 0, 0, 0, 0]
            self._hold(_error_frame(s.start, error_class, data))

    def _ended(self, s: _Slot) -> None:
        if s.end == s.start:  # an instant: only its start event
            return
        if s.fault.kind == "babble":  # the flood's last frames, so that its count is complete
            self._babble_until(s, s.end, grow=False)
        self._emit(s.end, s, "fault_end", fault=s.label, kind=s.fault.kind, affected=s.affected)
        if s.fault.kind == "bus_off":
            self._emit(s.end, s, "can_status", status="ERROR_ACTIVE")
            self._hold(_error_frame(s.end, CAN_ERR_RESTARTED | CAN_ERR_CRTL, [0, CAN_ERR_CRTL_ACTIVE, 0, 0, 0, 0, 0, 0]))
        elif s.fault.kind == "reorder":
            for held in s.memo.pop("held", {}).values():
                frame, direction = held
                frame.timestamp = s.end
                if direction == "tx":
                    self._hold(frame)
                else:
                    self._rx_late.append(frame)

    def _emit(self, t: float, s: _Slot, name: str, **details: Any) -> None:
        for source in s.sources:
            self.events.append((t, source, name, {"fault": s.label, **details}))

    # -- internals: frames -----------------------------------------------------------------------------

    def _bus_down(self, t: float) -> bool:
        for s in self._down:
            if s.within(t):
                s.affected += 1
                return True
        return False

    def _hold(self, frame: can.Message) -> None:
        heapq.heappush(self._held, (frame.timestamp, next(self._seq), frame))

    def _release(self, t: float) -> list[can.Message]:
        out = []
        while self._held and self._held[0][0] <= t + _EPS:
            ts, _, f = heapq.heappop(self._held)
            if f.is_error_frame or not self._bus_down(ts):
                out.append(f)
        return out

    def _frame_time(self, f: can.Message) -> float:
        return frame_bits(f.dlc, f.is_remote_frame, f.is_error_frame, f.is_extended_id) / self.bitrate

    def _chain(self, direction: str, arbitration_id: int) -> list[_Slot]:
        key = (direction, arbitration_id)
        chain = self._chains.get(key)
        if chain is None:
            chain = self._chains[key] = [
                s for s in self._frame
                if direction in s.directions
                and (s.ids is None or arbitration_id in s.ids or (s.fault.kind == "reorder" and s.fault.swap == "any"))
            ]  # fmt: skip
        return chain

    def _through(self, msg: can.Message, direction: str) -> list[can.Message]:
        """The frame after the frame faults of its ID and direction, in declaration order."""
        frames = [msg]
        if msg.is_error_frame:
            return frames
        for s in self._chain(direction, msg.arbitration_id):
            frames = [out for f in frames for out in self._frame_fault(s, f, direction)]
        return frames

    def _selected(self, s: _Slot, f: can.Message) -> bool:
        """Whether this fault hits this frame: its ID, its window, its count, its probability."""
        fault = s.fault
        if s.ids is not None and f.arbitration_id not in s.ids:
            return False
        if not s.within(f.timestamp) or (fault.count is not None and s.affected >= fault.count):
            return False
        if fault.PAYLOAD and f.is_remote_frame:
            return False
        return fault.p >= 1.0 or s.rng.random() < fault.p

    def _frame_fault(self, s: _Slot, f: can.Message, direction: str) -> list[can.Message]:
        fault = s.fault
        kind = fault.kind
        if kind == "freeze" and f.timestamp < s.start and not f.is_remote_frame:
            s.memo[f.arbitration_id] = bytes(f.data)
        if kind == "delay":
            return [self._delay(s, f)]
        if kind == "reorder":
            return self._reorder(s, f, direction)
        if not self._selected(s, f):
            return [f]
        data = bytearray(f.data)
        if kind == "drop":
            s.affected += 1
            return []
        if kind == "duplicate":
            s.affected += 1
            step = self._frame_time(f)
            return [f, *(_copy(f, timestamp=f.timestamp + k * step) for k in range(1, fault.copies + 1))]
        if kind == "bitflip":
            bit = fault.bit if fault.bit is not None else int(s.rng.integers(8 * len(data))) if data else None
            if bit is None or bit >= 8 * len(data):
                return [f]
            data[bit // 8] ^= 1 << (bit % 8)
        elif kind == "corrupt":
            byte = fault.byte if fault.byte is not None else int(s.rng.integers(len(data))) if data else None
            if byte is None or byte >= len(data):
                return [f]
            data[byte] = fault.value if fault.value is not None else (data[byte] + int(s.rng.integers(1, 256))) % 256
        elif kind == "dlc":
            data = bytearray(bytes(data[: fault.dlc]).ljust(fault.dlc, b"\0"))
        else:  # freeze
            frozen = s.memo.get(f.arbitration_id)
            if frozen is None:
                return [f]
            data = bytearray(frozen)
        s.affected += 1
        return [_copy(f, data=data, dlc=len(data))]

    def _delay(self, s: _Slot, f: can.Message) -> can.Message:
        fault = s.fault
        ts = f.timestamp
        if self._selected(s, f):
            s.affected += 1
            ts += fault.delay + (s.rng.uniform(0.0, fault.jitter) if fault.jitter else 0.0)
        if fault.keep_order:
            ts = max(ts, s.memo.get(f.arbitration_id, -math.inf))
            s.memo[f.arbitration_id] = ts
        return f if ts == f.timestamp else _copy(f, timestamp=ts)

    def _reorder(self, s: _Slot, f: can.Message, direction: str) -> list[can.Message]:
        held_frames = s.memo.setdefault("held", {})
        key = f.arbitration_id if s.fault.swap == "same_id" else None
        held = held_frames.pop(key, None)
        if held is not None:
            frame, _ = held
            return [f, _copy(frame, timestamp=f.timestamp + self._frame_time(f))]
        if self._selected(s, f):
            s.affected += 1
            held_frames[key] = (f, direction)
            return []
        return [f]

    def _arbitrate(self, f: can.Message) -> None:
        """Move the frame to when it wins the bus against a babbling node (see the module doc)."""
        if not self._babble or f.is_error_frame:
            return
        ts = f.timestamp
        if ts >= self._bus_free and not any(s.within(ts) for s in self._babble):
            return
        start = max(ts, self._bus_free)
        for s in self._babble:
            start = self._babble_until(s, start, grow=True)
        f.timestamp = start
        self._bus_free = start + self._frame_time(f)

    def _babble_until(self, s: _Slot, limit: float, grow: bool) -> float:
        """Put on the bus the babble frames ready by `limit`; with `grow`, also those that become
        ready while they keep the bus busy (they win over the frame waiting at `limit`)."""
        fault = s.fault
        k = s.memo.get("k", 0)
        length = frame_bits(fault.dlc) / self.bitrate
        while (ready := s.start + k / fault.rate) <= limit and ready < s.end:
            start = max(ready, self._bus_free)
            k += 1
            if self._bus_down(start):
                continue
            self._hold(Frame(timestamp=start, arbitration_id=fault.id, is_extended_id=False, dlc=fault.dlc,
                             data=bytes(fault.dlc)))  # fmt: skip
            s.affected += 1
            self._bus_free = start + length
            if grow:
                limit = max(limit, self._bus_free)
        s.memo["k"] = k
        return limit

    def _device_frame(self, s: _Slot, node: str, f: can.Message) -> can.Message | None:
        kind = s.fault.kind
        ts = f.timestamp
        if kind in ("silent", "imu_dropout"):
            if s.within(ts):
                s.affected += 1
                return None
            return f
        if kind == "imu_stuck":
            if f.arbitration_id not in self._imu_data_ids:
                return f
            if ts < s.start:
                s.memo[f.arbitration_id] = bytes(f.data)
            elif s.within(ts) and f.arbitration_id in s.memo:
                s.affected += 1
                return _copy(f, data=bytearray(s.memo[f.arbitration_id]))
            return f
        if f.arbitration_id != self._encoder_ids[node]:
            return f
        codec = self.db.codec(self.db.message_by_id(f.arbitration_id).name)
        values = codec.decode(f.data)
        memo = s.memo.setdefault(node, {})
        if kind == "encoder_stuck":
            if ts < s.start or "pos" not in memo:
                memo["pos"] = values["Pos_Estimate"]
            if not s.within(ts):
                return f
            values = {"Pos_Estimate": memo["pos"], "Vel_Estimate": 0.0}
        else:  # encoder_noise
            if not s.within(ts):
                return f
            values = {"Pos_Estimate": values["Pos_Estimate"] + s.fault.pos_std * s.rng.standard_normal(),
                      "Vel_Estimate": values["Vel_Estimate"] + s.fault.vel_std * s.rng.standard_normal()}  # fmt: skip
        s.affected += 1
        return _copy(f, data=bytearray(codec.encode(values)))

    def _drive_fault(self, s: _Slot, f: Any, drive: ODriveAxis, node: str, memo: dict[str, Any], t: float) -> None:
        """One drive fault on one drive at t (t >= its start)."""
        over = t >= s.end
        if f.kind == "estop":
            if not memo:
                estop = self.db.message(f"{self._prefix[node]}_Estop")
                drive.on_frame(Frame(timestamp=t, arbitration_id=estop.frame_id, is_extended_id=False, dlc=0, data=b""), t)
                memo["done"] = True
                s.affected += 1
        elif f.kind == "watchdog":
            if not memo:
                memo.update(saved=drive.watchdog_timeout, trips=drive.counters["watchdog"])
                drive.watchdog_timeout = FORCED_WATCHDOG
            elif "restored" not in memo:
                tripped = drive.counters["watchdog"] > memo["trips"]
                if (over and s.end > s.start) or (s.end == s.start and tripped):
                    drive.watchdog_timeout = memo["saved"]
                    memo["restored"] = True
                    s.affected += drive.counters["watchdog"] - memo["trips"]
        elif f.kind == "current_limit":
            if not memo:
                memo["saved"] = drive.current_limit
                drive.current_limit = f.limit
            elif over and "restored" not in memo:
                drive.current_limit = memo["saved"]
                memo["restored"] = True
        else:  # under_voltage
            if not memo:
                memo["saved"] = drive.bus_voltage
                drive.bus_voltage = f.voltage
            if over:
                if "restored" not in memo:
                    drive.bus_voltage = memo["saved"]
                    memo["restored"] = True
                return
            error = self.db.choice(f"{self._prefix[node]}_Heartbeat", "Axis_Error", "DC_BUS_UNDER_VOLTAGE")
            if f.voltage < f.trip_level and (drive.armed or not drive.active_errors & error):
                # ODriveAxis has no public way to raise an error; this is its own disarm path.
                drive._disarm(t, error, "dc_bus_under_voltage")
                s.affected += 1


def _copy(msg: can.Message, **changes: Any) -> Frame:
    fields: dict[str, Any] = {
        "timestamp": msg.timestamp, "arbitration_id": msg.arbitration_id, "is_extended_id": msg.is_extended_id,
        "is_remote_frame": msg.is_remote_frame, "is_error_frame": msg.is_error_frame, "channel": msg.channel,
        "dlc": msg.dlc, "data": bytearray(msg.data), "is_fd": msg.is_fd, "is_rx": msg.is_rx,
        "bitrate_switch": msg.bitrate_switch, "error_state_indicator": msg.error_state_indicator,
    }  # fmt: skip
    fields.update(changes)
    return Frame(**fields)


def _error_frame(t: float, error_class: int, data: list[int]) -> Frame:
    return Frame(timestamp=t, arbitration_id=error_class, is_extended_id=False, is_error_frame=True, dlc=8,
                 data=bytes(data))  # fmt: skip
