"""Protected frames: a 4-bit alive counter and a CRC-8 in the payload, and the receiver rules
(AUTOSAR E2E) that keep a controller from acting on repeated, lost, stale or corrupted data.

Neither device the rig emulates protects its frames. The protected profile copies two real
devices that do, in `can_dbc/protected/` (outside `can_dbc/*.dbc`, so the default database is
unchanged):

- Bosch MM7.10 IMU, 0x174/0x178/0x17C: MSG_CNT (4 bits, shared by the three frames of a
  sample) and CRC = CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xorout 0xFF) over bytes 0-6;
- comma.ai body, 0x250 TORQUE_CMD: COUNTER (4 bits) and CHECKSUM = CRC-8 poly 0xD5, init
  0xFF, no xorout, over bytes 4 down to 0 (the body firmware feeds the last byte first).

The E2E parameters are DBC message attributes (E2ECounterSignal, E2ECrcSignal, E2ECrcPoly,
E2ECrcInit, E2ECrcXorOut, E2ECrcByteOrder, E2EMaxDeltaCounter, E2ETimeoutMs), so the code
restates none of them: `E2EProfile.from_message` reads them.

The CRC is MSB first, unreflected (the only form both devices use): crc = init, then for each
covered byte crc ^= byte and eight shifts with the polynomial, then crc ^ xorout.
"""

from __future__ import annotations

import functools
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Literal

import cantools
import numpy as np
from cantools.database.can import Message

from can_dbc import DBC_DIR
from can_dbc.codec import Codec, Frame, RigDatabase


@functools.cache
def _table(poly: int) -> tuple[int, ...]:
    """crc8 of each single byte from init 0: one lookup per byte instead of eight shifts."""
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


def crc8(data: bytes | bytearray, poly: int, init: int = 0x00, xorout: int = 0x00) -> int:
    """CRC-8, MSB first, not reflected, over `data` in the order given."""
    table = _table(poly)
    crc = init
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ xorout


@dataclass(frozen=True)
class CrcSpec:
    """A device's CRC-8: `reverse` feeds the covered bytes last to first (the comma body)."""

    poly: int
    init: int
    xorout: int
    reverse: bool = False

    def __call__(self, data: bytes | bytearray) -> int:
        return crc8(bytes(reversed(data)) if self.reverse else data, self.poly, self.init, self.xorout)


SAE_J1850 = CrcSpec(poly=0x1D, init=0xFF, xorout=0xFF)
COMMA_BODY = CrcSpec(poly=0xD5, init=0xFF, xorout=0x00, reverse=True)


def protected_dir() -> Path:
    return DBC_DIR / "protected"


@functools.cache
def protected_database() -> RigDatabase:
    """The rig's DBCs plus the protected profile's, in one database (their IDs do not clash)."""
    files = [*sorted(DBC_DIR.glob("*.dbc")), *sorted(protected_dir().glob("*.dbc"))]
    return RigDatabase(cantools.database.load_file(f, strict=True) for f in files)


@dataclass(frozen=True)
class E2EProfile:
    """How one message is protected: which signals carry the counter and the CRC, which CRC,
    and the receiver's limits (MaxDeltaCounter, timeout [s], 0 = none)."""

    codec: Codec
    counter_signal: str
    crc_signal: str
    crc: CrcSpec
    crc_byte: int
    counter_modulo: int
    max_delta_counter: int
    timeout: float

    @classmethod
    def from_message(cls, message: Message, codec: Codec) -> E2EProfile:
        """Read the E2E attributes of a DBC message; a missing or ill-placed one is an error naming it."""
        attributes = message.dbc.attributes if message.dbc else {}

        def attribute(name: str) -> int | str:
            if name not in attributes:
                raise ValueError(f"{message.name}: no DBC attribute {name}, so the message is not protected")
            a = attributes[name]
            choices = a.definition.choices
            return choices[a.value] if choices else a.value

        counter = message.get_signal_by_name(str(attribute("E2ECounterSignal")))
        crc = message.get_signal_by_name(str(attribute("E2ECrcSignal")))
        aligned = crc.start % 8 == (0 if crc.byte_order == "little_endian" else 7)
        if crc.length != 8 or not aligned:
            raise ValueError(f"{message.name}.{crc.name}: the CRC must be one whole byte")
        order = attribute("E2ECrcByteOrder")
        spec = CrcSpec(
            int(attribute("E2ECrcPoly")),
            int(attribute("E2ECrcInit")),
            int(attribute("E2ECrcXorOut")),
            reverse=order == "reverse",
        )
        return cls(
            codec=codec,
            counter_signal=counter.name,
            crc_signal=crc.name,
            crc=spec,
            crc_byte=crc.start // 8,
            counter_modulo=1 << counter.length,
            max_delta_counter=int(attribute("E2EMaxDeltaCounter")),
            timeout=int(attribute("E2ETimeoutMs")) / 1000.0,
        )

    def crc_of(self, payload: bytes | bytearray) -> int:
        """The CRC over every payload byte but the CRC byte."""
        return self.crc(bytes(payload[: self.crc_byte]) + bytes(payload[self.crc_byte + 1 :]))


