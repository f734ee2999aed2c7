"""Where the rig's Zenoh session listens and connects, and the Zenoh config that follows.

Network defaults: peer mode, listening on tcp/127.0.0.1:7447 (the next free
port if taken, see `resolve_endpoint`), connecting nowhere, multicast scouting
off, gossip scouting single hop. Nothing leaves the machine unless the user
names another endpoint or a Zenoh config file. `config_json(cfg)` (or
`python -m rig.telemetry.config`) dumps the resolved Zenoh config as JSON.
"""

from __future__ import annotations

import json
import re
import socket
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import zenoh

from rig.errors import TelemetryError

KEY_PREFIX = "wiprig"
DEFAULT_LISTEN = ("tcp/127.0.0.1:7447",)
DEFAULT_MODE = "peer"
PORT_SEARCH = 64  # how many ports above the requested one resolve_endpoint tries
_FORBIDDEN_IN_CHUNK = set("/*$?# ")
_LOOPBACK_NAMES = {"localhost", "localhost.localdomain", "ip6-localhost", "ip6-loopback"}
_TCP_PROTOCOLS = {"tcp", "tls", "ws"}
_UDP_PROTOCOLS = {"udp", "quic"}
# Zenoh's default wait before a DROP publisher drops on a full queue is 1 ms: a whole rig step.
_WAIT_BEFORE_DROP_KEY = "transport/link/tx/queue/congestion_control/drop/wait_before_drop"
_ZENOH_DEFAULT_WAIT_BEFORE_DROP = 1000
_EVENT_QUEUE_KEY = "transport/link/tx/queue/size/interactive_high"  # the events' priority
EVENT_QUEUE_BATCHES = 16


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
        if not Path(cfg.config_file).is_file():
            raise TelemetryError(f"Zenoh config file {cfg.config_file} not found")
        try:
            config = zenoh.Config.from_file(str(cfg.config_file))
        except zenoh.ZError as e:
            raise TelemetryError(f"Zenoh config file {cfg.config_file}: {zenoh_message(e)}") from None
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


def zenoh_message(error: BaseException | None) -> str:
    """Zenoh's error text without the Rust source locations it appends (`at /.../lib.rs:1507.`)
    and its JSON5 wrapping: what a user needs is what was wrong, in one line."""
    text = re.sub(r"\s+at \S+\.rs:\d+\.?", "", str(error))
    text = re.sub(r'^Json5Err\(Message \{ msg: "(.*?)", location: .*$', r"\1", text)
    return " ".join(text.split())


def open_session(cfg: TelemetryConfig, attempts: int = 3) -> tuple[zenoh.Session, list[str]]:
    """Probe the listen ports, open Zenoh; on a port lost to a race, probe again from the next one."""
    listen = list(cfg.listen)
    last: Exception | None = None
    for _ in range(attempts):
        resolved = [resolve_endpoint(e) for e in listen]
        try:
            config = zenoh_config(replace(cfg, listen=resolved))
        except (zenoh.ZError, ValueError, OSError) as e:
            raise TelemetryError(f"Zenoh config refused: {zenoh_message(e)}") from e
        try:
            return zenoh.open(config), resolved
        except zenoh.ZError as e:
            last = e
            if "listen" not in str(e).lower() and "address" not in str(e).lower():
                break
            listen = [_bump(e) for e in resolved]
    raise TelemetryError(f"could not open Zenoh ({', '.join(listen) or 'no listen'}): {zenoh_message(last)}") from last


def _bump(endpoint: str) -> str:
    proto, host, port, suffix = _split_endpoint(endpoint)
    if port is None or port == 0 or not is_loopback(host):
        return endpoint
    shown = f"[{host}]" if ":" in host else host
    return f"{proto}/{shown}:{port + 1}{suffix}"


if __name__ == "__main__":  # python -m rig.telemetry.config: the resolved default Zenoh config
    print(json.dumps(config_json(TelemetryConfig()), indent=2, sort_keys=True))
