"""Telemetry over Zenoh: the rig publishes what it sees; anyone subscribes.

`rig.telemetry.config` says where the session listens and connects (loopback,
multicast scouting off, by default), `rig.telemetry.publisher` publishes the
run's samples, `rig.telemetry.watch` is the subscriber behind `wiprig telemetry`.
"""

from rig.errors import TelemetryError
from rig.telemetry.config import (
    DEFAULT_LISTEN,
    TelemetryConfig,
    config_endpoints,
    config_json,
    endpoint_is_loopback,
    key_chunk,
    resolve_endpoint,
    zenoh_config,
)
from rig.telemetry.publisher import NullTelemetry, Telemetry

__all__ = [
    "DEFAULT_LISTEN",
    "NullTelemetry",
    "Telemetry",
    "TelemetryConfig",
    "TelemetryError",
    "config_endpoints",
    "config_json",
    "endpoint_is_loopback",
    "key_chunk",
    "resolve_endpoint",
    "zenoh_config",
]