def profiles(db: RigDatabase | None = None) -> dict[str, E2EProfile]:
    """The profile of every protected message in `db` (default: `protected_database()`), by name."""
    db = db or protected_database()
    return {
        m.name: E2EProfile.from_message(m, db.codec(m.name))
        for m in db.messages
        if m.dbc and "E2ECrcSignal" in m.dbc.attributes
    }


def protect(profile: E2EProfile, values: Mapping[str, float], counter: int) -> bytes:
    """The payload of `values` (every signal but the counter and the CRC) with `counter` and its CRC."""
    payload = bytearray(
        profile.codec.encode(
            {**values, profile.counter_signal: counter % profile.counter_modulo, profile.crc_signal: 0}
        )
    )
    payload[profile.crc_byte] = profile.crc_of(payload)
    return bytes(payload)


# -- sender-side disturbances ---------------------------------------------------------------------


@dataclass
class Disturbance:
    """A manipulation of the counter or the CRC for `count` frames (None: until cleared), after
    the disturbance modes of test tools such as CANoe's:

    - value: send `value`;
    - freeze: send what the previous frame carried (a counter that repeats, a stale CRC);
    - random: send a random value other than the correct one (so each frame is wrong);
    - offset: send the correct value plus `value` (modulo its range).

    A counter disturbance is applied before the CRC is computed, so the frame carries a valid
    CRC over a wrong counter and only the sequence check can catch it; a CRC disturbance
    replaces the computed CRC.
    """

    field: Literal["counter", "crc"]
    mode: Literal["value", "freeze", "random", "offset"]
    value: int = 0
    count: int | None = 1

    def __post_init__(self) -> None:
        if self.field not in ("counter", "crc") or self.mode not in ("value", "freeze", "random", "offset"):
            raise ValueError(f"unknown disturbance {self.field} {self.mode}")
        if self.count is not None and self.count < 1:
            raise ValueError(f"count must be at least 1 (or None), got {self.count}")


class ProtectedSender:
    """The sending side of one protected message: counts, protects, and disturbs on request."""

    def __init__(self, profile: E2EProfile, seed: int = 0, counter: int = 0) -> None:
        self.profile = profile
        self.counter = counter % profile.counter_modulo  # the counter of the next frame
        self.rng = np.random.default_rng(seed)
        self._disturbances: dict[str, Disturbance] = {}
        self._left: dict[str, int | None] = {}
        self._last = {"counter": self.counter, "crc": 0}

    def disturb(self, disturbance: Disturbance) -> None:
        """Start a disturbance (it replaces one already running on the same field)."""
        self._disturbances[disturbance.field] = disturbance
        self._left[disturbance.field] = disturbance.count

    def clear(self) -> None:
        self._disturbances.clear()

    def payload(self, values: Mapping[str, float]) -> bytes:
        """The next frame's payload; the true counter advances whatever is sent."""
        counter = self._apply("counter", self.counter, self.profile.counter_modulo)
        self.counter = (self.counter + 1) % self.profile.counter_modulo
        data = bytearray(protect(self.profile, values, counter))
        data[self.profile.crc_byte] = self._apply("crc", data[self.profile.crc_byte], 256)
        self._last = {"counter": counter, "crc": data[self.profile.crc_byte]}
        return bytes(data)

    def frame(self, values: Mapping[str, float], t: float) -> Frame:
        codec = self.profile.codec
        return Frame(
            timestamp=t,
            arbitration_id=codec.frame_id,
            is_extended_id=False,
            dlc=codec.length,
            data=self.payload(values),
        )

    def _apply(self, field: str, correct: int, modulo: int) -> int:
        d = self._disturbances.get(field)
        if d is None:
            return correct
        if d.mode == "value":
            sent = d.value % modulo
        elif d.mode == "freeze":
            sent = self._last[field]
        elif d.mode == "offset":
            sent = (correct + d.value) % modulo
        else:
            sent = (correct + int(self.rng.integers(1, modulo))) % modulo
        left = self._left[field]
        if left is not None:
            self._left[field] = left - 1
            if left == 1:
                del self._disturbances[field]
        return sent


# -- the receiver ---------------------------------------------------------------------------------


