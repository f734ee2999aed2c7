"""One emulated ODrive axis speaking CANSimple (firmware 0.6), for the rig's wheel drives.

Pure logic, no bus I/O: `on_frame` takes a received frame and its time and
returns the drive's immediate answers (RTR polls); `update` advances the drive
to a time with the plant's wheel angle and returns the cyclic frames that fell
due on the drive's own free-running timers. IDs, layouts and enum values come
from the DBC, where a drive's messages are named `Axis<node_id>_<command>`.

Behaviour, and why it is so:

- Starts IDLE in POSITION_CONTROL / PASSTHROUGH (ODrive's defaults), so a
  controller must set TORQUE_CONTROL and arm the drive as it would a real one.
  Torque is applied only in CLOSED_LOOP_CONTROL with TORQUE_CONTROL and
  PASSTHROUGH; other modes are not emulated and give zero torque.
- The last Input_Torque is kept across a disarm, as on ODrive (arming does not
  reset input_torque): arm with a zero command first.
- Get_* frames (and Heartbeat) are answered at once when polled by an RTR
  frame, or by a data frame with DLC 0 (accepted by ODrive since 0.5.5).
- Watchdog: every command frame addressed to the axis feeds it (the 0.5
  firmware feeds on every CANSimple command; ODrive's 0.6 examples say
  Set_Axis_State and Set_Input_* each feed it). Polls do not feed it, so
  polling cannot keep a drive alive here. It is checked while armed; expiry sets
  WATCHDOG_TIMER_EXPIRED and drops to IDLE.
- An error (watchdog, Estop, rejected input) is latched in active_errors and
  disarm_reason; arming is refused until Clear_Errors. Heartbeat Axis_Error is
  active_errors | disarm_reason.
- Input_Torque = NaN is rejected and disarms with MISSING_INPUT (ODrive 0.6.7+
  treats a NaN input as a missing input); +-inf and huge values are clamped to
  the torque limit like any other (a comparison clamp handles them). Both are
  counted.
- Torque limit = current limit x torque constant. The current loop is a
  first-order lag (time constant `current_time_constant`); Get_Torques and
  Get_Iq report the target and the lagged estimate (Iq = torque / Kt).
- Event-driven: the drive works only when something falls due (a frame timer, a
  command, a poll, a watchdog expiry, a change of its current limit). In between,
  `update` notes the time and the wheel, nothing more, and the current is the lag's
  exact solution from the last event, i(t) = i_cmd + (i_e - i_cmd) exp(-(t - t_e) / tau),
  evaluated when the torque is read; the target i_cmd is constant between events.
- Bus current = mechanical power / bus voltage (a lossless inverter).
- Encoder on the motor, so it measures the wheel relative to the body.
  Position is quantised to whole counts (floor, as a counter). Velocity is the
  difference of two quantised positions `velocity_window` apart (the earlier
  one back-extrapolated with the wheel rate), so its resolution is
  1 count / window: a simple stand-in for ODrive's PLL estimator.
- Velocity_Limit is stored but not enforced (torque-mode velocity limiting is
  not emulated).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import can

from can_dbc.codec import Codec, Frame, RigDatabase, rig_database
from rig.devices.base import Drive

Values = dict[str, float]

DRIVE_NODES = {"L": "ODrive_L", "R": "ODrive_R"}  # the rig's wheel drives: side -> DBC node
FORCED_WATCHDOG = 1e-9  # [s] the watchdog timeout that makes a drive trip at its next check


def axis_prefix(db: RigDatabase, node: str) -> str:
    """The `Axis<node id>` that names the frames of the DBC node `node` (e.g. ODrive_L: Axis8)."""
    prefixes = {m.name.split("_", 1)[0] for m in db.messages if node in m.senders}
    if len(prefixes) != 1:
        raise ValueError(f"node {node!r} must send frames named with one Axis<id>_ prefix, found {sorted(prefixes)}")
    return prefixes.pop()


@dataclass
class _Timer:
    """A cyclic frame on the drive's free-running clock: due at t0 + phase + k * period."""

    command: str
    period: float
    k: int = 0


