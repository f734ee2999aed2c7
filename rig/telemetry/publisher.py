"""Live telemetry of a rig run over Zenoh: what the rig sees, published as it happens.

Key space (`<rig>` is the rig id, one key-expression chunk: no `/ * $ ? #`):

    wiprig/<rig>/plant               truth state (FMU outputs), decimated by simulated time to
                                     `plant_rate_hz` (100 Hz default)
    wiprig/<rig>/inputs              FMU inputs applied (wheel torques, disturbances), same decimation
    wiprig/<rig>/bus                 bus load, frames and errors per CAN ID: once a second and at the end
    wiprig/<rig>/timing              real-time factor, lateness of the real-time loop
    wiprig/<rig>/events              arming, watchdog, Estop, slip start/stop, fall, faults,
                                     run_start / run_end (with the scenario name)
    wiprig/<rig>/controller/<name>   controller internals, published by the controller node
                                     from its own process (role="node")
    wiprig/<rig>/scenario            queryable: the running scenario as TOML text
                                     (`?format=json`: the same as JSON)
    wiprig/<rig>/alive               liveliness token, present while the rig runs

Every sample is one JSON object (Zenoh encoding `application/json`) with
`t` (simulated time [s]), `seq` (0, 1, 2... per key, counting every sample the
publisher tried to send, so a gap is a sample lost on the way) and the key's
fields:

    plant, inputs       {"t", "seq", "values": {name: number | bool | null}}
    controller/<name>   {"t", "seq", "name", "values": {name: number | bool | null}}
    bus                 {"t", "seq", "final", "load", "frames", "errors", "ids": {"0x0A1": {"frames", "errors"}}, ...}
    timing              {"t", "seq", "rtf", "lateness_us", "lateness_max_us", "overruns", ...}
    events              {"t", "seq", "source", "name", "details": {...}}

Non-finite floats are sent as null (JSON has no NaN). The JSON Schemas are in
docs/telemetry-schema/, the full description in docs/telemetry.md.

Network defaults: peer mode, listening on tcp/127.0.0.1:7447 (the next free
port if taken, see `resolve_endpoint`; `Telemetry.endpoints` says which),
connecting nowhere, multicast scouting off, gossip scouting single hop (so a
viewer connected to the rig also reaches a controller node connected to it).
Nothing leaves the machine unless the user names another endpoint or a Zenoh
config file. Through a Zenoh router, rig and viewers are clients of it
(mode "client", listen []): since Zenoh 1.9 a router does not relay between
two peers of its own region.

Use (the co-simulation master):

    tel = Telemetry.open(TelemetryConfig(), rig_id, scenario_to_toml(scenario))  # NullTelemetry if disabled
    print("telemetry:", ", ".join(tel.endpoints))   # the port actually used
    tel.event(0.0, "rig", "run_start")               # scenario name added to run_start / run_end
    ... tel.plant(t, outputs); tel.inputs(t, inputs) every step (decimated here), tel.bus / tel.timing
    once a simulated second, tel.event(...) as things happen ...
    tel.close()                                      # a final run_end unless one was sent; idempotent

`config_json(cfg)` (or `python -m rig.telemetry.config`) dumps the resolved Zenoh
config as JSON (`rig.telemetry.config`).

Publishing never blocks or raises into the rig loop: publishers use
congestion control DROP (and a zero wait before dropping), the payload is
compact JSON of a small dict (orjson), and any exception from serialisation or Zenoh is
caught and counted in `Telemetry.errors`. `NullTelemetry` has the same methods
and does nothing, for runs without telemetry.
"""

from __future__ import annotations

import math
import threading
import tomllib
from collections import Counter
from collections.abc import Mapping
from typing import Any, Literal, Self

import orjson
import zenoh

from rig.errors import TelemetryError
from rig.telemetry.config import (
    KEY_PREFIX,
    TelemetryConfig,
    key_chunk,
    open_session,
)

JSON = zenoh.Encoding.APPLICATION_JSON
TOML = zenoh.Encoding("application/toml")


# -- payloads ---------------------------------------------------------------------------------


def _plain(o: Any) -> Any:
    """orjson's fallback for what it does not know: mappings and sets as their plain forms,
    anything else as its str (numpy scalars and arrays it writes itself)."""
    if isinstance(o, Mapping):
        return dict(o)
    if isinstance(o, (set, frozenset)):
        return list(o)
    return str(o)


_ORJSON_OPTIONS = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS


def dumps(msg: Mapping[str, Any]) -> bytes:
    """Compact JSON, NaN and infinities as null. orjson, not the json module: serialising the
    plant sample was three quarters of telemetry's cost per step, and orjson does it 15x faster."""
    return orjson.dumps(msg, default=_plain, option=_ORJSON_OPTIONS)


def can_id_name(can_id: Any) -> str:
    """0x0A1 for standard IDs, 0x18FF50E5 for extended ones; strings are kept."""
    if isinstance(can_id, int):
        return f"0x{can_id:03X}" if can_id <= 0x7FF else f"0x{can_id:08X}"
    return str(can_id)


