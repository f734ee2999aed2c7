"""The node's internals over Zenoh, from its own process: `wiprig/<rig-id>/controller/<name>`.

A controller on the robot's computer publishes what it computes (gains in
use, estimates, switching states) for whoever watches the run. The payload is
the telemetry schema's `controller` sample (docs/telemetry-schema/): `t`,
`seq`, `name`, `values`. The session listens nowhere, connects only to the
endpoints given (the rig's, or a router's) and never scouts by multicast.
Publishing never raises into the control loop: a failed put is counted.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from typing import Any, Self

from can_dbc.errors import WiprigError


class NodeTelemetryError(WiprigError):
    """The node's Zenoh session could not be opened (a bad endpoint or rig id)."""


class NodeTelemetry:
    """Publishes `controller(t, name, values)` calls; the sink `ControllerNode(telemetry=...)` takes."""

    def __init__(self, rig_id: str, connect: Sequence[str]) -> None:
        import zenoh  # only a node that publishes needs Zenoh

        if not rig_id or set(rig_id) & set("/*$?# "):
            raise NodeTelemetryError(f"rig id {rig_id!r} cannot be a key chunk (empty, or has one of / * $ ? # space)")
        config = zenoh.Config()
        config.insert_json5("mode", '"peer"')
        config.insert_json5("listen/endpoints", "[]")
        config.insert_json5("connect/endpoints", json.dumps(list(connect)))
        config.insert_json5("scouting/multicast/enabled", "false")
        try:
            self._session = zenoh.open(config)
        except zenoh.ZError as e:
            raise NodeTelemetryError(f"cannot open Zenoh to {list(connect)}: {e}") from e
        self._prefix = f"wiprig/{rig_id}/controller"
        self._publishers: dict[str, Any] = {}
        self._seq: dict[str, int] = {}
        self._json = zenoh.Encoding.APPLICATION_JSON
        self.errors = 0

    def controller(self, t: float, name: str, values: Mapping[str, Any]) -> None:
        seq = self._seq.get(name, 0)
        self._seq[name] = seq + 1
        plain = {k: (v if not isinstance(v, float) or math.isfinite(v) else None) for k, v in values.items()}
        try:
            pub = self._publishers.get(name)
            if pub is None:
                pub = self._session.declare_publisher(f"{self._prefix}/{name}", encoding=self._json)
                self._publishers[name] = pub
            pub.put(json.dumps({"t": t, "seq": seq, "name": name, "values": plain}, default=float))
        except Exception:  # noqa: BLE001 - telemetry never stops the controller
            self.errors += 1

    def close(self) -> None:
        for pub in self._publishers.values():
            pub.undeclare()
        self._session.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