class E2EStatus(StrEnum):
    """The check result of one frame (AUTOSAR E2E profile status names in brackets)."""

    INITIAL = "INITIAL"  # nothing received yet, or the first valid frame: it sets the reference counter
    OK = "OK"  # in sequence: accepted (OK)
    OK_SOME_LOST = "OK_SOME_LOST"  # a gap up to MaxDeltaCounter: accepted, the loss counted (OKSOMELOST)
    REPEATED = "REPEATED"  # the same counter again: discarded (REPEATED)
    WRONG_SEQUENCE = "WRONG_SEQUENCE"  # a larger jump: discarded, resynchronising (WRONGSEQUENCE)
    SYNC = "SYNC"  # in sequence again, but still inside the resynchronisation: discarded (SYNC)
    ERROR = "ERROR"  # CRC or length wrong: discarded, nothing learnt from it (WRONGCRC / ERROR)
    NO_NEW_DATA = "NO_NEW_DATA"  # no accepted frame within the timeout: stale (NONEWDATA)


@dataclass(frozen=True)
class E2EResult:
    status: E2EStatus
    accepted: bool
    values: dict[str, int | float] | None  # the decoded signals of an accepted frame
    lost: int  # frames lost before this one (OK_SOME_LOST)


class E2EReceiver:
    """The receiving side of one protected message, following the AUTOSAR E2E rules.

    A frame with a wrong length or CRC is discarded (ERROR) and does not touch the reference
    counter. With a valid CRC, delta = (counter - reference) mod 16:
    0 -> REPEATED, discarded; 1 -> OK; 2..MaxDeltaCounter -> OK_SOME_LOST, accepted, delta - 1
    frames counted as lost; more -> WRONG_SEQUENCE, discarded, and the receiver resynchronises:
    it takes the new counter as reference and discards frames until it has seen `sync_frames`
    in-sequence frames, accepting the next. The first valid frame after start is handled like a
    jump (INITIAL): with sync_frames = 0 the second in-sequence frame is the first accepted, which
    is what the comma body's firmware does (it accepts a command only if its counter is the
    previous one + 1). `stale(t)`: no frame accepted for longer than the timeout (the body
    then commands zero torque).
    """

    def __init__(
        self,
        profile: E2EProfile,
        *,
        max_delta_counter: int | None = None,
        timeout: float | None = None,
        sync_frames: int = 0,
        t0: float = 0.0,
    ) -> None:
        self.profile = profile
        self.max_delta_counter = profile.max_delta_counter if max_delta_counter is None else max_delta_counter
        if not 1 <= self.max_delta_counter < profile.counter_modulo - 1:
            raise ValueError(
                f"max_delta_counter must be in 1..{profile.counter_modulo - 2}, got {self.max_delta_counter}"
            )
        self.timeout = profile.timeout if timeout is None else timeout
        self.sync_frames = sync_frames
        self.state = E2EStatus.INITIAL
        self.counters: Counter[str] = Counter()
        self.lost = 0
        self.last_accepted = t0
        self._reference: int | None = None
        self._sync_left = sync_frames
        self._syncing = True

    def check(self, data: bytes | bytearray, t: float) -> E2EResult:
        """Check one received payload at time t."""
        result = self._check(bytes(data))
        self.state = result.status
        self.counters[result.status] += 1
        if result.accepted:
            self.last_accepted = t
        return result

    def stale(self, t: float) -> bool:
        return self.timeout > 0 and t - self.last_accepted > self.timeout

    def poll(self, t: float) -> E2EStatus:
        """The state at time t: NO_NEW_DATA once stale (counted once per stale period)."""
        if self.stale(t) and self.state is not E2EStatus.NO_NEW_DATA:
            self.state = E2EStatus.NO_NEW_DATA
            self.counters[E2EStatus.NO_NEW_DATA] += 1
        return self.state

    def _check(self, data: bytes) -> E2EResult:
        p = self.profile
        if len(data) != p.codec.length or p.crc_of(data) != data[p.crc_byte]:
            return E2EResult(E2EStatus.ERROR, False, None, 0)
        values = p.codec.decode(data)
        counter = int(values[p.counter_signal])
        if self._reference is None:
            self._reference = counter
            return E2EResult(E2EStatus.INITIAL, False, None, 0)
        delta = (counter - self._reference) % p.counter_modulo
        if delta == 0:
            return E2EResult(E2EStatus.REPEATED, False, None, 0)
        self._reference = counter
        if delta > self.max_delta_counter:
            self._syncing, self._sync_left = True, self.sync_frames
            return E2EResult(E2EStatus.WRONG_SEQUENCE, False, None, 0)
        lost = delta - 1
        self.lost += lost
        if self._syncing:
            if self._sync_left > 0:
                self._sync_left -= 1
                return E2EResult(E2EStatus.SYNC, False, None, lost)
            self._syncing = False
        return E2EResult(E2EStatus.OK if lost == 0 else E2EStatus.OK_SOME_LOST, True, values, lost)
