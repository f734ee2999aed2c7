"""Drive faults: what goes wrong in a wheel drive (watchdog, estop, current_limit, encoder_stuck,
encoder_noise, under_voltage, silent).

Some act on the drive itself, through its `Drive` interface only (`act_on_drive`), some on the
frames it sends (`device_frame`); a silent drive also takes none of the controller's frames
(`blocks_rx`).
"""

from __future__ import annotations

from typing import Any, ClassVar, Literal

import can
from pydantic import NonNegativeFloat

from can_dbc.codec import Frame
from rig.devices.base import Drive
from rig.devices.odrive import DRIVE_NODES, axis_prefix
from rig.faults.base import BaseFault, Run, Slot, copy_frame, unsent


class DriveFault(BaseFault):
    """Acts on one drive ("L", "R") or both."""

    TARGET: ClassVar[str | None] = "drive"
    drive: Literal["L", "R", "both"] = "both"

    def sources(self) -> tuple[str, ...]:
        return tuple(DRIVE_NODES.values()) if self.drive == "both" else (DRIVE_NODES[self.drive],)

    def frame_ids(self, run: Run, command: str | None = None) -> frozenset[int]:
        """The IDs of its drives' frames: every one, or those of one CANSimple command."""
        prefixes = tuple(axis_prefix(run.db, node) + "_" for node in self.sources())
        if command is None:
            return frozenset(m.frame_id for m in run.db.messages if m.name.startswith(prefixes))
        return frozenset(run.db.message(prefix + command).frame_id for prefix in prefixes)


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
    watchdog, not a command, disarms it)."""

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
