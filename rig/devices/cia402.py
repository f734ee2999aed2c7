"""One emulated CiA 402 servo drive on CANopen, in cyclic synchronous torque mode.

The protocol machinery is the `canopen` library's own: the drive is a `canopen.LocalNode`
built from `can_dbc/wiprig_cia402.eds`, so SDO (expedited and segmented, with the library's
abort codes), NMT and EMCY are canopen's. What canopen leaves to a device is written here: the
power state machine (rig.devices.cia402_states), PDO transmission on SYNC, the RPDO deadline
and SYNC watchdogs, and the objects that read the wheel (0x6041, 0x6061, 0x6064, 0x606C,
0x6077, 0x1001, 0x603F). Like the other drives it is pure logic, frames and times in, frames
out: its `canopen.Network` sends into a list (`_Wire`), and its periodic services (the
heartbeat) run on the drive's own simulated clock, not on a thread.

Behaviour, and why it is so:

- Power-up: boot-up message, then PRE-OPERATIONAL with the heartbeat producer running
  (0x1017); the power state goes NOT READY TO SWITCH ON -> SWITCH ON DISABLED by itself
  (transitions 0, 1). NMT start, stop, pre-operational and resets are obeyed; SDO is served
  in PRE-OPERATIONAL and OPERATIONAL, PDOs and EMCY in OPERATIONAL only (EMCY also in
  PRE-OPERATIONAL), as CiA 301 has it.
- PDOs: their configuration is read from the object dictionary when the node enters
  OPERATIONAL (so a master maps them in PRE-OPERATIONAL, as on a real drive). TPDOs of
  transmission type 1..240 go out every n-th SYNC; RPDOs of type 0..240 take effect at the
  next SYNC, 254/255 at once. Other transmission types (event-driven TPDOs) are not emulated.
  A mapping beyond 64 bits is refused with abort 0x06040042, an object that cannot be mapped
  with 0x06040041. An RPDO shorter than its mapping is not processed (EMCY 0x8210).
- Torque only in OPERATION ENABLED with modes of operation display 10 (cyclic synchronous
  torque, the only mode 0x6502 lists): target torque (per mille of the rated torque 0x6076,
  mN m) limited by max torque (0x6072) and the drive's current limit, applied when the RPDO
  takes effect (at SYNC), with no current-loop lag.
- Faults: while OPERATIONAL in a power state from SWITCHED ON up, no RPDO for its event timer
  (0x1400 sub 5, the deadline monitoring of CiA 301) is EMCY 0x8250 (RPDO timeout); no SYNC
  for `sync_loss_periods` communication cycles (0x1006) is EMCY 0x8700 (sync controller); NMT
  leaving OPERATIONAL while OPERATION ENABLED is a fault too (EMCY 0x8100), as a drive whose
  abort connection option is "fault". A fault is transition 13 to FAULT REACTION ACTIVE
  (torque off), then 14 to FAULT at the next SYNC or step; fault reset (controlword bit 7's
  rising edge) is transition 15 and sends the EMCY "error reset".
- Units: position actual in encoder increments (0x608F: increments per motor revolution),
  velocity actual in increments/s, torque actual in per mille of the rated torque.
"""

from __future__ import annotations

import functools
import math
import struct
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can
import canopen
from canopen.objectdictionary import ODVariable
from canopen.pdo.base import PdoMap
from canopen.sdo import SdoAbortedError

from can_dbc import CIA402_EDS
from can_dbc.codec import Frame
from rig.devices.base import Drive
from rig.devices.cia402_states import State, statusword, transition

