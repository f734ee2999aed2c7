"""What every fault is: a timed table, one class per kind, registered in KINDS, acting at hooks.

A fault is a frozen pydantic table (a scenario's `[[fault]]`, or a `--fault` string read by
`rig.faults.parse`). Its window is [t_start, t_end) or t_start + duration; without either it
lasts to the end of the run, except instants (WITHOUT_END). Each fault draws its random
numbers from its own numpy Generator, seeded by (seed, its index), so adding a fault does not
change the draws of the others.

Each kind is one class that registers itself in KINDS when it is defined (the one list of
kinds: the parser, the scenario's `Fault` union and the error messages read it) and owns its
behaviour by implementing some of BaseFault's hooks. The injector calls a hook only for the
faults whose kind implements it (`acts`), with the fault's state during the run (`Slot`) and
the run (`Run`: what a fault may touch). The kinds live by where they act: `frames`, `bus`,
`devices`, `imu`, `plant`.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Annotated, Any, ClassVar, Literal, Protocol

import can
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, NonNegativeFloat, PositiveFloat, model_validator

from can_dbc.codec import Frame, RigDatabase

if TYPE_CHECKING:
    from rig.devices.base import Drive
    from rig.faults.bus import Bus

EPS = 1e-12  # [s] how early a frame may be and still count as due
CanId = Annotated[int, Field(ge=0, le=0x7FF)]

KINDS: dict[str, type[BaseFault]] = {}  # kind -> its class, in the order they are defined


class BaseFault(BaseModel):
    """A timed fault. Without t_end or duration it lasts to the end of the run (WITHOUT_END)."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)

    TARGET: ClassVar[str | None] = None  # the field the CLI's positional second part sets
    WITHOUT_END: ClassVar[Literal["forever", "instant", "required"]] = "forever"
    INSTANT_ONLY: ClassVar[bool] = False
    DRIVE_PROFILES: ClassVar[tuple[str, ...] | None] = None  # the drive profiles it works with; None: any

    kind: str  # each kind narrows it to its Literal name: the union's tag
    t_start: NonNegativeFloat = 0.0  # [s]
    t_end: PositiveFloat | None = None  # [s]
    duration: PositiveFloat | None = None  # [s]

    @classmethod
    def __pydantic_init_subclass__(cls, **kwargs: Any) -> None:
        """Register a kind when its class is defined; the group bases (no kind name) are not kinds."""
        super().__pydantic_init_subclass__(**kwargs)
        kind = cls.model_fields["kind"].default
        if isinstance(kind, str):
            if kind in KINDS:
                raise TypeError(f"fault kind {kind!r} is defined twice: {KINDS[kind].__name__} and {cls.__name__}")
            KINDS[kind] = cls

    @model_validator(mode="after")
    def _window(self) -> BaseFault:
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

    # -- every fault: where its events come from, what it needs of the rig, its window's edges --

    def profile_refusal(self, profile: str) -> str | None:
        """Why it cannot act on drives of `profile` (`field: what is wrong`); None: it can."""
        if self.DRIVE_PROFILES is None or profile in self.DRIVE_PROFILES:
            return None
        allowed = " or ".join(repr(p) for p in self.DRIVE_PROFILES)
        return f"kind: {self.kind} faults need drives.profile {allowed}, not {profile!r}"

    def sources(self, run: Run) -> tuple[str, ...]:
        """The event sources it acts on: bus, a drive's node (ODrive_L, MIT_R, ...), MTi or plant."""
        return ("bus",)

    def prepare(self, slot: Slot, run: Run) -> None:
        """Check the fault against the rig and resolve what it acts on (e.g. `slot.ids`) before
        the run; a ValueError `field: what is wrong` refuses it."""

    def on_start(self, slot: Slot, run: Run) -> None:
        """At t_start: the fault_start event."""
        run.emit(slot.start, slot, "fault_start", fault=slot.label, kind=self.kind)

    def on_end(self, slot: Slot, run: Run) -> None:
        """At the end of a window (not an instant's): the fault_end event."""
        run.emit(slot.end, slot, "fault_end", fault=slot.label, kind=self.kind, affected=slot.affected)

    # -- the hooks where some kinds act (the injector calls each only for the kinds that have it) --

    def on_frame(self, slot: Slot, f: can.Message, direction: str, run: Run) -> list[can.Message]:
        """A frame of its IDs and direction ("tx", "rx") as the bus carries it: none, it, or several."""
        raise NotImplementedError

    def in_chain(self, slot: Slot, direction: str, arbitration_id: int) -> bool:
        """Whether frames of this direction and ID pass through its `on_frame`."""
        raise NotImplementedError

    def silences(self, slot: Slot, t: float) -> bool:
        """Whether the bus carries no frame at t."""
        raise NotImplementedError

    def flood(self, slot: Slot, limit: float, grow: bool, bus: Bus) -> float:
        """Put its own frames on the bus up to `limit`; return how far the bus is busy (see Babble)."""
        raise NotImplementedError

    def blocks_rx(self, slot: Slot, msg: can.Message) -> bool:
        """Whether the controller's frame `msg` never reaches the device it is for."""
        raise NotImplementedError

    def device_frame(self, slot: Slot, node: str, f: can.Message, run: Run) -> can.Message | None:
        """A frame of the device `node` (one of its sources) as the fault makes it; None: not sent."""
        raise NotImplementedError

    def act_on_drive(self, slot: Slot, drive: Drive, memo: dict[str, Any], t: float) -> None:
        """Act on a drive at t (from t_start on, even after the window: to restore it); `memo` is
        this fault's state for that drive."""
        raise NotImplementedError

    def on_truth(self, slot: Slot, values: dict[str, float], t: float) -> None:
        """Change the truth the IMU measures at t (plant output names), within the window."""
        raise NotImplementedError

    def disturb(self, u: dict[str, float], y: Mapping[str, float], plant: Mapping[str, float | bool]) -> None:
        """Add to the plant's disturbance inputs `u` within the window (`y`: its outputs,
        `plant`: its parameters)."""
        raise NotImplementedError

    def parameters(self) -> dict[str, float]:
        """The FMU parameters it sets for its window (the latest active fault's win)."""
        raise NotImplementedError