# -- telemetry --------------------------------------------------------------------------------


class NullTelemetry:
    """Telemetry off: the same methods as Telemetry, doing nothing."""

    def __init__(self) -> None:
        self.endpoints: list[str] = []
        self.closed = False
        self.published: Counter[str] = Counter()
        self.errors: Counter[str] = Counter()
        self.last_error: str | None = None

    def plant(self, t: float, values: Mapping[str, Any]) -> bool:
        return False

    def inputs(self, t: float, values: Mapping[str, Any]) -> None:
        pass

    def bus(self, t: float, stats: Mapping[str, Any], final: bool = False) -> None:
        pass

    def timing(self, t: float, stats: Mapping[str, Any]) -> None:
        pass

    def event(self, t: float, source: str, name: str, **details: Any) -> None:
        pass

    def controller(self, t: float, name: str, values: Mapping[str, Any]) -> None:
        pass

    def stats(self) -> dict[str, Any]:
        return {"enabled": False}

    def close(self, t: float | None = None, **details: Any) -> None:
        self.closed = True

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Telemetry:
    """A rig's (role "rig") or a controller node's (role "node") Zenoh publishers.

    Open with `Telemetry.open`; every publishing method returns at once and never
    raises. `endpoints` are the listen endpoints actually used (print them),
    `published` / `errors` count samples per key, `last_error` is the last
    exception text caught.
    """

    def __init__(
        self,
        session: zenoh.Session,
        cfg: TelemetryConfig,
        rig_id: str,
        endpoints: list[str],
        scenario_toml: str | None,
        scenario_name: str | None,
        role: str,
    ) -> None:
        self.session = session
        self.cfg = cfg
        self.rig_id = rig_id
        self.endpoints = endpoints
        self.scenario_toml = scenario_toml
        self.scenario_name = scenario_name
        self.role = role
        self.prefix = f"{KEY_PREFIX}/{rig_id}"
        self.published: Counter[str] = Counter()
        self.errors: Counter[str] = Counter()
        self.last_error: str | None = None
        self.closed = False
        self._lock = threading.Lock()
        self._seq: dict[str, int] = {}
        self._period_rate = cfg.plant_rate_hz if cfg.plant_rate_hz and cfg.plant_rate_hz > 0 else 0.0
        self._slot = {"plant": None, "inputs": None}
        self._t_last = 0.0
        self._run_end_sent = False
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._token: zenoh.LivelinessToken | None = None
        self._queryable: zenoh.Queryable | None = None

    # -- opening ----------------------------------------------------------------------------------

    @classmethod
    def open(
        cls,
        cfg: TelemetryConfig,
        rig_id: str,
        scenario_toml: str | None = None,
        *,
        scenario_name: str | None = None,
        role: Literal["rig", "node"] = "rig",
    ) -> Telemetry | NullTelemetry:
        """Open the session and declare everything up front (a NullTelemetry when cfg.enabled is False).

        role "rig": publishers for plant, inputs, bus, timing, events, the
        liveliness token and the scenario queryable. role "node" (a controller
        node in its own process): events and controller/<name> publishers only.
        The scenario name (for run_start / run_end) is read from the TOML's
        `name` unless given.
        """
        if not cfg.enabled:
            return NullTelemetry()
        key_chunk(rig_id, "rig id")
        if role not in ("rig", "node"):
            raise TelemetryError(f"role must be 'rig' or 'node', not {role!r}")
        if scenario_name is None and scenario_toml:
            try:
                scenario_name = tomllib.loads(scenario_toml).get("name")
            except tomllib.TOMLDecodeError:
                scenario_name = None
        session, endpoints = open_session(cfg)
        tel = cls(session, cfg, rig_id, endpoints, scenario_toml, scenario_name, role)
        try:
            tel._declare()
        except Exception:
            session.close()
            raise
        return tel

    def _declare(self) -> None:
        drop = zenoh.CongestionControl.DROP
        p = zenoh.Priority
        wanted: dict[str, tuple[zenoh.Priority, bool]] = {"events": (p.INTERACTIVE_HIGH, False)}
        if self.role == "rig":
            wanted.update(
                plant=(p.DATA, False), inputs=(p.DATA, False), bus=(p.DATA_LOW, False), timing=(p.DATA_LOW, False)
            )
        for key, (priority, express) in wanted.items():
            self._pubs[key] = self.session.declare_publisher(
                f"{self.prefix}/{key}", encoding=JSON, congestion_control=drop, priority=priority, express=express
            )
        if self.role == "rig":
            self._token = self.session.liveliness().declare_token(f"{self.prefix}/alive")
            self._queryable = self.session.declare_queryable(f"{self.prefix}/scenario", self._answer, complete=True)

    def _answer(self, query: zenoh.Query) -> None:
        try:
            text = self.scenario_toml or ""
            if query.parameters.get("format") == "json":
                query.reply(query.key_expr, dumps(tomllib.loads(text) if text else {}), encoding=JSON)
            else:
                query.reply(query.key_expr, text, encoding=TOML)
        except Exception as e:  # noqa: BLE001 - a Zenoh thread: never raise there
            self._count_error("scenario", e)

    # -- publishing -------------------------------------------------------------------------------

    def _count_error(self, key: str, e: BaseException) -> None:
        self.errors[key] += 1
        self.last_error = f"{key}: {type(e).__name__}: {e}"

    def _send(self, key: str, t: float, fields: dict[str, Any]) -> None:
        """Number, serialise and put one sample; never raises."""
        try:
            with self._lock:
                if self.closed:
                    return
                seq = self._seq.get(key, 0)
                self._seq[key] = seq + 1
                self._t_last = max(self._t_last, t)
                pub = self._pubs.get(key) or self._publisher(key)
                pub.put(dumps({"t": t, "seq": seq, **fields}))
                self.published[key] += 1
        except Exception as e:  # noqa: BLE001 - telemetry must never stop the rig
            self._count_error(key, e)

    def _publisher(self, key: str) -> zenoh.Publisher:
        """A publisher declared on first use (controller/<name>)."""
        key_chunk(key.removeprefix("controller/"), "controller name")
        pub = self.session.declare_publisher(
            f"{self.prefix}/{key}",
            encoding=JSON,
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.DATA,
        )
        self._pubs[key] = pub
        return pub

    def _due(self, key: str, t: float) -> bool:
        """Decimation on simulated time: one sample per 1/plant_rate_hz slot (any time jump back restarts)."""
        if not self._period_rate:
            return True
        slot = math.floor(t * self._period_rate + 1e-6)
        if slot == self._slot[key]:
            return False
        self._slot[key] = slot
        return True

    def plant(self, t: float, values: Mapping[str, Any]) -> bool:
        """The truth state at simulated time t; call it every step, it publishes at plant_rate_hz.
        Whether it published: the inputs of the same step are due then too (same decimation)."""
        if not self._due("plant", t):
            return False
        self._send("plant", t, {"values": values if type(values) is dict else dict(values)})
        return True

    def inputs(self, t: float, values: Mapping[str, Any]) -> None:
        """The FMU inputs applied at t (torques, disturbances); decimated like plant."""
        if self._due("inputs", t):
            self._send("inputs", t, {"values": values if type(values) is dict else dict(values)})

    def bus(self, t: float, stats: Mapping[str, Any], final: bool = False) -> None:
        """Bus statistics (load 0..1, frames, errors, ids: {can_id: {frames, errors}}); final=True at the end."""
        fields = {k: v for k, v in stats.items() if k not in ("t", "seq")}
        ids = fields.get("ids")
        if isinstance(ids, Mapping):
            fields["ids"] = {can_id_name(k): v for k, v in ids.items()}
        fields["final"] = bool(final)
        self._send("bus", t, fields)

    def timing(self, t: float, stats: Mapping[str, Any]) -> None:
        """Real-time factor and lateness (rtf, lateness_us, lateness_max_us, overruns, ...)."""
        self._send("timing", t, {k: v for k, v in stats.items() if k not in ("t", "seq")})

    def event(self, t: float, source: str, name: str, **details: Any) -> None:
        """One event; run_start / run_end carry the scenario name."""
        if name in ("run_start", "run_end"):
            details.setdefault("scenario", self.scenario_name)
        if name == "run_end":
            self._run_end_sent = True
        self._send("events", t, {"source": str(source), "name": str(name), "details": details})

    def controller(self, t: float, name: str, values: Mapping[str, Any]) -> None:
        """Controller internals under controller/<name> (the controller node's own process)."""
        self._send(f"controller/{name}", t, {"name": name, "values": values if type(values) is dict else dict(values)})

    def matching(self, key: str) -> bool:
        """Whether a subscriber somewhere matches `key` (plant, events, controller/<name>...)."""
        try:
            pub = self._pubs.get(key)
            return bool(pub is not None and pub.matching_status.matching)
        except Exception:  # noqa: BLE001
            return False

    # -- closing ----------------------------------------------------------------------------------

    def stats(self) -> dict[str, Any]:
        """Counters for a run summary."""
        return {
            "enabled": True,
            "endpoints": list(self.endpoints),
            "published": dict(self.published),
            "errors": dict(self.errors),
            "last_error": self.last_error,
        }

    def close(self, t: float | None = None, **details: Any) -> None:
        """Send the final run_end event (role rig, unless one was sent), then undeclare and close. Idempotent."""
        if self.closed:
            return
        if self.role == "rig" and not self._run_end_sent:
            self.event(self._t_last if t is None else t, "rig", "run_end", **details)
        with self._lock:
            self.closed = True
        for undeclarable in (self._queryable, self._token, *self._pubs.values()):
            try:
                if undeclarable is not None:
                    undeclarable.undeclare()
            except Exception as e:  # noqa: BLE001
                self._count_error("close", e)
        try:
            self.session.close()
        except Exception as e:  # noqa: BLE001
            self._count_error("close", e)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
