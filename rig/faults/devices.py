"""Drive faults: what goes wrong in a wheel drive (watchdog, estop, current_limit, encoder_stuck,
encoder_noise, under_voltage, silent; for CiA 402 drives also nmt_stop, drive_error, sync_lost).

Some act on the drive itself, through its `Drive` interface only (`act_on_drive`), some on the
frames it sends (`device_frame`); a silent drive also takes none of the controller's frames
(`blocks_rx`).
"""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, Literal

import can
from pydantic import Field, NonNegativeFloat

from can_dbc.codec import Frame
from rig.devices.base import Drive
from rig.devices.cia402 import Cia402Drive
from rig.devices.odrive import axis_prefix
from rig.faults.base import BaseFault, Run, Slot, copy_frame, unsent


class DriveFault(BaseFault):
    """Acts on one drive ("L", "R") or both, through the `Drive` interface, whatever the drive
    profile. A kind that needs one family's frames or objects names the profiles it works with
    (DRIVE_PROFILES), and a scenario refuses it for another rather than let it act on nothing."""

    TARGET: ClassVar[str | None] = "drive"
    DRIVE_PROFILES: ClassVar[tuple[str, ...] | None] = ("odrive", "mit", "cia402")
    drive: Literal["L", "R", "both"] = "both"

    def sides(self) -> tuple[str, ...]:
        return ("L", "R") if self.drive == "both" else (self.drive,)

    def sources(self, run: Run) -> tuple[str, ...]:
        missing = [side for side in self.sides() if side not in run.drives]
        if missing:
            raise ValueError(f"drive: the run has no drive {', '.join(missing)}")
        return tuple(run.drives[side].node for side in self.sides())

    def frame_ids(self, run: Run, command: str | None = None) -> frozenset[int]:
        """The IDs of its drives' frames: every one it takes (less the broadcasts the other drive
        takes too, CANopen's NMT and SYNC, unless both are targeted), or those of one CANSimple command."""
        if command is not None:
            prefixes = tuple(axis_prefix(run.db, node) + "_" for node in self.sources(run))
            return frozenset(run.db.message(prefix + command).frame_id for prefix in prefixes)
        ids = {i for side in self.sides() for i in run.drives[side].rx_ids}
        others = {i for side, d in run.drives.items() if side not in self.sides() for i in d.rx_ids}
        return frozenset(ids - others)


class Watchdog(DriveFault):
    """The drive's watchdog expires: at its next check after t_start (an instant), or whenever it
    is armed within the window. It goes through the drive's own watchdog path."""

    WITHOUT_END: ClassVar[Literal["forever", "instant", "required"]] = "instant"
    kind: Literal["watchdog"] = "watchdog"

    def act_on_drive(self, slot: Slot, drive: Drive, memo: dict[str, Any], t: float) -> None:
        """memo: the timeout to give back, the trips before, whether it was given back."""
        if not memo:
            memo.update(saved=drive.force_watchdog(), trips=drive.counters["watchdog"])
        elif "restored" not in memo:
            tripped = drive.counters["watchdog"] > memo["trips"]
            if (t >= slot.end and slot.end > slot.start) or (slot.end == slot.start and tripped):
                drive.watchdog_timeout = memo["saved"]
                memo["restored"] = True
                slot.affected += drive.counters["watchdog"] - memo["trips"]


class Estop(DriveFault):
    """An Estop frame reaches the drive at t_start, as if another node had sent it."""

    WITHOUT_END: ClassVar[Literal["forever", "instant", "required"]] = "instant"
    INSTANT_ONLY: ClassVar[bool] = True
    DRIVE_PROFILES: ClassVar[tuple[str, ...] | None] = ("odrive",)
    kind: Literal["estop"] = "estop"

    def act_on_drive(self, slot: Slot, drive: Drive, memo: dict[str, Any], t: float) -> None:
        """memo: done once sent."""
        if not memo:
            drive.on_frame(
                Frame(timestamp=t, arbitration_id=drive.frame_id("Estop"), is_extended_id=False, dlc=0, data=b""), t
            )
            memo["done"] = True
            slot.affected += 1


