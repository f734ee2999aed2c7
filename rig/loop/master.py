"""The co-simulation master: the loop that makes a controller believe it drives a real robot.

Each communication step (1 ms by default) at time t:

1. command frames whose delivery time has come reach the drives (their
   answers, e.g. RTR polls, go out at once);
2. the drives and the IMU turn the plant's outputs at t into the frames real
   devices send, on their own clocks (each works only when something falls due:
   the IMU's truth is gathered only at its sample times, a drive between its
   frame times and commands only notes the time and its wheel);
3. lockstep only: if an IMU sample went out, the rig waits (with a timeout)
   for the controller's two torque commands; they are delivered
   `command_latency` later;
4. the drives' torques and the scenario's disturbances drive the plant from t
   to t + step; the record, the metrics and the telemetry see the result.

Lockstep runs on simulated time (frames are stamped with it, so the log is a
record of the simulated bus) and as fast as the computer allows. Real-time
runs pace the same step on absolute wall-clock deadlines; a step that starts
late is an overrun, handled by the scenario's policy:

- `catch-up`: late steps run back to back until the loop is on time again
  (simulated time stays locked to the wall clock on average);
- `skip`: the missed periods are integrated in one longer plant step, and the
  devices emit what fell due meanwhile (simulated time stays locked, fewer
  steps);
- `re-anchor`: the deadlines restart from now (the step rate is kept,
  simulated time falls behind the wall clock by the overrun).

A real-time run keeps its block work off the step (the record's writes go to a writer thread,
rig.record.worker; the metrics fold preallocated arrays), times every step
(rig.loop.step_probe: summary.json's `realtime.step` names the longest) and, when the
scenario asks (`[rig] realtime`, `--rt`), applies the real-time hygiene of rig.loop.hygiene
around the loop. docs/realtime.md says what each does and what was measured.
"""

from __future__ import annotations

import heapq
import itertools
import math
import threading
import time
from collections import Counter
from typing import Any, TypeVar

import can
from tqdm import tqdm

from can_dbc.codec import Frame, rig_database
from controllers.node import ControllerNode
from rig.devices.base import Device, Drive, Imu
from rig.devices.profiles import build_drives
from rig.devices.xsens import CHANNELS, XsensMTi
from rig.errors import BusLost
from rig.faults import FaultInjector
from rig.loop.hygiene import RealtimeHygiene
from rig.loop.pacing import Lateness
from rig.loop.step_probe import StepProbe
from rig.plant.fmu import INPUTS, Plant
from rig.record.metrics import Metrics
from rig.record.writer import RunRecord
from rig.scenario import Scenario
from rig.telemetry.publisher import NullTelemetry

IMU_TRUTH = ("theta", "alpha", "gyro_x", "gyro_y", "gyro_z", "acc_x", "acc_y", "acc_z")  # outputs the IMU senses
TILT_STEP_PULSE = 0.05  # s, the length of the push a tilt step test gives the body
CONTROLLER_LOST_AFTER = 3  # consecutive lockstep timeouts before the rig stops waiting
BUS_LOST_AFTER = 2.0  # s (wall clock) of nothing but bus errors that ends a run: a short bus-off is survived

EventT = TypeVar("EventT")  # an entry of an event list (a drive's, the controller's, the faults')