class ODriveAxis(Drive):
    """One ODrive axis on the CAN bus, as seen by the controller under test (to the master and
    the faults, a `Drive`: they use nothing else of it)."""

    def __init__(
        self,
        node: str,
        *,
        db: RigDatabase | None = None,
        torque_constant: float = 1.0,
        current_limit: float = 20.0,
        current_time_constant: float = 1e-3,
        watchdog_timeout: float | None = 0.1,
        bus_voltage: float = 24.0,
        counts_per_rev: int = 8192,
        velocity_window: float = 5e-3,
        direction: int = 1,
        periods: Mapping[str, float | None] | None = None,
        phase: float = 0.0,
        clock_drift_ppm: float = 0.0,
        t0: float = 0.0,
    ) -> None:
        """`node` is the DBC node (e.g. "ODrive_L"). `direction` (+1 or -1) maps the motor's
        positive direction onto the plant's "drives the wheel forward" (a mirrored motor is -1).
        `periods` overrides the DBC cycle time of cyclic frames by command name (None or 0 turns a
        frame off, as ODrive's rate 0); `phase` and `clock_drift_ppm` place the drive's timers."""
        if direction not in (1, -1):
            raise ValueError("direction must be +1 or -1")
        self.db = db or rig_database()
        self.node = node
        self.torque_constant = torque_constant  # [N.m/A] fixed for a run (the lag's target is kept per event)
        self._current_limit = current_limit
        self.velocity_limit = math.inf
        self.current_time_constant = current_time_constant
        self.watchdog_timeout = watchdog_timeout
        self.bus_voltage = bus_voltage
        self.counts_per_rev = counts_per_rev
        self.velocity_window = velocity_window
        self.direction = direction
        self.events: list[tuple[float, str, dict[str, Any]]] = []
        self.counters: Counter[str] = Counter()

        prefix = axis_prefix(self.db, node)
        own = {m.name.split("_", 1)[1]: m for m in self.db.messages if m.name.split("_", 1)[0] == prefix}
        self._codecs: dict[str, Codec] = {cmd: self.db.codec(m.name) for cmd, m in own.items()}
        tx = {cmd for cmd, m in own.items() if node in m.senders}
        self._tx_ids = {self._codecs[cmd].frame_id: cmd for cmd in tx}
        self._rx_ids = {self._codecs[cmd].frame_id: cmd for cmd in own.keys() - tx}
        self._builders: dict[str, Callable[[float], Values]] = {
            "Heartbeat": self._heartbeat,
            "Get_Error": self._get_error,
            "Get_Encoder_Estimates": self._get_encoder_estimates,
            "Get_Iq": self._get_iq,
            "Get_Bus_Voltage_Current": self._get_bus_voltage_current,
            "Get_Torques": self._get_torques,
        }
        self._handlers: dict[str, Callable[[Values, float], None]] = {
            "Estop": self._on_estop,
            "Set_Axis_State": self._on_set_axis_state,
            "Set_Controller_Mode": self._on_set_controller_mode,
            "Set_Input_Torque": self._on_set_input_torque,
            "Set_Limits": self._on_set_limits,
            "Clear_Errors": self._on_clear_errors,
        }
        missing = (tx - self._builders.keys()) | (set(self._rx_ids.values()) - self._handlers.keys())
        if missing:
            raise NotImplementedError(f"{node}: the DBC has frames this emulator does not implement: {sorted(missing)}")

        heartbeat = f"{prefix}_Heartbeat"
        mode = f"{prefix}_Set_Controller_Mode"
        self._IDLE = self.db.choice(heartbeat, "Axis_State", "IDLE")
        self._CLOSED_LOOP = self.db.choice(heartbeat, "Axis_State", "CLOSED_LOOP_CONTROL")
        self._SUCCESS = self.db.choice(heartbeat, "Procedure_Result", "SUCCESS")
        self._heartbeat_message = heartbeat
        self._WATCHDOG = self.axis_error("WATCHDOG_TIMER_EXPIRED")
        self._ESTOP = self.axis_error("ESTOP_REQUESTED")
        self._MISSING_INPUT = self.axis_error("MISSING_INPUT")
        self._TORQUE_CONTROL = self.db.choice(mode, "Control_Mode", "TORQUE_CONTROL")
        self._PASSTHROUGH = self.db.choice(mode, "Input_Mode", "PASSTHROUGH")

        self.state = self._IDLE
        self.control_mode = self.db.choice(mode, "Control_Mode", "POSITION_CONTROL")
        self.input_mode = self._PASSTHROUGH
        self.active_errors = 0
        self.disarm_reason = 0
        self.input_torque = 0.0
        self._iq = 0.0  # the current [A] at _lag_t: the lag's state at its last event
        self._lag_t = t0
        self._iq_target = 0.0  # what the current tends to between events [A]: _torque_setpoint() / Kt
        self._t = t0  # the drive's time: the latest it was advanced or updated to
        self._last_feed = t0
        self._phi = self._phi_dot = 0.0
        self._phi_t = t0

        overrides = dict(periods or {})
        unknown = overrides.keys() - tx
        if unknown:
            raise ValueError(f"{node} sends no frames named {sorted(unknown)}")
        self._timers = []
        for cmd in sorted(tx, key=lambda c: self._codecs[c].frame_id):
            period = overrides[cmd] if cmd in overrides else self.db.cycle_time(self._codecs[cmd].name)
            if period:
                self._timers.append(_Timer(cmd, period))
        self._timer_origin = t0 + phase
        self._clock = 1.0 + clock_drift_ppm * 1e-6
        self._next_due = -math.inf  # the earliest timer time: computed at the first update

    # -- what the plant and the tests read ------------------------------------------------

    @property
    def armed(self) -> bool:
        return self.state == self._CLOSED_LOOP

    @property
    def torque_limit(self) -> float:
        return self.current_limit * self.torque_constant

    @property
    def current_limit(self) -> float:
        """[A]; a change (Set_Limits, or a fault) is an event of the current loop: the lag runs
        to the drive's time with the old limit and tends to the new one from there."""
        return self._current_limit

    @current_limit.setter
    def current_limit(self, value: float) -> None:
        self._lag(self._t)
        self._current_limit = value
        self._retarget()

    @property
    def torque(self) -> float:
        """Torque on the plant's wheel now (at the drive's time) [N.m], positive driving it forward."""
        return self.direction * self._current(self._t) * self.torque_constant

    # -- bus side -----------------------------------------------------------------------

    @property
    def rx_ids(self) -> frozenset[int]:
        """Its commands, and its own frames (answered when polled)."""
        return frozenset(self._rx_ids.keys() | self._tx_ids.keys())

    @property
    def command_ids(self) -> frozenset[int]:
        return frozenset({self.frame_id("Set_Input_Torque")})

    @property
    def frames(self) -> dict[str, int]:
        """Its CANSimple commands (the DBC's Axis<id>_<command> without the prefix) and their IDs."""
        return {cmd: codec.frame_id for cmd, codec in self._codecs.items()}

    def frame_id(self, command: str) -> int:
        return self._codecs[command].frame_id

    def on_frame(self, msg: can.Message, t: float) -> list[can.Message]:
        """Handle a received frame at time t; return the answers to send at once."""
        if msg.is_extended_id:
            return []
        polled = self._tx_ids.get(msg.arbitration_id)
        if polled is not None and (msg.is_remote_frame or not msg.data):  # RTR, or DLC 0 as ODrive accepts too
            self._advance(t)
            self.counters["rtr_answered"] += 1
            return [self._frame(polled, t)]
        if msg.is_remote_frame:
            return []
        command = self._rx_ids.get(msg.arbitration_id)
        if command is None:
            return []
        codec = self._codecs[command]
        if len(msg.data) < codec.length:
            self.counters["malformed"] += 1
            return []
        self._advance(t)
        self._last_feed = t
        self.counters[command] += 1
        self._handlers[command](codec.decode(msg.data), t)
        self._retarget()
        return []

    def update(self, t: float, phi: float, phi_dot: float) -> list[can.Message]:
        """Advance to time t with the wheel angle phi [rad] and rate phi_dot [rad/s] relative
        to the body; return the cyclic frames due since the last call, stamped with their
        own timer times (their encoder values back-extrapolated to those times)."""
        self._phi, self._phi_dot, self._phi_t = phi, phi_dot, t
        if t < self._next_due and self._watchdog_trip(t) is None:  # most plant steps: nothing falls due
            self._t = max(self._t, t)
            return []
        due = []
        for timer in self._timers:
            while (tk := self._timer_time(timer)) <= t:
                due.append((tk, timer.command))
                timer.k += 1
        self._next_due = min((self._timer_time(timer) for timer in self._timers), default=math.inf)
        due.sort(key=lambda d: d[0])
        frames = []
        for tk, command in due:
            self._advance(tk)
            frames.append(self._frame(command, tk))
        self._advance(t)
        return frames

    def _timer_time(self, timer: _Timer) -> float:
        return self._timer_origin + timer.k * timer.period * self._clock

    def _frame(self, command: str, t: float) -> can.Message:
        codec = self._codecs[command]
        return Frame.of(t, codec.frame_id, codec.encode(self._builders[command](t)))

    # -- time -----------------------------------------------------------------------------

    def _advance(self, t: float) -> None:
        """An event at t: run the watchdog and the current loop up to t (never backwards)."""
        t_trip = self._watchdog_trip(t)
        if t_trip is not None:
            self._lag(t_trip)
            self.disarm(t_trip, self._WATCHDOG, "watchdog")
            self.counters["watchdog"] += 1
        self._lag(t)
        self._t = max(self._t, t)

    def _watchdog_trip(self, t: float) -> float | None:
        """When its watchdog expired, if it has by t (armed, with a timeout, unfed for longer);
        at the earliest at its last check (a timeout cut short by a fault trips there)."""
        timeout = self.watchdog_timeout
        if not timeout or not self.armed or t - self._last_feed <= timeout:
            return None
        return max(self._last_feed + timeout, self._t)

    def _current(self, t: float) -> float:
        """The current at t >= the last event [A]: the first-order lag solved exactly from it."""
        dt = t - self._lag_t
        error = self._iq_target - self._iq
        if dt <= 0 or not error:  # an idle or settled drive (no current, none asked) is most of some runs
            return self._iq
        return self._iq + error * -math.expm1(-dt / self.current_time_constant)

    def _lag(self, t: float) -> None:
        """Move the lag's state to t (an event), where its target may change."""
        if t > self._lag_t:
            self._iq = self._current(t)
            self._lag_t = t

    def _retarget(self) -> None:
        """After whatever may change the torque setpoint (a command, a disarm, the current limit)."""
        self._iq_target = self._torque_setpoint() / self.torque_constant

    def _torque_setpoint(self) -> float:
        if not (self.armed and self.control_mode == self._TORQUE_CONTROL and self.input_mode == self._PASSTHROUGH):
            return 0.0
        limit = self.torque_limit
        return min(max(self.input_torque, -limit), limit)

    # -- errors: the drive's own, and those a fault raises ------------------------------------

    def axis_error(self, name: str) -> int:
        return self.db.choice(self._heartbeat_message, "Axis_Error", name)

    def force_watchdog(self) -> float | None:
        had, self.watchdog_timeout = self.watchdog_timeout, FORCED_WATCHDOG
        return had

    def disarm(self, t: float, error: int, event: str) -> None:
        """Drop to IDLE, latching `error`, as ODrive does on an error or a requested IDLE; public
        because a fault raises errors the emulation has no cause for (a DC bus under-voltage)."""
        self.state = self._IDLE
        self._iq = self._iq_target = 0.0  # PWM off: no current, no torque
        self._lag_t = max(self._lag_t, t)
        self.active_errors |= error
        self.disarm_reason = self.active_errors
        self.counters["disarms"] += 1
        self.events.append((t, event, {"active_errors": self.active_errors}))

    # -- commands ---------------------------------------------------------------------------

    def _on_estop(self, values: Values, t: float) -> None:
        self.disarm(t, self._ESTOP, "estop")

    def _on_set_axis_state(self, values: Values, t: float) -> None:
        requested = int(values["Axis_Requested_State"])
        if requested == self._CLOSED_LOOP and not self.armed:
            if self.active_errors or self.disarm_reason:
                self.events.append((t, "arm_refused", {"active_errors": self.active_errors | self.disarm_reason}))
            else:
                self.state = self._CLOSED_LOOP
                self.counters["arms"] += 1
                self.events.append((t, "armed", {}))
        elif requested == self._IDLE and self.armed:
            self.disarm(t, 0, "disarmed")
        elif requested not in (self._IDLE, self._CLOSED_LOOP):
            self.events.append((t, "state_not_emulated", {"requested": requested}))

    def _on_set_controller_mode(self, values: Values, t: float) -> None:
        self.control_mode = int(values["Control_Mode"])
        self.input_mode = int(values["Input_Mode"])
        self.events.append((t, "mode", {"control_mode": self.control_mode, "input_mode": self.input_mode}))

    def _on_set_input_torque(self, values: Values, t: float) -> None:
        torque = values["Input_Torque"]
        if math.isnan(torque):
            self.counters["torque_rejected"] += 1
            if self.armed:
                self.disarm(t, self._MISSING_INPUT, "torque_rejected")
            return
        if abs(torque) > self.torque_limit:
            self.counters["torque_clamped"] += 1
        self.input_torque = torque

    def _on_set_limits(self, values: Values, t: float) -> None:
        current, velocity = values["Current_Limit"], values["Velocity_Limit"]
        if not (math.isfinite(current) and current >= 0 and velocity >= 0):
            self.events.append((t, "limits_rejected", dict(values)))
            return
        self.current_limit, self.velocity_limit = current, velocity
        self.events.append((t, "limits", dict(values)))

    def _on_clear_errors(self, values: Values, t: float) -> None:
        self.active_errors = self.disarm_reason = 0
        self.events.append((t, "errors_cleared", {}))

    # -- feedback frames ----------------------------------------------------------------------

    def _heartbeat(self, t: float) -> Values:
        return {
            "Axis_Error": self.active_errors | self.disarm_reason,
            "Axis_State": self.state,
            "Procedure_Result": self._SUCCESS,
            "Trajectory_Done_Flag": 1,
        }

    def _get_error(self, t: float) -> Values:
        return {"Active_Errors": self.active_errors, "Disarm_Reason": self.disarm_reason}

    def _get_encoder_estimates(self, t: float) -> Values:
        cpr, window = self.counts_per_rev, self.velocity_window
        turns = self.direction * (self._phi + self._phi_dot * (t - self._phi_t)) / math.tau
        rate = self.direction * self._phi_dot / math.tau
        count = math.floor(turns * cpr)
        earlier = math.floor((turns - rate * window) * cpr)
        return {"Pos_Estimate": count / cpr, "Vel_Estimate": (count - earlier) / (cpr * window)}

    def _get_iq(self, t: float) -> Values:
        return {"Iq_Setpoint": self._torque_setpoint() / self.torque_constant, "Iq_Measured": self._iq}

    def _get_bus_voltage_current(self, t: float) -> Values:
        power = self._iq * self.torque_constant * self.direction * self._phi_dot  # motor torque x motor speed
        return {"Bus_Voltage": self.bus_voltage, "Bus_Current": power / self.bus_voltage}

    def _get_torques(self, t: float) -> Values:
        return {"Torque_Target": self._torque_setpoint(), "Torque_Estimate": self._iq * self.torque_constant}