EDS = CIA402_EDS
CIA402_DRIVE_NODES = {"L": "CiA402_L", "R": "CiA402_R"}  # the rig's wheel drives: side -> event source
CST = 10  # modes of operation: cyclic synchronous torque
EMCY_CODES = {  # the faults this drive raises, by the names the rig's faults use
    "WATCHDOG_TIMER_EXPIRED": 0x8250,  # RPDO timeout
    "SYNC_LOST": 0x8700,  # sync controller
    "NMT_STOPPED": 0x8100,  # communication, generic
    "DC_BUS_UNDER_VOLTAGE": 0x3220,  # undervoltage inside the device
}
EMCY_PDO_LENGTH = 0x8210  # a PDO not processed: shorter than its mapping
FORCED_WATCHDOG = 1e-9  # [s] the deadline that makes the RPDO watchdog expire at its next check
_NMT_OPERATIONAL, _NMT_STOPPED, _NMT_PRE_OPERATIONAL = 5, 4, 127
_ABORT_MAPPING_LENGTH = 0x06040042  # the number and length of the objects exceed the PDO length
_ABORT_NOT_MAPPABLE = 0x06040041
_ABORT_VALUE_RANGE = 0x06090030


@functools.cache
def cia402_services() -> tuple[str, ...]:
    """The names `Cia402Drive.frames` gives its frames, one PDO each for the EDS's PDO
    communication objects: known before any drive is built (a fault names them in a scenario)."""
    od = canopen.import_od(str(EDS))
    rpdos = [f"RPDO{i - 0x1400 + 1}" for i in range(0x1400, 0x1600) if i in od]
    tpdos = [f"TPDO{i - 0x1800 + 1}" for i in range(0x1800, 0x1A00) if i in od]
    return ("NMT", "SYNC", "EMCY", "SDO_RX", "SDO_TX", "HEARTBEAT", *rpdos, *tpdos)


@dataclass
class _Periodic:
    """A frame canopen asked to send periodically (the heartbeat), on the drive's clock."""

    can_id: int
    data: bytes
    period: float
    due: float
    stopped: bool = False

    def stop(self) -> None:
        self.stopped = True

    def update(self, data: bytes) -> None:
        self.data = bytes(data)


class _Wire(canopen.Network):
    """The drive's canopen network: what the node sends is collected for the rig to put on the
    bus, stamped with the drive's time (canopen's documented way to plug in another backend)."""

    def __init__(self, clock: Callable[[], float]) -> None:
        super().__init__(bus=None)
        self.clock = clock
        self.outbox: list[can.Message] = []
        self.periodic: list[_Periodic] = []

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        self.outbox.append(Frame.of(self.clock(), can_id, bytes(data)))

    def send_periodic(self, can_id: int, data: bytes, period: float, remote: bool = False) -> _Periodic:  # type: ignore[override]
        task = _Periodic(can_id, bytes(data), period, self.clock() + period)
        self.periodic.append(task)
        return task

    def take(self) -> list[can.Message]:
        out, self.outbox = self.outbox, []
        return out