class Master:
    """One run of a scenario: the plant, two drives and an IMU on `bus`, and the run record.

    `node` is an in-process controller on its own bus (an in-process bus or any
    other): lockstep calls its `service` synchronously, real-time runs it in a
    thread. Without a node the rig serves whatever is on the bus (another
    process, or real hardware). `sample_steps` has the real-time loop's step probe name what
    ran in its long steps (the bench's instrument).
    """

    def __init__(
        self,
        scenario: Scenario,
        bus: can.BusABC,
        metrics: Metrics,
        node: ControllerNode | None = None,
        telemetry: Any = None,
        progress: bool = False,
        sample_steps: bool = False,
    ) -> None:
        self.s = scenario
        self.bus = bus
        self.record: RunRecord  # the run's, given to run()
        self.metrics = metrics
        self.node = node
        self.telemetry = telemetry or NullTelemetry()
        self._telemetry_on = not isinstance(self.telemetry, NullTelemetry)
        self._next_second = 1.0  # simulated time of the next bus sample
        self._timing_due = False  # the timing sample, due at the step after the bus sample's
        self.progress = progress
        self.db = rig_database()
        self.dt = scenario.rig.step
        self.n_steps = round(scenario.rig.duration / self.dt)
        self.lockstep = scenario.rig.mode == "lockstep"
        self._latency = scenario.rig.command_latency  # read per frame: not through pydantic
        self._reference_at, self._disturbances_at = scenario.signal_functions()
        self.counters: Counter[str] = Counter()  # what went wrong on the rig's side, for summary.json
        self._recorded: Counter[str] = Counter()  # how many entries of each event list are in the record
        self.plant = Plant()
        self.plant.setup(scenario.plant.model_dump())  # type: ignore[attr-defined]
        self.drives: dict[str, Drive] = build_drives(scenario.drives.model_dump(), self.db)  # by side, "L" then "R"
        imu = scenario.imu
        self.imu: Imu = XsensMTi(
            db=self.db,
            seed=scenario.rig.seed,
            rate_hz=imu.rate_hz,
            noise_ratio=imu.noise_ratio,
            noise_std=_imu_channels(imu.noise_std.gyro, imu.noise_std.acc, math.degrees(imu.noise_std.euler)),
            bias=_imu_bias(imu.bias.gyro, imu.bias.acc),
        )
        self._rx: dict[
            int, list[Device]
        ] = {}  # frame ID -> the devices that receive it (CANopen's NMT, SYNC: both drives)
        for device in (*self.drives.values(), self.imu):
            for frame_id in device.rx_ids:
                self._rx.setdefault(frame_id, []).append(device)
        self._torque_ids = {i for drive in self.drives.values() for i in drive.command_ids}
        self.faults = FaultInjector(
            scenario.fault,
            seed=scenario.fault_seed,
            db=self.db,
            plant=scenario.plant.model_dump(),  # type: ignore[attr-defined]
            bitrate=scenario.bus.bitrate,
            drives=self.drives,
        )
        self._imu_ids = {m.frame_id for m in self.db.messages if self.imu.node in m.senders}
        self._pending: list[tuple[float, int, can.Message]] = []  # heap: (delivery time, arrival, frame)
        self._arrivals = itertools.count()
        self._timeouts_in_a_row = 0
        self._bus_errors_in_a_row = 0
        self._bus_failing_since: float | None = None
        self.controller_lost = False
        self._heard_controller = False  # lockstep, controller in another process: its first frame seen
        self.stop_signal: int | None = None  # set by a signal handler: the loop stops at the next step
        self.lateness = Lateness()
        self.steps = StepProbe(0 if self.lockstep else self.n_steps, sample=sample_steps and not self.lockstep)
        self.hygiene = RealtimeHygiene(None if self.lockstep else scenario.rig.realtime)
        self._output_names = self.plant.output_names
        self.columns = [*INPUTS, *self._output_names]
        index = {name: i for i, name in enumerate(self._output_names)}
        self._wheels = [  # what each drive senses of the step's outputs: its wheel's angle and rate
            (drive, index[f"phi_{side}"], index[f"phi_dot_{side}"]) for side, drive in self.drives.items()
        ]
        self._imu_truth = tuple(index[name] for name in IMU_TRUTH)
        self._y = self._read_outputs()
        self._u = [0.0] * len(INPUTS)
        self._fallen_seen = False
        self._slipping = False
        self.wall_time = 0.0
        self._tilt_pulse = _tilt_step_torque(scenario)
        self._node_thread: tuple[threading.Thread, threading.Event] | None = None  # real time: the controller's

    # -- the loop ---------------------------------------------------------------------------------

    def run(self, record: RunRecord) -> None:
        """Run to the scenario's duration, streaming into `record` (which the caller closes)."""
        self.record = record
        self._event(0.0, "rig", "run_start", scenario=self.s.name, mode=self.s.rig.mode)
        self.record.plant_row(0.0, self._row())
        if self.node is not None and self.lockstep:
            self.node.start(0.0)
        bar = tqdm(total=self.n_steps, unit="step", disable=not self.progress, mininterval=0.5, leave=False)
        self._wall0 = wall0 = time.perf_counter()
        try:
            if self.lockstep:
                for k in range(self.n_steps):
                    self._stop_if_asked()
                    self._step(k, k * self.dt, self.dt)
                    if k % 1000 == 0:
                        bar.update(1000 if k else 1)
            else:
                self._run_realtime(bar)
        finally:
            bar.close()
            self.wall_time = time.perf_counter() - wall0
            self.faults.finish(self.plant.time)
            self._fault_events()
            self._publish_bus(self.plant.time, final=True)
            self._publish_timing(self.plant.time)
            self._event(self.plant.time, "rig", "run_end", scenario=self.s.name)
            self._stop_node()

    def _stop_if_asked(self) -> None:
        """A signal asked the run to stop (rig.loop.run.stop_on_signals): stop here, between steps."""
        if self.stop_signal is not None:
            raise KeyboardInterrupt(f"signal {self.stop_signal}")

    def close(self) -> None:
        self._stop_node()
        self.plant.close()

    def _step(self, k: int, t: float, h: float) -> None:
        faults = self.faults
        self._deliver(t)
        faults.apply_device_faults(t, self.drives)
        if parameters := faults.plant_parameters(t):
            self.plant.set(parameters)
        y, out = self._y, self._outputs
        frames: list[can.Message] = []
        for drive, i_phi, i_phi_dot in self._wheels:  # each senses its wheel, relative to the body
            if drive_frames := drive.update(t, out[i_phi], out[i_phi_dot]):
                frames += faults.device_frames(drive.node, drive_frames, t)
        imu_frames: list[can.Message] = []
        if self.imu.next_sample <= t:  # the IMU's truth, and its faults, only at its sample times
            theta, alpha, gx, gy, gz, ax, ay, az = (out[i] for i in self._imu_truth)
            theta, alpha, gyro, acc = faults.imu_truth(t, theta, alpha, (gx, gy, gz), (ax, ay, az))
            imu_frames = self.imu.update(t, theta, alpha, gyro, acc)
            frames += faults.device_frames(self.imu.node, imu_frames, t)
        sample_out = False  # whether an IMU frame reached the bus
        on_bus = [out for frame in frames for out in faults.tx(frame, t)] + faults.due(t)
        for msg in on_bus:
            self._send(msg)
            sample_out |= not msg.is_error_frame and msg.arbitration_id in self._imu_ids
        if self.lockstep and imu_frames:  # a sample fell due: the controller's turn
            self._wait_for_commands(t, sample_out)
        elif not (self.lockstep and self.node):  # an in-process node in lockstep only speaks when served
            self._receive(t, block=False)

        dist = self._disturbances_at(t)
        faults.plant_inputs(t, dist, y)
        self._u = u = [self.drives["L"].torque, self.drives["R"].torque, *(dist[n] for n in INPUTS[2:])]
        if self._tilt_pulse and self._tilt_pulse[0] <= t < self._tilt_pulse[0] + TILT_STEP_PULSE:
            u[INPUTS.index("tau_dist_pitch")] += self._tilt_pulse[1]
        self.plant.set_inputs(u)
        self.plant.step(h)
        t1 = self.plant.time
        self._y = y = self._read_outputs()
        self.record.plant_row(t1, self._row())
        ref = self._reference_at(t1)
        y["tau_L"], y["tau_R"] = u[0], u[1]
        self.metrics.plant_step(t1, y, ref.v, ref.theta)
        self._watch_plant(t1)
        if self._telemetry_on and self.telemetry.plant(t1, y):
            self.telemetry.inputs(t1, dict(zip(INPUTS, u, strict=True)))
        if self._timing_due:
            self._timing_due = False
            self._publish_timing(t1)
        if t1 >= self._next_second - 1e-9:
            self._next_second += 1.0
            self._publish_bus(t1)
            self._timing_due = self._telemetry_on

    def _run_realtime(self, bar: tqdm) -> None:
        policy = self.s.rig.overrun
        if self.node is not None:
            stop = threading.Event()
            start = time.perf_counter()
            thread = threading.Thread(
                target=self.node.run, args=(stop, lambda: time.perf_counter() - start), name="controller", daemon=True
            )
            thread.start()
            self._node_thread = (thread, stop)
        # the hygiene after the controller's and the probe's threads have started: they keep the
        # normal policy and CPUs (a thread inherits its creator's)
        with self.steps, self.hygiene:
            pace, probe = self.hygiene.pace, self.steps
            anchor, k_anchor, k = time.perf_counter(), 0, 0
            while k < self.n_steps:
                self._stop_if_asked()
                deadline = anchor + (k - k_anchor) * self.dt
                pace(deadline)
                late = time.perf_counter() - deadline
                self.lateness.values.append(late)
                h, advance = self.dt, 1
                if late > self.dt:
                    self.lateness.overruns += 1
                    missed = int(late / self.dt)
                    if policy == "skip":
                        advance = min(1 + missed, self.n_steps - k)
                        h = advance * self.dt
                        self.lateness.skipped_steps += advance - 1
                    elif policy == "re-anchor":
                        anchor, k_anchor = time.perf_counter(), k
                probe.begin(self.plant.time)
                self._step(k, self.plant.time, h)
                probe.end()
                k += advance
                if k % 1000 < advance:
                    bar.update(1000)

    # -- frames -----------------------------------------------------------------------------------

    def _send(self, msg: can.Message) -> None:
        if not self.lockstep:
            msg.timestamp = self.plant.time
        try:
            self.bus.send(msg)
            if self._bus_failing_since is not None:
                self._bus_recovered(msg.timestamp)
        except can.CanError as e:
            self._bus_error(msg.timestamp, "send", e)
            return
        self._log_frame(msg)

    def _receive(self, t: float, block: bool, deadline: float | None = None) -> set[int]:
        """Take frames from the bus (until `deadline` if blocking); returns the torque IDs seen."""
        torques: set[int] = set()
        while True:
            timeout = 0.0 if not block or deadline is None else max(0.0, deadline - time.perf_counter())
            try:
                msg = self.bus.recv(timeout=timeout)
                if self._bus_failing_since is not None:
                    self._bus_recovered(t)
            except can.CanError as e:
                self._bus_error(t, "recv", e)
                return torques
            if msg is None:
                return torques
            t_rx = t + self._latency if self.lockstep else self.plant.time
            msg = Frame.as_received(msg, t_rx, msg.channel, msg.is_rx)  # a sent frame is never changed
            if msg.arbitration_id in self._torque_ids and not msg.is_remote_frame:
                torques.add(msg.arbitration_id)  # the controller answered, whatever the bus does with it
            for m in self.faults.rx(msg, t_rx):  # the log holds what the bus carried: after the faults
                self._log_frame(m)
                heapq.heappush(self._pending, (m.timestamp, next(self._arrivals), m))
            if block and torques == self._torque_ids:
                return torques

    def _wait_for_commands(self, t: float, sample_out: bool = True) -> None:
        if self.node is not None:  # served at every due sample, so that it notices stale input
            self.node.service(t)
            self._receive(t, block=False)
            return
        if not sample_out:  # a fault kept the sample off the bus: nothing to wait for
            self._receive(t, block=False)
            return
        if self.controller_lost:
            if self._receive(t, block=False):
                self.controller_lost = False
                self._event(t, "rig", "controller_back")
            return
        # Until a node has been heard from, wait for it to start (seconds of imports on a slow
        # machine), not for one answer: simulated time stands still meanwhile, so it finds the robot
        # as it was at t = 0, and this wait counts as no timeout.
        heard = self._heard_controller
        waited = time.perf_counter()
        timeout = self.s.rig.lockstep_timeout if heard else self.s.rig.start_timeout
        seen = self._receive(t, block=True, deadline=waited + timeout)
        if not heard and (seen or self._pending):
            self._heard_controller = True
            self._event(t, "rig", "controller_heard", waited_s=round(time.perf_counter() - waited, 3))
            if seen != self._torque_ids:
                return
        if seen == self._torque_ids:
            self._timeouts_in_a_row = 0
            return
        self.counters["lockstep_timeouts"] += 1
        self._timeouts_in_a_row += 1
        if self._timeouts_in_a_row >= CONTROLLER_LOST_AFTER:
            self.controller_lost = True
            self._event(t, "rig", "controller_lost", timeouts=self._timeouts_in_a_row)

    def _deliver(self, t: float) -> None:
        while self._pending and self._pending[0][0] <= t + 1e-12:
            t_rx, _, msg = heapq.heappop(self._pending)
            devices = self._rx.get(msg.arbitration_id)
            if devices is None:
                self.counters["error_frames" if msg.is_error_frame else "unknown_id_frames"] += 1
                continue
            for device in devices:
                for answer in self.faults.device_frames(device.node, device.on_frame(msg, t_rx), t):
                    for out in self.faults.tx(answer, t):
                        self._send(out)

    def _log_frame(self, msg: can.Message) -> None:
        self.record.frame(msg)
        self.metrics.frame(msg.timestamp, msg.arbitration_id, msg.dlc, msg.is_remote_frame, msg.is_error_frame)

    def _bus_recovered(self, t: float) -> None:
        self._event(t, "bus", "bus_recovered", failed_calls=self._bus_errors_in_a_row)
        self._bus_errors_in_a_row, self._bus_failing_since = 0, None

    def _bus_error(self, t: float, where: str, e: Exception) -> None:
        self.counters[f"bus_{where}_errors"] += 1
        self._bus_errors_in_a_row += 1
        now = time.perf_counter()
        if self._bus_failing_since is None:
            self._bus_failing_since = now
            self._event(t, "bus", "bus_error", where=where, error=str(e))
        elif now - self._bus_failing_since > BUS_LOST_AFTER:
            raise BusLost(
                f"the CAN bus failed {self._bus_errors_in_a_row} times in a row for {BUS_LOST_AFTER:g} s ({where}): {e}"
            )

    # -- plant and devices ------------------------------------------------------------------------

    def _read_outputs(self) -> dict[str, float | bool]:
        """Every output (the record's row has them all), in one call each for the reals and the
        Booleans; by name for the step's consumers that take a mapping (metrics, faults, telemetry)."""
        self._outputs = self.plant.read_outputs()  # in _output_names' order
        return dict(zip(self._output_names, self._outputs, strict=True))

    def _row(self) -> list[float]:
        return [*self._u, *self._outputs]

    def _watch_plant(self, t: float) -> None:
        y = self._y
        if y["slipping"] != self._slipping:
            self._slipping = bool(y["slipping"])
            self._event(t, "plant", "slip_start" if self._slipping else "slip_stop", F_lat=y["F_lat"])
        if y["fallen"] and not self._fallen_seen:
            self._fallen_seen = True
            self._event(t, "plant", "fall", alpha=y["alpha"])
        for drive in self.drives.values():
            for te, name, details in self._unrecorded(drive.node, drive.events):
                self._event(te, drive.node, name, **details)
        self._fault_events()
        if self.node is not None:
            for te, name, details in self._unrecorded("controller", self.node.events):
                self._event(te, "controller", name, **details)

    def _fault_events(self) -> None:
        for te, source, name, details in self._unrecorded("faults", self.faults.events):
            self._event(te, source, name, **details)
            self.record.marker(te, fault_marker(source, name, details))

    def _unrecorded(self, key: str, events: list[EventT]) -> list[EventT]:
        """The entries of `events` (a list that only grows, named `key`) not in the record yet."""
        start, self._recorded[key] = self._recorded[key], len(events)
        return events[start:]

    def _event(self, t: float, source: str, name: str, **details: Any) -> None:
        self.record.event(t, source, name, **details)
        self.telemetry.event(t, source, name, **details)

    def _publish_bus(self, t: float, final: bool = False) -> None:
        """The bus telemetry, once a simulated second and at the end. It and the timing sample go in
        two steps one after the other: together they were over a millisecond of one real-time step.
        With telemetry off, nothing: a real-time step would wait for figures nobody reads."""
        if self._telemetry_on:
            self.telemetry.bus(t, self.metrics.bus_snapshot(), final=final)

    def _publish_timing(self, t: float) -> None:
        """The timing telemetry (real-time factor, the last second's lateness), at the step after
        each bus sample, and at the end."""
        if not self._telemetry_on:
            return
        wall = time.perf_counter() - self._wall0
        late = self.lateness.values
        period = {f"lateness_{k}": v for k, v in self.lateness.percentiles(last=max(1, round(1.0 / self.dt))).items()}
        self.telemetry.timing(
            t,
            {
                "rtf": t / wall if wall > 0 else None,
                "mode": self.s.rig.mode,
                "wall_s": wall,
                "lateness_us": late[-1] * 1e6 if late else None,
                **(period if late else dict.fromkeys(period)),
                "overruns": self.lateness.overruns,
                "skipped_steps": self.lateness.skipped_steps,
            },
        )

    def _stop_node(self) -> None:
        if self._node_thread is not None:
            thread, stop = self._node_thread
            stop.set()
            thread.join(timeout=2.0)
            self._node_thread = None

    def summary(self) -> dict[str, Any]:
        """The rig's part of summary.json (the record adds status, metrics and files)."""
        wall = self.wall_time
        events = [e for d in self.drives.values() for e in d.events]
        drives = {
            side: {"state": d.state, "armed": d.armed, "counters": dict(d.counters)} for side, d in self.drives.items()
        }
        summary: dict[str, Any] = {
            "real_time_factor": self.plant.time / wall if wall > 0 else math.inf,
            "rig_counters": dict(self.counters),
            "drives": drives,
            "faults": {
                "watchdog": sum(1 for _, n, _ in events if n == "watchdog"),
                "estop": sum(1 for _, n, _ in events if n == "estop"),
                "controller_lost": self.controller_lost,
                "injected": self.faults.summary(),
            },
        }
        if self.node is not None:
            names = Counter(name for _, name, _ in self.node.events)
            summary["controller"] = {
                "name": self.node.law.name,
                "counters": dict(self.node.counters),
                "safe_episodes": names["stale_input"],
                "rearms": names["rearm"],
            }
        if not self.lockstep:
            summary["realtime"] = {
                **self.lateness.summary(self.dt),
                "step": self.steps.summary(self.lateness.values),
                "hygiene": self.hygiene.report(),
            }
        return summary