def acts(fault: BaseFault, hook: str) -> bool:
    """Whether the fault's kind implements `hook` (BaseFault's own stub raises NotImplementedError)."""
    return getattr(type(fault), hook) is not getattr(BaseFault, hook)


PENDING, ACTIVE, OVER = 0, 1, 2


@dataclass
class Slot:
    """One fault during a run: its window, its random stream, what it acts on and what it did."""

    index: int
    fault: BaseFault
    label: str  # format_fault's: its name in events and in summary.json
    sources: tuple[str, ...]  # event sources: bus, ODrive_L, ODrive_R, MTi, plant
    rng: np.random.Generator
    start: float
    end: float
    ids: frozenset[int] | None = None  # the frame IDs it acts on (None: all)
    directions: tuple[str, ...] = ()  # frame faults: "tx", "rx" or both
    state: int = PENDING  # then ACTIVE, then OVER
    affected: int = 0  # frames changed, dropped or sent by this fault
    memo: dict[Any, Any] = field(default_factory=dict)  # what its kind remembers (each kind says what)

    def within(self, t: float) -> bool:
        return self.start <= t < self.end


class Run(Protocol):
    """What a fault's behaviour may use of its run (the FaultInjector is one)."""

    db: RigDatabase
    drives: Mapping[str, Drive]  # the run's wheel drives by side ("L", "R"), of any profile
    plant: Mapping[str, float | bool]  # the scenario's plant parameters, the FMU's defaults for the others
    bitrate: float  # [bit/s]
    bus: Bus

    def emit(self, t: float, slot: Slot, name: str, **details: Any) -> None:
        """An event from each of the fault's sources."""
        ...


class Timeline:
    """Starts and ends the faults at their times: the events at the exact window edges, in the
    order the faults were given, whatever hook the injector is in when the time comes."""

    def __init__(self, slots: list[Slot], run: Run) -> None:
        self.slots = slots
        self.run = run
        self._next_change = min((s.start for s in slots), default=math.inf)

    def tick(self, now: float) -> None:
        if now < self._next_change:
            return
        upcoming = math.inf
        for s in self.slots:
            if s.state == PENDING and now >= s.start:
                s.state = ACTIVE
                s.fault.on_start(s, self.run)
            if s.state == ACTIVE and now >= s.end:
                s.state = OVER
                if s.end != s.start:  # an instant has only its start event
                    s.fault.on_end(s, self.run)
            upcoming = min(upcoming, s.start if s.state == PENDING else s.end if s.state == ACTIVE else math.inf)
        self._next_change = upcoming

    def finish(self, t: float) -> None:
        """The run ends at t: the faults still active get their fault_end event."""
        for s in self.slots:
            if s.state == ACTIVE:
                s.state = OVER
                self.run.emit(t, s, "fault_end", affected=s.affected, at_run_end=True)


def unsent(slot: Slot, f: can.Message) -> can.Message | None:
    """A device's frame under a fault that keeps it from sending: None (counted) in the window."""
    if slot.within(f.timestamp):
        slot.affected += 1
        return None
    return f


def copy_frame(msg: can.Message, **changes: Any) -> Frame:
    """The frame with `changes` (timestamp, data, ...), a new payload, the rest as it was."""
    fields: dict[str, Any] = {
        "timestamp": msg.timestamp,
        "arbitration_id": msg.arbitration_id,
        "is_extended_id": msg.is_extended_id,
        "is_remote_frame": msg.is_remote_frame,
        "is_error_frame": msg.is_error_frame,
        "channel": msg.channel,
        "dlc": msg.dlc,
        "data": bytearray(msg.data),
        "is_fd": msg.is_fd,
        "is_rx": msg.is_rx,
        "bitrate_switch": msg.bitrate_switch,
        "error_state_indicator": msg.error_state_indicator,
    }
    fields.update(changes)
    return Frame(**fields)


def did_you_mean(word: str, choices: Iterable[str]) -> str:
    """` (did you mean X?)` for the closest choice, for an error message; "" when none is close."""
    close = difflib.get_close_matches(word, list(choices), n=1)
    return f" (did you mean {close[0]}?)" if close else ""