class Cia402Drive(Drive):
    """One CiA 402 drive (a canopen LocalNode) on the CAN bus; to the master and faults, a `Drive`."""

    def __init__(
        self,
        node: str,
        *,
        node_id: int,
        rated_torque: float = 10.0,
        max_torque: int = 2000,
        counts_per_rev: int = 8192,
        torque_constant: float = 0.5,
        current_limit: float = 40.0,
        watchdog_timeout: float | None = 0.1,
        cycle_period: float = 0.005,
        sync_loss_periods: int = 3,
        heartbeat_period: float = 0.1,
        bus_voltage: float = 24.0,
        t0: float = 0.0,
    ) -> None:
        """`rated_torque` [N m] (0x6076), `max_torque` [per mille] (0x6072), `counts_per_rev`
        (0x608F), `watchdog_timeout` [s] the RPDO deadline (0x1400 sub 5), `cycle_period` [s]
        the SYNC period it expects (0x1006), `heartbeat_period` [s] (0x1017): the EDS's values
        for this drive, as a DCF would set them."""
        self.node = node
        self.node_id = node_id
        self.torque_constant = torque_constant
        self.current_limit = current_limit
        self.watchdog_timeout = watchdog_timeout
        self.sync_loss_periods = sync_loss_periods
        self.bus_voltage = bus_voltage
        self.events: list[tuple[float, str, dict[str, Any]]] = []
        self.counters: Counter[str] = Counter()
        od = canopen.import_od(str(EDS), node_id)
        od[0x6076].value = round(rated_torque * 1000)
        od[0x6072].value = max_torque
        od[0x608F][1].value = counts_per_rev
        od[0x1006].value = round(cycle_period * 1e6)
        od[0x1017].value = round(heartbeat_period * 1000)
        od[0x1400][5].value = round((watchdog_timeout or 0.0) * 1000)
        self._t = t0
        self.wire = _Wire(lambda: self._t)
        self.local = canopen.LocalNode(node_id, od)
        self.wire.add_node(self.local)
        self.local.add_read_callback(self._on_read)
        self.local.add_write_callback(self._on_write)
        self.wire.subscribe(0x000, self._on_nmt)
        self._sync_id = od[0x1005].default & 0x7FF
        self.wire.subscribe(self._sync_id, self._on_sync)
        self._rpdo_ids = frozenset(m.predefined_cob_id for m in self.local.rpdo.map.values())
        for m in self.local.rpdo.map.values():
            m.add_callback(self._on_rpdo)

        self._load_parameters()
        self._fault_t = -math.inf  # when the last fault reaction started
        self.state = State.NOT_READY_TO_SWITCH_ON
        self.active_errors = 0  # the error register, 0x1001
        self.error_code = 0  # 0x603F
        self.mode = 0  # modes of operation display, 0x6061
        self._controlword = 0
        self._target = 0  # [per mille] the target torque in effect
        self._pending: list[tuple[int, int, bytes]] = []  # synchronous RPDO data, applied at SYNC
        self._syncs = 0
        self._last_sync: float | None = None
        self._last_rpdo = t0
        self._phi = self._phi_dot = 0.0
        self._phi_t = t0
        self.local.nmt.send_command(0x81)  # reset node: the boot-up message
        self.local.nmt.send_command(0x80)  # then PRE-OPERATIONAL, which starts the heartbeat
        self._power_up(t0)

    # -- what the plant, the master and the faults read ----------------------------------------

    @property
    def armed(self) -> bool:
        return self.state == State.OPERATION_ENABLED

    @property
    def nmt_state(self) -> str:
        return self.local.nmt.state

    @property
    def rated_torque(self) -> float:
        """[N m], as 0x6076 holds it now."""
        return self._rated

    @property
    def torque_limit(self) -> float:
        return min(self._max / 1000.0 * self._rated, self.current_limit * self.torque_constant)

    @property
    def torque(self) -> float:
        if not (self.armed and self.mode == CST):
            return 0.0
        limit = self.torque_limit
        return min(max(self._target / 1000.0 * self._rated, -limit), limit)

    @property
    def rx_ids(self) -> frozenset[int]:
        """NMT, SYNC, its SDO server and its RPDOs (the first two shared with the other drive)."""
        return frozenset({0x000, self._sync_id, self.local.sdo.rx_cobid, *self._rpdo_ids})

    @property
    def command_ids(self) -> frozenset[int]:
        return self._rpdo_ids

    @property
    def frames(self) -> dict[str, int]:
        """By CANopen service (`cia402_services`): "NMT", "SYNC", "EMCY", "SDO_RX", "SDO_TX",
        "HEARTBEAT", "RPDO1", "TPDO1", ..., with the COB-IDs the drive starts with."""
        return {
            "NMT": 0x000,
            "SYNC": self._sync_id,
            "EMCY": self.local.emcy.cob_id,
            "SDO_RX": self.local.sdo.rx_cobid,
            "SDO_TX": self.local.sdo.tx_cobid,
            "HEARTBEAT": 0x700 + self.node_id,
            **{f"RPDO{n}": m.predefined_cob_id for n, m in self.local.rpdo.map.items()},
            **{f"TPDO{n}": m.predefined_cob_id for n, m in self.local.tpdo.map.items()},
        }

    def frame_id(self, command: str) -> int:
        ids = self.frames
        if command not in ids:
            raise KeyError(f"{self.node}: CANopen services are {sorted(ids)}, not {command!r}")
        return ids[command]

    def axis_error(self, name: str) -> int:
        """The EMCY error code of the fault `name`."""
        if name not in EMCY_CODES:
            raise KeyError(f"{self.node}: the drive raises {sorted(EMCY_CODES)}, not {name!r}")
        return EMCY_CODES[name]

    # -- bus side -------------------------------------------------------------------------------

    def on_frame(self, msg: can.Message, t: float) -> list[can.Message]:
        """Hand a frame to canopen (NMT, SYNC, SDO, RPDO) at t; return what the node answers."""
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            return []
        self._advance(t)
        nmt = self.local.nmt._state
        if msg.arbitration_id == self.local.sdo.rx_cobid and nmt == _NMT_STOPPED:
            return []  # no SDO in STOPPED
        if msg.arbitration_id in self._rpdo_ids and nmt != _NMT_OPERATIONAL:
            return []
        self.wire.notify(msg.arbitration_id, bytearray(msg.data), t)
        return self.wire.take()

    def update(self, t: float, phi: float, phi_dot: float) -> list[can.Message]:
        """Advance to t with the wheel's angle [rad] and rate [rad/s] relative to the body;
        return the heartbeats and the watchdogs' EMCY due since the last call."""
        self._phi, self._phi_dot, self._phi_t = phi, phi_dot, t
        frames = []
        for task in self.wire.periodic:
            while not task.stopped and task.due <= t + 1e-12:
                frames.append(Frame.of(task.due, task.can_id, task.data))
                task.due += task.period
        self.wire.periodic = [task for task in self.wire.periodic if not task.stopped]
        self._advance(t)
        frames += self.wire.take()
        frames.sort(key=lambda f: f.timestamp)
        return frames

    # -- time: the watchdogs, and the end of a fault reaction ------------------------------------

    def _advance(self, t: float) -> None:
        if t < self._t:
            return
        if self.state == State.FAULT_REACTION_ACTIVE and t > self._fault_t:  # the reaction (torque off) is done
            self._t = t
            self._enter(State.FAULT, (14,))
        watched = self.local.nmt._state == _NMT_OPERATIONAL and self.state in (
            State.SWITCHED_ON,
            State.OPERATION_ENABLED,
            State.QUICK_STOP_ACTIVE,
        )
        deadline = self.watchdog_timeout
        if watched and deadline and t - self._last_rpdo > deadline:
            self._t = max(self._last_rpdo + deadline, self._t)
            self.counters["watchdog"] += 1
            self._fault(EMCY_CODES["WATCHDOG_TIMER_EXPIRED"], "watchdog")  # the RPDO deadline: the summary counts it
        period = self._cycle_period
        if watched and period and self._last_sync is not None and t - self._last_sync > self.sync_loss_periods * period:
            self._t = max(self._last_sync + self.sync_loss_periods * period, self._t)
            self.counters["sync_lost"] += 1
            self._fault(EMCY_CODES["SYNC_LOST"], "sync_lost")
        self._t = t

    def _load_parameters(self) -> None:
        """The objects the drive reads every step, kept as plain values (written through `_on_write`)."""
        sdo = self.local.sdo
        self._rated = sdo[0x6076].raw / 1000.0  # [N m]
        self._max = sdo[0x6072].raw  # [per mille]
        self._cycle_period = sdo[0x1006].raw / 1e6  # [s]
        self.watchdog_timeout = sdo[0x1400][5].raw / 1000.0 or None  # [s]

    # -- canopen's callbacks ----------------------------------------------------------------------

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """After canopen's NmtSlave has taken the command (it subscribed first)."""
        if len(data) < 2 or data[1] not in (0, self.node_id):
            return
        nmt = self.local.nmt._state
        self.events.append((self._t, "nmt", {"state": self.local.nmt.state}))
        if nmt == 0:  # reset node (0x81: the application too) or communication (0x82): boot again
            for index in [i for i in self.local.data_store if data[0] == 0x81 or 0x1000 <= i < 0x2000]:
                del self.local.data_store[index]  # back to the EDS's (the DCF's) values
            self._load_parameters()
            self.local.nmt.send_command(0x81)
            self.local.nmt.send_command(0x80)
            if data[0] == 0x81:
                self._power_up(self._t)
        elif nmt == _NMT_OPERATIONAL:
            self._configure_pdos()
            self._last_rpdo, self._last_sync = self._t, None
        elif self.state == State.OPERATION_ENABLED:
            self._fault(EMCY_CODES["NMT_STOPPED"], "nmt_left_operational")

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self.local.nmt._state != _NMT_OPERATIONAL:
            return
        self._last_sync = self._t
        self._syncs += 1
        pending, self._pending = self._pending, []
        for index, subindex, value in pending:
            self._write(index, subindex, value)
        for m in self.local.tpdo.map.values():
            if m.enabled and 1 <= (m.trans_type or 0) <= 240 and self._syncs % m.trans_type == 0:
                for var in m:
                    var.set_data(self.local.get_data(var.index, var.subindex))
                m.transmit()

    def _on_rpdo(self, m: PdoMap) -> None:
        if len(m.data) * 8 < m.length:  # CiA 301: not processed, EMCY 0x8210 (and no deadline fed)
            self.counters["rpdo_length_error"] += 1
            self.local.emcy.send(EMCY_PDO_LENGTH, self.active_errors | 0x11)
            return
        self._last_rpdo = self._t
        self.counters["rpdo"] += 1
        values = [(var.index, var.subindex, bytes(var.get_data())) for var in m]
        if (m.trans_type or 0) <= 240:
            self._pending = values  # synchronous: at the next SYNC
        else:
            for value in values:
                self._write(*value)

    def _write(self, index: int, subindex: int, data: bytes) -> None:
        try:
            self.local.set_data(index, subindex, data)
        except SdoAbortedError as e:
            self.events.append((self._t, "rpdo_refused", {"index": index, "code": e.code}))

    def _on_read(self, index: int, subindex: int, od: ODVariable) -> int | None:
        """The objects that say what the drive does now (None: the stored value)."""
        if index == 0x6041:
            return statusword(self.state, self.bus_voltage > 0)
        if index == 0x6061:
            return self.mode
        if index == 0x1001:
            return self.active_errors
        if index == 0x603F:
            return self.error_code
        if index == 0x6064:
            turns = (self._phi + self._phi_dot * (self._t - self._phi_t)) / math.tau
            return math.floor(turns * self.local.sdo[0x608F][1].raw)
        if index == 0x606C:
            return round(self._phi_dot / math.tau * self.local.sdo[0x608F][1].raw)
        if index == 0x6077:
            return round(self.torque / self._rated * 1000)
        return None

    def _on_write(self, index: int, subindex: int, od: ODVariable, data: bytes) -> None:
        """Before canopen stores a write (SDO or RPDO): refuse it with an abort, or act on it."""
        if index == 0x6040:
            self._on_controlword(struct.unpack("<H", data)[0])
        elif index == 0x6060:
            mode = struct.unpack("<b", data)[0]
            if mode not in (0, CST):
                raise SdoAbortedError(_ABORT_VALUE_RANGE)
            self.mode = mode
        elif index == 0x6071:
            self._target = struct.unpack("<h", data)[0]
        elif index == 0x6072:
            self._max = struct.unpack("<H", data)[0]
        elif index == 0x6076:
            rated = struct.unpack("<I", data)[0]
            if not rated:
                raise SdoAbortedError(_ABORT_VALUE_RANGE)
            self._rated = rated / 1000.0
        elif index == 0x1006:
            self._cycle_period = struct.unpack("<I", data)[0] / 1e6
        elif index == 0x1400 and subindex == 5:
            ms = struct.unpack("<H", data)[0]
            self.watchdog_timeout = ms / 1000.0 or None
        elif 0x1600 <= index <= 0x17FF or 0x1A00 <= index <= 0x1BFF:
            self._check_mapping(index, subindex, data)

    def _check_mapping(self, index: int, subindex: int, data: bytes) -> None:
        if subindex == 0:
            count = data[0]
            if any(i not in self.local.object_dictionary[index] for i in range(1, count + 1)):
                raise SdoAbortedError(_ABORT_VALUE_RANGE)  # more entries than the object has
            bits = sum(self.local.sdo[index][i].raw & 0xFF for i in range(1, count + 1))
            if bits > 64:
                raise SdoAbortedError(_ABORT_MAPPING_LENGTH)
            return
        entry = struct.unpack("<I", data)[0]
        mapped, mapped_sub = entry >> 16, (entry >> 8) & 0xFF
        if not entry:
            return
        try:
            target = self.local._find_object(mapped, mapped_sub)
        except SdoAbortedError:
            raise SdoAbortedError(_ABORT_NOT_MAPPABLE) from None
        rx = 0x1600 <= index <= 0x17FF
        if not target.pdo_mappable or (rx and not target.writable) or (not rx and not target.readable):
            raise SdoAbortedError(_ABORT_NOT_MAPPABLE)

    # -- the power state machine ------------------------------------------------------------------

    def _power_up(self, t: float) -> None:
        self.state = State.NOT_READY_TO_SWITCH_ON
        self.events.append((t, "state", {"state": self.state.name, "transitions": [0]}))
        self._enter(State.SWITCH_ON_DISABLED, (1,))

    def _on_controlword(self, value: int) -> None:
        new, taken = transition(self.state, value, self._controlword)
        self._controlword = value
        if taken:
            if State.OPERATION_ENABLED in (new, self.state) and new != self.state:
                self.counters["arms" if new == State.OPERATION_ENABLED else "disarms"] += 1
            if new == State.SWITCH_ON_DISABLED and self.state == State.FAULT:
                self.active_errors = self.error_code = 0
                self.local.emcy.reset()
            self._enter(new, taken)

    def _enter(self, state: State, transitions: tuple[int, ...]) -> None:
        self.state = state
        self.events.append((self._t, "state", {"state": state.name, "transitions": list(transitions)}))

    def _fault(self, code: int, event: str) -> None:
        """Transition 13: the error register and code, an EMCY, torque off."""
        if self.state in (State.FAULT_REACTION_ACTIVE, State.FAULT):
            return
        if self.state == State.OPERATION_ENABLED:
            self.counters["disarms"] += 1
        self.error_code = code
        self._fault_t = self._t
        self.active_errors |= 0x01 | {0x2: 0x02, 0x3: 0x04, 0x4: 0x08, 0x8: 0x10}.get(code >> 12, 0)
        if self.local.nmt._state in (_NMT_OPERATIONAL, _NMT_PRE_OPERATIONAL):
            self.local.emcy.send(code, self.active_errors)
        self.events.append((self._t, event, {"emcy": code, "error_register": self.active_errors}))
        self._enter(State.FAULT_REACTION_ACTIVE, (13,))

    def _configure_pdos(self) -> None:
        """Read the PDO configuration from the object dictionary, as the node starts."""
        self.local.rpdo.read()
        self.local.tpdo.read()
        self._rpdo_ids = frozenset(m.cob_id for m in self.local.rpdo.map.values() if m.enabled)

    # -- what a fault does --------------------------------------------------------------------------

    def disarm(self, t: float, error: int, event: str) -> None:
        """`error`: an EMCY code (a fault, transition 13), or 0: disable voltage (9)."""
        self._t = max(self._t, t)
        if error:
            self._fault(error, event)
        elif self.state == State.OPERATION_ENABLED:
            self.counters["disarms"] += 1
            self._enter(State.SWITCH_ON_DISABLED, (9,))

    def force_watchdog(self) -> float | None:
        had, self.watchdog_timeout = self.watchdog_timeout, FORCED_WATCHDOG
        return had