def fault_marker(source: str, name: str, details: dict[str, Any]) -> str:
    """A fault event as the bus log's marker text: `source name key=value ...` (the fault first)."""
    return " ".join([source, name, *(f"{k}={v}" for k, v in details.items())])


def _tilt_step_torque(s: Scenario) -> tuple[float, float] | None:
    """(start, torque) of the tilt step's pitch push: with the wheels free, upright, the body's
    tilt obeys alpha'' = (m11 / Delta0) tau, so alpha = m11 tau T^2 / (2 Delta0) at the end."""
    step = s.reference.tilt_step
    if step is None:
        return None
    p: Any = s.plant  # the table generated from the FMU's variables
    m11 = p.m_body + p.m_chassis + 2 * p.m_wheel + 2 * p.I_wheel / p.r_wheel**2
    delta0 = m11 * (p.I_body_pitch + p.m_body * p.l_com**2) - (p.m_body * p.l_com) ** 2
    return step.t, 2 * step.alpha * delta0 / (m11 * TILT_STEP_PULSE**2)


def _imu_channels(gyro: float, acc: float, euler_deg: float) -> dict[str, float]:
    """The scenario's noise by group, as the IMU's channels (its Euler angles are in degrees)."""
    return dict(zip(CHANNELS, [euler_deg] * 3 + [gyro] * 3 + [acc] * 3, strict=True))


def _imu_bias(gyro: list[float], acc: list[float]) -> dict[str, float]:
    return dict(zip(CHANNELS[3:], [*gyro, *acc], strict=True))