class CurrentLimit(DriveFault):
    """The drive's current limit drops to `limit` (a derating), restored at the end."""

    kind: Literal["current_limit"] = "current_limit"
    limit: NonNegativeFloat  # [A]

    def act_on_drive(self, slot: Slot, drive: Drive, memo: dict[str, Any], t: float) -> None:
        """memo: the limit to give back, whether it was given back."""
        if not memo:
            memo["saved"] = drive.current_limit
            drive.current_limit = self.limit
        elif t >= slot.end and "restored" not in memo:
            drive.current_limit = memo["saved"]
            memo["restored"] = True


class EncoderFault(DriveFault):
    """Changes the drive's Get_Encoder_Estimates frames within the window."""

    DRIVE_PROFILES: ClassVar[tuple[str, ...] | None] = ("odrive",)

    def prepare(self, slot: Slot, run: Run) -> None:
        slot.ids = self.frame_ids(run, "Get_Encoder_Estimates")

    def device_frame(self, slot: Slot, node: str, f: can.Message, run: Run) -> can.Message | None:
        if f.arbitration_id not in slot.ids:
            return f
        codec = run.db.codec(run.db.message_by_id(f.arbitration_id).name)
        values = self.estimates(slot, slot.memo.setdefault(node, {}), codec.decode(f.data), f.timestamp)
        if values is None:
            return f
        slot.affected += 1
        return copy_frame(f, data=bytearray(codec.encode(values)))

    def estimates(
        self, slot: Slot, memo: dict[str, float], values: dict[str, float], t: float
    ) -> dict[str, float] | None:
        """The Pos_Estimate and Vel_Estimate the frame carries instead of `values`; None: as they
        are. `memo`: this fault's state for the drive."""
        raise NotImplementedError


class EncoderStuck(EncoderFault):
    """Get_Encoder_Estimates holds the last position before the fault, velocity 0."""

    kind: Literal["encoder_stuck"] = "encoder_stuck"

    def estimates(
        self, slot: Slot, memo: dict[str, float], values: dict[str, float], t: float
    ) -> dict[str, float] | None:
        """memo["pos"]: the position it holds."""
        if t < slot.start or "pos" not in memo:
            memo["pos"] = values["Pos_Estimate"]
        if not slot.within(t):
            return None
        return {"Pos_Estimate": memo["pos"], "Vel_Estimate": 0.0}


class EncoderNoise(EncoderFault):
    """White noise on Get_Encoder_Estimates."""

    kind: Literal["encoder_noise"] = "encoder_noise"
    pos_std: NonNegativeFloat = 0.0  # [rev]
    vel_std: NonNegativeFloat = 0.0  # [rev/s]

    def estimates(
        self, slot: Slot, memo: dict[str, float], values: dict[str, float], t: float
    ) -> dict[str, float] | None:
        if not slot.within(t):
            return None
        return {
            "Pos_Estimate": values["Pos_Estimate"] + self.pos_std * slot.rng.standard_normal(),
            "Vel_Estimate": values["Vel_Estimate"] + self.vel_std * slot.rng.standard_normal(),
        }


class UnderVoltage(DriveFault):
    """The DC bus sags to `voltage`: Get_Bus_Voltage_Current reports it and, below ODrive's
    trip level, the drive sets DC_BUS_UNDER_VOLTAGE and disarms (again after any Clear_Errors
    while the sag lasts). The error stays latched after the window, as on ODrive."""

    DRIVE_PROFILES: ClassVar[tuple[str, ...] | None] = ("odrive", "mit")  # CiA 402: an EMCY code, not a bit
    kind: Literal["under_voltage"] = "under_voltage"
    voltage: NonNegativeFloat  # [V]
    trip_level: NonNegativeFloat = 8.0  # [V] ODrive's dc_bus_undervoltage_trip_level default

    def act_on_drive(self, slot: Slot, drive: Drive, memo: dict[str, Any], t: float) -> None:
        """memo: the voltage to give back, whether it was given back."""
        if not memo:
            memo["saved"] = drive.bus_voltage
            drive.bus_voltage = self.voltage
        if t >= slot.end:
            if "restored" not in memo:
                drive.bus_voltage = memo["saved"]
                memo["restored"] = True
            return
        error = drive.axis_error("DC_BUS_UNDER_VOLTAGE")
        if self.voltage < self.trip_level and (drive.armed or not drive.active_errors & error):
            drive.disarm(t, error, "dc_bus_under_voltage")
            slot.affected += 1


