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

`config_json(cfg)` (or `python -m rig.telemetry`) dumps the resolved Zenoh
config as JSON.

Publishing never blocks or raises into the rig loop: publishers use
congestion control DROP (and a zero wait before dropping), the payload is
compact JSON of a small dict (orjson), and any exception from serialisation or Zenoh is
caught and counted in `Telemetry.errors`. `NullTelemetry` has the same methods
and does nothing, for runs without telemetry.
"""

from __future__ import annotations

import json
import math
import socket
import threading
import tomllib
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal, Self

import orjson
import zenoh

KEY_PREFIX = "wiprig"
DEFAULT_LISTEN = ("tcp/127.0.0.1:7447",)
DEFAULT_MODE = "peer"
PORT_SEARCH = 64  # how many ports above the requested one resolve_endpoint tries
FIXED_KEYS = ("plant", "inputs", "bus", "timing", "events")
JSON = zenoh.Encoding.APPLICATION_JSON
TOML = zenoh.Encoding("application/toml")
_FORBIDDEN_IN_CHUNK = set("/*$?# ")
_LOOPBACK_NAMES = {"localhost", "localhost.localdomain", "ip6-localhost", "ip6-loopback"}
_TCP_PROTOCOLS = {"tcp", "tls", "ws"}
_UDP_PROTOCOLS = {"udp", "quic"}
# Zenoh's default wait before a DROP publisher drops on a full queue is 1 ms: a whole rig step.
_WAIT_BEFORE_DROP_KEY = "transport/link/tx/queue/congestion_control/drop/wait_before_drop"
_ZENOH_DEFAULT_WAIT_BEFORE_DROP = 1000
_EVENT_QUEUE_KEY = "transport/link/tx/queue/size/interactive_high"  # the events' priority
EVENT_QUEUE_BATCHES = 16


class TelemetryError(RuntimeError):
    """Telemetry could not be opened (bad rig id, no free port, Zenoh refused the config)."""


@dataclass
class TelemetryConfig:
    """Where and how the rig publishes.

    listen         endpoints to listen on; a loopback TCP/UDP port that is taken is replaced by
                   the next free one (`Telemetry.endpoints` tells which were used)
    connect        endpoints to connect to (a router, another peer); none by default
    config_file    a Zenoh JSON5 config file: Zenoh's own rules then apply (TLS, ACL, ...);
                   its mode / listen / connect are kept unless the fields here are set to
                   something other than their defaults
    mode           "peer" (default), "router" or "client"
    plant_rate_hz  rate of the plant and inputs samples in simulated time (<= 0: every call)
    enabled        False: `Telemetry.open` returns a NullTelemetry
    gossip         gossip scouting, single hop (peers that meet through one peer connect to
                   each other's loopback endpoints); False: off, e.g. when all go through a router
    """

    listen: list[str] = field(default_factory=lambda: list(DEFAULT_LISTEN))
    connect: list[str] = field(default_factory=list)
    config_file: str | Path | None = None
    mode: str = DEFAULT_MODE
    plant_rate_hz: float = 100.0
    enabled: bool = True
    gossip: bool = True


# -- endpoints --------------------------------------------------------------------------------


def _split_endpoint(endpoint: str) -> tuple[str, str, int | None, str]:
    """`proto/host:port?meta#conf` -> (proto, host, port or None, suffix `?meta#conf`)."""
    proto, sep, rest = endpoint.partition("/")
    if not sep:
        raise ValueError(f"not a Zenoh endpoint (proto/address): {endpoint!r}")
    cut = min((i for i in (rest.find("?"), rest.find("#")) if i >= 0), default=len(rest))
    address, suffix = rest[:cut], rest[cut:]
    host, colon, port = address.rpartition(":")
    if not colon or not port.isdigit():
        return proto, address, None, suffix
    return proto, host.strip("[]"), int(port), suffix


def is_loopback(host: str) -> bool:
    """127.0.0.0/8, ::1 or a loopback host name."""
    h = host.strip("[]").lower()
    if h in _LOOPBACK_NAMES:
        return True
    try:
        import ipaddress

        return ipaddress.ip_address(h.split("%")[0]).is_loopback
    except ValueError:
        return False


def endpoint_is_loopback(endpoint: str) -> bool:
    """Whether an endpoint only reaches this machine (unix sockets and shared memory count)."""
    proto, host, _port, _ = _split_endpoint(endpoint)
    if proto in {"unixsock-stream", "unixpipe", "vsock"}:
        return proto != "vsock"
    return is_loopback(host)


def _port_free(host: str, port: int, kind: int) -> bool:
    h = host.strip("[]")
    if h.lower() in _LOOPBACK_NAMES:
        h = "127.0.0.1"
    family = socket.AF_INET6 if ":" in h else socket.AF_INET
    with socket.socket(family, kind) as s:
        # like Zenoh's own listener: a port whose old connections linger in TIME_WAIT is free
        # (a socket listening or bound there without SO_REUSEADDR still makes it taken)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((h, port))
        except OSError:
            return False
    return True


def resolve_endpoint(endpoint: str, search: int = PORT_SEARCH) -> str:
    """The endpoint itself if its loopback port is free, else the same with the next free port.

    Probes by binding a socket on the endpoint's own loopback address (TCP for
    tcp/tls/ws, UDP for udp/quic), from the requested port upwards, `search`
    ports at most. Non-loopback hosts, port 0 and other protocols are returned
    unchanged: nothing is ever bound outside loopback.
    """
    proto, host, port, suffix = _split_endpoint(endpoint)
    if port is None or port == 0 or not is_loopback(host):
        return endpoint
    if proto in _TCP_PROTOCOLS:
        kind = socket.SOCK_STREAM
    elif proto in _UDP_PROTOCOLS:
        kind = socket.SOCK_DGRAM
    else:
        return endpoint
    shown = f"[{host}]" if ":" in host else host
    for p in range(port, min(port + search, 65536)):
        if _port_free(host, p, kind):
            return f"{proto}/{shown}:{p}{suffix}"
    raise TelemetryError(f"no free port for {endpoint} in {port}..{port + search - 1}")


# -- Zenoh config -----------------------------------------------------------------------------


def _get(config: zenoh.Config, key: str) -> Any:
    return json.loads(config.get_json(key))


def zenoh_config(cfg: TelemetryConfig) -> zenoh.Config:
    """The resolved Zenoh config of `cfg` (ports are taken as given: see `resolve_endpoint`).

    Without a config file: `cfg.mode`, listen on `cfg.listen`, connect to
    `cfg.connect`, multicast scouting off, gossip scouting single hop (peers
    that meet through one of them connect to each other's advertised, by
    default loopback, endpoints; `cfg.gossip` False turns it off), and a zero
    wait before a DROP publisher drops. With a config file, what the file sets
    for scouting and the drop wait stands (multicast is still turned off when
    the file does not set it, gossip when cfg.gossip is False); the file's
    mode / listen / connect stand unless cfg's differ from the defaults.
    """
    if cfg.config_file is not None:
        config = zenoh.Config.from_file(str(cfg.config_file))
    else:
        config = zenoh.Config()
    defaults = zenoh.Config()
    from_file = cfg.config_file is not None

    def file_sets(key: str) -> bool:
        return from_file and _get(config, key) != _get(defaults, key)

    if not file_sets("mode") or cfg.mode != DEFAULT_MODE:
        config.insert_json5("mode", json.dumps(cfg.mode))
    if not file_sets("listen/endpoints") or list(cfg.listen) != list(DEFAULT_LISTEN):
        config.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    if not file_sets("connect/endpoints") or cfg.connect:
        config.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    if _get(config, "scouting/multicast/enabled") is None:
        config.insert_json5("scouting/multicast/enabled", "false")
        config.insert_json5("scouting/multicast/listen", "false")
    if _get(config, "scouting/gossip/enabled") is None or not cfg.gossip:
        gossip = {"enabled": cfg.gossip, "multihop": False, "autoconnect": {"router": [], "peer": ["router", "peer"]}}
        config.insert_json5("scouting/gossip", json.dumps(gossip))
    if _get(config, _WAIT_BEFORE_DROP_KEY) == _ZENOH_DEFAULT_WAIT_BEFORE_DROP:
        config.insert_json5(_WAIT_BEFORE_DROP_KEY, "0")
    if _get(config, _EVENT_QUEUE_KEY) == _get(defaults, _EVENT_QUEUE_KEY):
        # Events come in bursts (a run's start arms two drives: a dozen at t = 0; faults starting
        # together, several each): Zenoh's 2 batches per priority would drop most of a burst. They
        # are batched, not express: an express sample takes a batch of its own, so a burst of more
        # than 16 (27 faults at once: 60) lost some even with 16 batches.
        config.insert_json5(_EVENT_QUEUE_KEY, str(EVENT_QUEUE_BATCHES))
    return config


def config_json(cfg_or_config: TelemetryConfig | zenoh.Config) -> dict[str, Any]:
    """The whole resolved Zenoh config as a JSON dict (what `zenoh_config` gives Zenoh)."""
    config = zenoh_config(cfg_or_config) if isinstance(cfg_or_config, TelemetryConfig) else cfg_or_config
    return json.loads(str(config))


def config_endpoints(config: Mapping[str, Any]) -> list[str]:
    """Every listen and connect endpoint of a resolved config dict, whatever the mode."""
    out: list[str] = []
    for section in ("listen", "connect"):
        eps = config.get(section, {}).get("endpoints", [])
        if isinstance(eps, dict):
            for v in eps.values():
                out.extend(v or [])
        else:
            out.extend(eps or [])
    return out


def key_chunk(text: str, what: str) -> str:
    """`text` if it is usable as one key-expression chunk, else a TelemetryError."""
    if not text or set(text) & _FORBIDDEN_IN_CHUNK:
        raise TelemetryError(f"{what} {text!r} cannot be a key chunk (empty, or has one of / * $ ? # space)")
    return text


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

    def __init__(self, session: zenoh.Session, cfg: TelemetryConfig, rig_id: str, endpoints: list[str],
                 scenario_toml: str | None, scenario_name: str | None, role: str) -> None:  # fmt: skip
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
    def open(cls, cfg: TelemetryConfig, rig_id: str, scenario_toml: str | None = None, *,
             scenario_name: str | None = None, role: Literal["rig", "node"] = "rig") -> Telemetry | NullTelemetry:  # fmt: skip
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
        session, endpoints = _open_session(cfg)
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
            wanted.update(plant=(p.DATA, False), inputs=(p.DATA, False), bus=(p.DATA_LOW, False),
                          timing=(p.DATA_LOW, False))  # fmt: skip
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
        pub = self.session.declare_publisher(f"{self.prefix}/{key}", encoding=JSON,
                                             congestion_control=zenoh.CongestionControl.DROP,
                                             priority=zenoh.Priority.DATA)  # fmt: skip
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
        return {"enabled": True, "endpoints": list(self.endpoints), "published": dict(self.published),
                "errors": dict(self.errors), "last_error": self.last_error}  # fmt: skip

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


def _open_session(cfg: TelemetryConfig, attempts: int = 3) -> tuple[zenoh.Session, list[str]]:
    """Probe the listen ports, open Zenoh; on a port lost to a race, probe again from the next one."""
    listen = list(cfg.listen)
    last: Exception | None = None
    for _ in range(attempts):
        resolved = [resolve_endpoint(e) for e in listen]
        try:
            config = zenoh_config(replace(cfg, listen=resolved))
        except (zenoh.ZError, ValueError, OSError) as e:
            raise TelemetryError(f"Zenoh config refused: {e}") from e
        try:
            return zenoh.open(config), resolved
        except zenoh.ZError as e:
            last = e
            if "listen" not in str(e).lower() and "address" not in str(e).lower():
                break
            listen = [_bump(e) for e in resolved]
    raise TelemetryError(f"could not open Zenoh ({', '.join(listen) or 'no listen'}): {last}") from last


def _bump(endpoint: str) -> str:
    proto, host, port, suffix = _split_endpoint(endpoint)
    if port is None or port == 0 or not is_loopback(host):
        return endpoint
    shown = f"[{host}]" if ":" in host else host
    return f"{proto}/{shown}:{port + 1}{suffix}"


if __name__ == "__main__":  # python -m rig.telemetry: the resolved default Zenoh config
    print(json.dumps(config_json(TelemetryConfig()), indent=2, sort_keys=True))
