"""The CAN node runtime: what turns a plain control law into a controller on the bus.

It arms the two drives the way one arms the real ones, through the adapter of their profile
(controllers.drives: ODrive CANSimple, MIT mode, CiA 402), assembles IMU samples from the frames
sharing a GroupCounter, keeps the latest encoder estimates, and on every complete IMU sample
runs the law and sends the two wheel torques. Without a fresh IMU sample for `stale_periods`
sample periods it goes to a safe state (zero torque, then the drives stopped). The same code runs in the rig's
process on an in-process bus (`service`, called by the lockstep master) and in
its own process on vcan or a real adapter (`run`).
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping
from typing import Any

import can

from can_dbc.codec import Frame, RigDatabase, rig_database
from controllers.drives import NodeLink, make_adapter
from controllers.drives.base import SIDES
from controllers.estimator import ImuSample, StateEstimator
from controllers.laws import ControlLaw
from controllers.reference import Reference

ODRIVE = {"profile": "odrive"}  # the drives a node speaks to unless told (their nodes are in the DBC)
INTERNALS_PERIOD = 0.02  # s of sample time between published controller internals


class ControllerNode:
    """A controller under test, speaking only CAN."""

    def __init__(
        self,
        law: ControlLaw,
        bus: can.BusABC,
        r_wheel: float,
        reference: Callable[[float], Reference] = lambda t: Reference(),
        *,
        imu_period: float = 0.005,
        every: int = 1,
        stale_periods: float = 3.0,
        torque_limit: float = math.inf,
        stop_sending_at: float | None = None,
        telemetry: Any = None,
        db: RigDatabase | None = None,
        drives: Mapping[str, Any] = ODRIVE,
    ) -> None:
        """`telemetry` (rig.telemetry.publisher.Telemetry or NullTelemetry) receives the law's internals;
        `drives` is the resolved `[drives]` table, whose profile picks the drive adapter."""
        self.law = law
        self.bus = bus
        self.reference = reference
        self.imu_period = imu_period
        self.every = every  # control on every n-th IMU sample
        self._samples = 0
        self.stale_timeout = stale_periods * imu_period
        self.torque_limit = torque_limit
        self.db = db or rig_database()
        self.estimator = StateEstimator(r_wheel)
        self.events: list[tuple[float, str, dict]] = []
        self.counters: Counter[str] = Counter()
        self.sending = True
        self.stop_sending_at = stop_sending_at  # IMU sample time of a simulated crash: silent from then on
        self.telemetry = telemetry
        self._next_internals = 0.0
        self.safe = False
        self._sample = ImuSample()
        self._last_sample_at: float | None = None
        link = NodeLink(self._send, self.events, self.counters, lambda: not self.safe and self.sending)
        self.drives = make_adapter(drives, link, self.db)
        self.encoders = self.drives.encoders
        self._drive_ids = self.drives.frame_ids
        self._handlers: dict[int, Callable[[dict, float], None]] = {}
        for name, handler in (
            ("SampleTime", self._on_sample_time),
            ("GroupCounter", self._on_group_counter),
            ("Quaternion", self._on_quaternion),
            ("RateOfTurn", self._on_rate_of_turn),
            ("Acceleration", self._on_acceleration),
        ):
            self._handlers[self.db.message(name).frame_id] = handler
        self._codec_by_id = {m.frame_id: self.db.codec(m.name) for m in self.db.messages}

    def filters(self) -> list[dict]:
        """python-can filters for the frames this node reads (kernel filters on SocketCAN)."""
        ids = self._handlers.keys() | self._drive_ids
        return [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in sorted(ids)]

    # -- arming ---------------------------------------------------------------------------------

    def start(self, now: float) -> None:
        """Arm both drives, as their profile does (ODrive: clear errors, torque mode with
        passthrough, zero torque, closed loop)."""
        for side in SIDES:
            self.drives.arm(side, now)
        self._last_sample_at = now

    # -- frames in ------------------------------------------------------------------------------

    def handle(self, msg: can.Message, now: float) -> None:
        """Take one frame; frames that are not ours, or malformed, are counted and dropped."""
        if msg.is_error_frame or msg.is_remote_frame:
            self.counters["error_frames" if msg.is_error_frame else "remote_frames"] += 1
            return
        if msg.arbitration_id in self._drive_ids:
            self.drives.handle(msg, now)
            return
        handler = self._handlers.get(msg.arbitration_id)
        if handler is None:
            return
        codec = self._codec_by_id[msg.arbitration_id]
        if msg.dlc != codec.length or len(msg.data) != codec.length:
            self.counters[f"bad_dlc:{codec.name}"] += 1
            return
        handler(codec.decode(msg.data), now)

    def service(self, now: float) -> None:
        """Take every frame waiting on the bus, then check for stale input (lockstep, in-process)."""
        while (msg := self._recv(0.0, now)) is not None:
            self.handle(msg, now)
        self.check_stale(now)

    def _recv(self, timeout: float, now: float) -> can.Message | None:
        """A frame, or None; a bus error (interface down, bus-off) is counted, not raised: the
        node keeps running and its stale-input rule makes the drives safe meanwhile."""
        try:
            return self.bus.recv(timeout=timeout)
        except can.CanError as e:
            self.counters["recv_errors"] += 1
            if self.counters["recv_errors"] == 1 or self.counters["recv_errors"] % 1000 == 0:
                self.events.append((now, "recv_error", {"error": str(e), "count": self.counters["recv_errors"]}))
            return None

    def run(self, stop: threading.Event, clock: Callable[[], float] = time.monotonic) -> None:
        """Own-process loop: block on the bus, run on each IMU sample, until `stop` is set."""
        self.start(clock())
        while not stop.is_set():
            msg = self._recv(self.imu_period, clock())
            if msg is None and self.counters["recv_errors"]:
                stop.wait(self.imu_period)  # an interface that is down answers at once: do not spin
            now = clock()
            if msg is not None:
                self.handle(msg, now)
            self.check_stale(now)

    def check_stale(self, now: float) -> None:
        if self.safe or self._last_sample_at is None:
            return
        if now - self._last_sample_at > self.stale_timeout:
            self.safe = True
            self.events.append((now, "stale_input", {"last_sample_age": now - self._last_sample_at}))
            self.drives.safe()

    def _on_sample_time(self, v: dict, now: float) -> None:
        if self._sample.sample_time is not None and not self._sample.complete:
            self.counters["incomplete_imu_samples"] += 1
        self._sample = ImuSample(sample_time=float(v["SampleTime"]))

    def _on_group_counter(self, v: dict, now: float) -> None:
        self._sample.counter = int(v["GroupCounter"])

    def _on_quaternion(self, v: dict, now: float) -> None:
        self._sample.quaternion = (v["Q0"], v["Q1"], v["Q2"], v["Q3"])

    def _on_rate_of_turn(self, v: dict, now: float) -> None:
        self._sample.gyro = (v["GyrX"], v["GyrY"], v["GyrZ"])

    def _on_acceleration(self, v: dict, now: float) -> None:
        # Acceleration is the sample's last frame (highest ID): the sample is complete now.
        self._sample.acc = (v["AccX"], v["AccY"], v["AccZ"])
        if self._sample.complete:
            self._control(self._sample, now)
        else:
            self.counters["incomplete_imu_samples"] += 1

    # -- control --------------------------------------------------------------------------------

    def _control(self, sample: ImuSample, now: float) -> None:
        if self.sending and self.stop_sending_at is not None and sample.sample_time >= self.stop_sending_at:
            self.sending = False  # the simulated crash, on the IMU's clock (the same in any process)
            self.events.append((now, "stopped_sending", {"sample_time": sample.sample_time}))
        if self.safe:  # input is back after a stale period: arm again
            self.safe = False
            self.events.append((now, "input_resumed", {}))
            for side in SIDES:
                self.drives.arm(side, now)
        self._last_sample_at = now
        self._samples += 1
        if (self._samples - 1) % self.every:
            return
        x = self.estimator.estimate(sample, self.encoders["left"], self.encoders["right"])
        tau = self.law.control(x, self.reference(sample.sample_time))
        lim = self.torque_limit
        tau_L, tau_R = (min(max(float(t), -lim), lim) for t in tau)
        self.drives.torque("left", tau_L)
        self.drives.torque("right", tau_R)
        self.drives.commanded(now)
        if self.telemetry is not None and sample.sample_time >= self._next_internals:
            self._next_internals = sample.sample_time + INTERNALS_PERIOD
            internals = getattr(self.law, "internals", dict)()
            self.telemetry.controller(sample.sample_time, self.law.name, {**internals, "tau_L": tau_L, "tau_R": tau_R})

    # -- frames out -----------------------------------------------------------------------------

    def _send(self, frame_id: int, data: bytes) -> None:
        if not self.sending:
            return
        msg = Frame.of(0.0, frame_id, data)
        try:
            self.bus.send(msg)
        except can.CanError as e:
            self.counters["send_errors"] += 1
            self.events.append((time.monotonic(), "send_error", {"error": str(e)}))