class Silent(DriveFault):
    """The drive stops answering: none of its frames reach the bus, none reach it (so its
    watchdog, not a command, disarms it; an MIT motor only stops replying). A CiA 402 drive
    alone still takes the NMT and SYNC broadcasts the other one takes."""

    kind: Literal["silent"] = "silent"

    def prepare(self, slot: Slot, run: Run) -> None:
        slot.ids = self.frame_ids(run)

    def blocks_rx(self, slot: Slot, msg: can.Message) -> bool:
        if slot.within(msg.timestamp) and msg.arbitration_id in slot.ids:
            slot.affected += 1
            return True
        return False

    def device_frame(self, slot: Slot, node: str, f: can.Message, run: Run) -> can.Message | None:
        return unsent(slot, f)


class NmtStop(DriveFault):
    """An NMT "stop remote node" reaches the CiA 402 drive at t_start, as if another master had
    sent it: no PDO, no SDO, and in OPERATION ENABLED a fault (the drive's abort connection)."""

    WITHOUT_END: ClassVar[Literal["forever", "instant", "required"]] = "instant"
    INSTANT_ONLY: ClassVar[bool] = True
    DRIVE_PROFILES: ClassVar[tuple[str, ...] | None] = ("cia402",)
    kind: Literal["nmt_stop"] = "nmt_stop"

    def act_on_drive(self, slot: Slot, drive: Drive, memo: dict[str, Any], t: float) -> None:
        """memo: done once sent."""
        if not memo and isinstance(drive, Cia402Drive):
            drive.on_frame(Frame.of(t, drive.frame_id("NMT"), bytes([0x02, drive.node_id])), t)
            memo["done"] = True
            slot.affected += 1


class DriveError(DriveFault):
    """The CiA 402 drive detects an internal error `code` at t_start (an EMCY error code, default
    0x2310 continuous over-current): transition 13, its EMCY, FAULT, until a fault reset."""

    WITHOUT_END: ClassVar[Literal["forever", "instant", "required"]] = "instant"
    INSTANT_ONLY: ClassVar[bool] = True
    DRIVE_PROFILES: ClassVar[tuple[str, ...] | None] = ("cia402",)
    kind: Literal["drive_error"] = "drive_error"
    code: Annotated[int, Field(ge=0x1000, le=0xFFFF)] = 0x2310

    def act_on_drive(self, slot: Slot, drive: Drive, memo: dict[str, Any], t: float) -> None:
        """memo: done once raised."""
        if not memo:
            drive.disarm(t, self.code, "drive_error")
            memo["done"] = True
            slot.affected += 1


class SyncLost(DriveFault):
    """No SYNC reaches the CiA 402 drives within the window (SYNC is a broadcast: both drives);
    each faults after its sync_loss_periods, with EMCY 0x8700."""

    WITHOUT_END: ClassVar[Literal["forever", "instant", "required"]] = "required"
    DRIVE_PROFILES: ClassVar[tuple[str, ...] | None] = ("cia402",)
    kind: Literal["sync_lost"] = "sync_lost"

    def prepare(self, slot: Slot, run: Run) -> None:
        if self.drive != "both":
            raise ValueError("drive: SYNC is a broadcast, a lost one reaches neither drive: give both")
        slot.ids = frozenset(run.drives[side].frame_id("SYNC") for side in self.sides())

    def blocks_rx(self, slot: Slot, msg: can.Message) -> bool:
        if slot.within(msg.timestamp) and msg.arbitration_id in slot.ids:
            slot.affected += 1
            return True
        return False
