"""One emulated motor speaking the MIT mini-cheetah frame (CubeMars AK, Damiao DM, RobStride).

Pure logic, no bus I/O, like the ODrive emulation: `on_frame` takes a frame addressed to the
motor and returns its reply, `update` advances it with the plant's wheel. The layout and the
special frames come from `can_dbc.mit`; the ranges are the scenario's (each vendor differs).

Behaviour, and why it is so:

- Starts at rest (motor mode off, no torque), as the motors power up; the enter frame starts
  motor mode, exit stops it, zero makes the present position the zero of the reported one.
- Every frame to its ID is answered at once with the 6-byte reply (position, velocity,
  torque), in either mode: the motors send nothing cyclic, a controller learns the state
  from the replies to its own commands.
- Torque = kp (p_des - p) + kd (v_des - v) + t_ff, computed in the drive, from the drive's
  own encoder, once per tick of its loop (`loop_period`, its own free-running clock) and held
  between ticks; limited to +-t_max and to current_limit x torque_constant; zero at rest. The
  plant reads the torque after each update, so only the last tick before it matters and only
  that one is computed.
- The encoder is absolute on the motor (multi-turn inside the drive) and quantised to
  `counts_per_rev`; the reply's 16-bit position wraps over [-p_max, p_max), as the field
  cannot hold more: a controller unwraps it. Velocity is the wheel rate (no estimator lag).
- Watchdog (the mini-cheetah firmware's CAN timeout): without a command for
  `watchdog_timeout` in motor mode, the command is zeroed (kp = kd = t_ff = 0); the motor
  stays in motor mode, and the next command takes over again.
- No current loop lag, no thermal or voltage model, no error bits on the wire (the AK reply
  carries none): `active_errors` is what the rig latched (a fault's disarm), cleared by enter.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

import can

from can_dbc.codec import Frame
from can_dbc.mit import COMMAND_LENGTH, MitCommand, MitRanges, pack_reply, special, unpack_command
from rig.devices.base import Drive

REST, MOTOR_MODE = 0, 1  # the drive's state, as `Drive.state` reports it
MIT_DRIVE_NODES = {"L": "MIT_L", "R": "MIT_R"}  # the rig's wheel drives: side -> event source
MIT_FRAMES = ("command", "reply")  # the frames of a motor, by the names `MitDrive.frames` gives them
MIT_ERRORS = {"WATCHDOG_TIMER_EXPIRED": 0x1, "DC_BUS_UNDER_VOLTAGE": 0x2}  # the rig's latched bits
FORCED_WATCHDOG = 1e-9  # [s] the timeout that makes the watchdog expire at its next check


class MitDrive(Drive):
    """One MIT-mode motor on the CAN bus (to the master and the faults, a `Drive`)."""

    def __init__(
        self,
        node: str,
        *,
        motor_id: int,
        master_id: int,
        ranges: MitRanges | None = None,
        torque_constant: float = 0.5,
        current_limit: float = 40.0,
        loop_period: float = 1e-4,
        watchdog_timeout: float | None = 0.1,
        bus_voltage: float = 24.0,
        counts_per_rev: int = 16384,
        phase: float = 0.0,
    ) -> None:
        """`motor_id` is the ID its commands come on, `master_id` the ID it replies on;
        `phase` places its loop's ticks (t = phase + k loop_period)."""
        if motor_id == master_id:
            raise ValueError(f"{node}: motor_id and master_id are both 0x{motor_id:03X}")
        self.node = node
        self.motor_id = motor_id
        self.master_id = master_id
        self.ranges = ranges or MitRanges()
        self.torque_constant = torque_constant
        self.current_limit = current_limit
        self.loop_period = loop_period
        self.watchdog_timeout = watchdog_timeout
        self.bus_voltage = bus_voltage
        self.counts_per_rev = counts_per_rev
        self.phase = phase
        self.events: list[tuple[float, str, dict[str, Any]]] = []
        self.counters: Counter[str] = Counter()
        self.state = REST
        self.active_errors = 0
        self.command = MitCommand()
        self._zero = 0.0  # [rad] the motor angle the reported position counts from
        self._phi = self._phi_dot = 0.0
        self._phi_t = 0.0
        self._last_command = 0.0
        self._tau = 0.0
        self._tick = -1  # the last loop tick computed

    # -- what the plant and the faults read -----------------------------------------------

    @property
    def armed(self) -> bool:
        return self.state == MOTOR_MODE

    @property
    def torque_limit(self) -> float:
        return min(self.ranges.t_max, self.current_limit * self.torque_constant)

    @property
    def torque(self) -> float:
        return self._tau

    @property
    def rx_ids(self) -> frozenset[int]:
        return frozenset({self.motor_id})

    @property
    def command_ids(self) -> frozenset[int]:
        return frozenset({self.motor_id})

    @property
    def frames(self) -> dict[str, int]:
        """ "command" (the controller's frames, the special ones too) and "reply"."""
        return {"command": self.motor_id, "reply": self.master_id}

    def frame_id(self, command: str) -> int:
        ids = self.frames
        if command not in ids:
            raise KeyError(f"{self.node}: MIT mode has frames {sorted(ids)}, not {command!r}")
        return ids[command]

    def axis_error(self, name: str) -> int:
        if name not in MIT_ERRORS:
            raise KeyError(f"{self.node}: the MIT drive latches {sorted(MIT_ERRORS)}, not {name!r}")
        return MIT_ERRORS[name]

    # -- bus side -----------------------------------------------------------------------

    def on_frame(self, msg: can.Message, t: float) -> list[can.Message]:
        """Handle a frame to its ID at t: a special frame or a command; answer with the reply."""
        if msg.is_extended_id or msg.is_remote_frame or msg.arbitration_id != self.motor_id:
            return []
        if len(msg.data) != COMMAND_LENGTH:
            self.counters["malformed"] += 1
            return []
        self._advance(t)
        kind = special(msg.data)
        if kind == "enter":
            self._enter(t)
        elif kind == "exit":
            if self.armed:
                self.disarm(t, 0, "motor_mode_exit")
        elif kind == "zero":
            self._zero = self._angle(t)
            self.events.append((t, "zeroed", {}))
        else:
            self.command = unpack_command(msg.data, self.ranges)
            self._last_command = t
            self.counters["command"] += 1
        return [self._reply(t)]

    def update(self, t: float, phi: float, phi_dot: float) -> list[can.Message]:
        """Advance to t with the wheel's angle [rad] and rate [rad/s] relative to the body; the
        motor sends nothing of its own, so no frames."""
        self._phi, self._phi_dot, self._phi_t = phi, phi_dot, t
        self._advance(t)
        return []

    # -- the drive's loop -------------------------------------------------------------------

    def _advance(self, t: float) -> None:
        """The watchdog, then the torque law at the last loop tick up to t."""
        timeout = self.watchdog_timeout
        if self.armed and timeout and t - self._last_command > timeout and self.command != MitCommand():
            self.command = MitCommand()
            self.counters["watchdog"] += 1
            self.events.append((max(self._last_command + timeout, 0.0), "watchdog", {}))
        tick = math.floor((t - self.phase) / self.loop_period + 1e-9)
        if tick != self._tick:
            self._tick = tick
            self._tau = self._law(self.phase + tick * self.loop_period)

    def _law(self, tk: float) -> float:
        if not self.armed:
            return 0.0
        c = self.command
        p = self._position(tk)
        tau = c.kp * (c.p_des - p) + c.kd * (c.v_des - self._phi_dot) + c.t_ff
        limit = self.torque_limit
        return min(max(tau, -limit), limit)

    def _angle(self, t: float) -> float:
        """The encoder's multi-turn angle at t [rad], quantised to whole counts."""
        counts = math.floor((self._phi + self._phi_dot * (t - self._phi_t)) * self.counts_per_rev / math.tau)
        return counts * math.tau / self.counts_per_rev

    def _position(self, t: float) -> float:
        return self._angle(t) - self._zero

    def _reply(self, t: float) -> can.Message:
        p_max = self.ranges.p_max
        wrapped = (self._position(t) + p_max) % (2 * p_max) - p_max
        data = pack_reply(self.motor_id, wrapped, self._phi_dot, self._tau, self.ranges)
        return Frame.of(t, self.master_id, data)

    # -- states, and what a fault does --------------------------------------------------------

    def _enter(self, t: float) -> None:
        if self.armed:
            return
        self.state = MOTOR_MODE
        self.active_errors = 0
        self.command = MitCommand()  # as the firmware: motor mode starts from a zero command
        self._last_command = t
        self.counters["arms"] += 1
        self.events.append((t, "armed", {}))

    def disarm(self, t: float, error: int, event: str) -> None:
        """Leave motor mode (no torque), latching `error` until the next enter."""
        self.state = REST
        self._tau = 0.0
        self.active_errors |= error
        self.counters["disarms"] += 1
        self.events.append((t, event, {"active_errors": self.active_errors}))

    def force_watchdog(self) -> float | None:
        had, self.watchdog_timeout = self.watchdog_timeout, FORCED_WATCHDOG
        return had
