"""FaultInjector: the faults of one run, called by the master at fixed points of its loop.

It sits between the emulated devices, the plant and the bus, and wraps what they emit; each
hook hands its frames or values to the faults whose kind acts there (`rig.faults.base.acts`),
in the order the faults were given, and knows no kind itself. Every fault emits
`fault_start` and `fault_end` events (instants only the first); bus faults add their
FMI-LS-BUS events (`can_bus_error`, `can_status`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import can
import numpy as np

from can_dbc.codec import RigDatabase, rig_database
from rig.devices.base import Drive
from rig.errors import FaultError
from rig.faults.base import EPS, BaseFault, Slot, Timeline, acts
from rig.faults.bus import Bus
from rig.faults.imu import IMU_CHANNELS
from rig.faults.parse import format_fault
from rig.plant.resources import variables_path
from rig.plant.variables import load_model_info


class FaultInjector:
    """The faults of one run, applied where the master calls them (see each hook).

    `plant`: the scenario's plant parameters (the FMU's defaults for those not given), for the
    ice patch's baseline and the slope's and payload's weights; `bitrate`: for bus times;
    `drives`: the run's drives by side, which the drive faults name and act on.
    """

    def __init__(
        self,
        faults: Sequence[BaseFault],
        seed: int = 0,
        db: RigDatabase | None = None,
        plant: Mapping[str, float | bool] | None = None,
        bitrate: float = 1_000_000.0,
        drives: Mapping[str, Drive] | None = None,
    ) -> None:
        self.db = db or rig_database()
        self.drives = dict(drives or {})
        self.bitrate = bitrate
        defaults = {v.name: v.start for v in load_model_info(variables_path()).variables if v.kind == "parameter"}
        self.plant = {**defaults, **(plant or {})}
        self.events: list[tuple[float, str, str, dict[str, Any]]] = []
        self.slots = [self._slot(index, fault, seed) for index, fault in enumerate(faults)]

        def hooked(hook: str) -> list[Slot]:
            return [s for s in self.slots if acts(s.fault, hook)]

        self.bus = Bus(bitrate, down=hooked("silences"), babble=hooked("flood"))
        self._frame = hooked("on_frame")
        self._blocking_rx = hooked("blocks_rx")
        self._drive = hooked("act_on_drive")
        self._truth = hooked("on_truth")
        self._disturbing = hooked("disturb")
        self._parameters = hooked("parameters")
        self._device_frames: dict[str, list[Slot]] = {}  # node -> the faults on its frames
        for s in hooked("device_frame"):
            for node in s.sources:
                self._device_frames.setdefault(node, []).append(s)
        self._chains: dict[tuple[str, int], list[Slot]] = {}  # (direction, ID) -> its frame faults
        self._baseline = {name: float(self.plant[name]) for s in self._parameters for name in s.fault.parameters()}
        self._parameters_set = self._baseline  # what the plant has now
        self._timeline = Timeline(self.slots, self)

    def _slot(self, index: int, fault: BaseFault, seed: int) -> Slot:
        label = format_fault(fault)
        rng = np.random.default_rng([seed, index])
        try:
            slot = Slot(index, fault, label, fault.sources(self), rng, fault.t_start, fault.end)
            fault.prepare(slot, self)
        except ValueError as e:
            raise FaultError(f"fault {index} ({label}): {e}") from None
        return slot

    def emit(self, t: float, slot: Slot, name: str, **details: Any) -> None:
        for source in slot.sources:
            self.events.append((t, source, name, {"fault": slot.label, **details}))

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
        return [
            {
                "fault": s.label,
                "kind": s.fault.kind,
                "t_start": s.start,
                "t_end": None if s.end == math.inf else s.end,
                "affected": s.affected,
                "events": events.get(s.label, []),
            }
            for s in self.slots
        ]

    def finish(self, t: float) -> None:
        """The run ends at t: the faults still active get their fault_end event."""
        self._timeline.finish(t)

    # -- frames: devices -> bus -> controller, controller -> bus -> drives ------------------------------

    def tx(self, msg: can.Message, t: float) -> list[can.Message]:
        """What goes on the bus now (t: the step time) for a frame a device sends: nothing, the
        frame, or several, in order; a frame the faults make later is held for `due`."""
        if not self.slots:  # no faults: the frame as it is (every frame of every run comes here)
            return [msg]
        self._timeline.tick(t)
        if self.bus.is_down(msg.timestamp):
            return []
        out: list[can.Message] = []
        for f in self._through(msg, "tx"):
            self.bus.arbitrate(f)
            if f.timestamp > t + EPS:
                self.bus.hold(f)
            else:
                out += self.bus.release(f.timestamp)
                out.append(f)
        return out

    def rx(self, msg: can.Message, t: float) -> list[can.Message]:
        """What reaches the drives for a frame the controller sent, stamped with its delivery time
        (msg.timestamp, or later when delayed: keep the delivery queue ordered by time)."""
        if not self.slots:
            return [msg]
        self._timeline.tick(t)
        if self.bus.is_down(msg.timestamp) or any(s.fault.blocks_rx(s, msg) for s in self._blocking_rx):
            return []
        frames = [*self.bus.rx_late, *self._through(msg, "rx")]
        self.bus.rx_late = []
        for f in frames:
            self.bus.arbitrate(f)
        return frames

    def due(self, t: float) -> list[can.Message]:
        """The frames whose time on the bus has come by t: held (delayed) frames, the babbler's
        flood, bus-off's error frames. Call once per step, after the devices' frames went out."""
        if not self.slots:
            return []
        self._timeline.tick(t)
        self.bus.flood_until(t)
        return self.bus.release(t)

    def device_frames(self, node: str, frames: list[can.Message], t: float) -> list[can.Message]:
        """A device's frames as its fault makes them (node: the DBC node, ODrive_L, ODrive_R, MTi):
        a silent drive or an IMU dropout sends none, a stuck or noisy sensor sends wrong values."""
        slots = self._device_frames.get(node)
        if not slots:
            return frames
        self._timeline.tick(t)
        out = []
        for f in frames:
            kept: can.Message | None = f
            for s in slots:
                kept = s.fault.device_frame(s, node, kept, self)
                if kept is None:
                    break
            if kept is not None:
                out.append(kept)
        return out

    def _through(self, msg: can.Message, direction: str) -> list[can.Message]:
        """The frame after the frame faults of its ID and direction, in declaration order."""
        frames = [msg]
        if msg.is_error_frame:
            return frames
        key = (direction, msg.arbitration_id)
        chain = self._chains.get(key)
        if chain is None:
            chain = self._chains[key] = [s for s in self._frame if s.fault.in_chain(s, direction, msg.arbitration_id)]
        for s in chain:
            frames = [out for f in frames for out in s.fault.on_frame(s, f, direction, self)]
        return frames

    # -- devices and plant ---------------------------------------------------------------------------

    def apply_device_faults(self, t: float, drives: Mapping[str, Drive]) -> None:
        """Act on the drives (keyed "L", "R"): call before they update at t."""
        if not self._drive:
            return
        self._timeline.tick(t)
        for s in self._drive:
            for drive in drives.values():
                if drive.node in s.sources and t >= s.start:
                    s.fault.act_on_drive(s, drive, s.memo.setdefault(drive.node, {}), t)

    def imu_truth(
        self, t: float, theta: float, alpha: float, gyro: Sequence[float], acc: Sequence[float]
    ) -> tuple[float, float, tuple[float, ...], tuple[float, ...]]:
        """The truth the IMU measures at t (bias, drift, noise added), as XsensMTi.update takes it."""
        if not self._truth:
            return theta, alpha, tuple(gyro), tuple(acc)
        self._timeline.tick(t)
        values = dict(zip(IMU_CHANNELS, (theta, alpha, *gyro, *acc), strict=True))
        for s in self._truth:
            if s.within(t):
                s.fault.on_truth(s, values, t)
        v = [values[c] for c in IMU_CHANNELS]
        return v[0], v[1], tuple(v[2:5]), tuple(v[5:8])

    def plant_inputs(self, t: float, u: dict[str, float], y: Mapping[str, float]) -> None:
        """Add the pushes, payloads and slopes active at t to the disturbance inputs `u` (FMU input
        names); `y`: the plant outputs at t (the payload's moment needs alpha)."""
        if not self._disturbing:
            return
        self._timeline.tick(t)
        for s in self._disturbing:
            if s.within(t):
                s.fault.disturb(u, y, self.plant)

    def plant_parameters(self, t: float) -> dict[str, float] | None:
        """The FMU parameters to set now (all in one Plant.set call), or None: an ice patch's
        friction at its start, the scenario's again at its end (the latest active fault wins)."""
        if not self._parameters:
            return None
        self._timeline.tick(t)
        active = [s for s in self._parameters if s.within(t)]
        latest = max(active, key=lambda s: (s.start, s.index), default=None)
        wanted = latest.fault.parameters() if latest else self._baseline
        if wanted == self._parameters_set:
            return None
        self._parameters_set = wanted
        return dict(wanted)
