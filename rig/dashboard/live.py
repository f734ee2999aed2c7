"""The live side: rigs found on the Zenoh network and their telemetry in rolling buffers.

`open_session` opens the dashboard's Zenoh session: a peer that listens nowhere, connects to
the given endpoints only, multicast scouting off (rig.telemetry.config's rules), and refuses
to start when none of them answers. `Directory` watches the rigs' liveliness tokens
(`wiprig/*/alive`) and keeps one `RigFeed` per rig id: a token that goes is a rig ended,
a token that comes back is a new run of that rig.

Zenoh calls back on its own threads: a callback parses the sample, appends it to a buffer
and returns, never waiting on a page. Anything that blocks (declaring a rig's subscriber,
asking its scenario) is done by the directory's own thread, off Zenoh's callbacks. The rig
publishes with congestion control DROP, so however slow this process were, the rig's loop
would not wait for it.
"""

from __future__ import annotations

import json
import queue
import threading
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import orjson
import zenoh

from rig.dashboard import DashboardError
from rig.dashboard.buffers import Rolling
from rig.dashboard.feed import CAPACITY, Feed, lateness_text
from rig.dashboard.signals import RunSetup
from rig.telemetry.config import TelemetryConfig, zenoh_config, zenoh_message

CONTROLLER_CAPACITY = CAPACITY // 2  # controller internals come at 50 Hz, half the plant's rate
MAX_ENDED = 8  # ended rigs kept in the list (with their last window) before the oldest goes
SCENARIO_TIMEOUT = 2.0  # s to wait for a rig's scenario queryable's answer
SCENARIO_TRIES = 10  # a rig just seen may not be routed to yet: asked again a second later, so many times
RECONNECT_MS = 200  # retry period towards an endpoint that does not answer (yet, or any more)


def open_session(connect: Sequence[str], timeout: float) -> zenoh.Session:
    """A Zenoh peer connected to `connect`; a DashboardError when none answers within timeout.

    Zenoh retries every 0.2 s, before the first connection and after one goes away (a rig
    that ends and starts again on the same port): a lockstep rig that starts after the
    dashboard is seen within 0.2 s of its start."""
    try:
        config = zenoh_config(TelemetryConfig(listen=[], connect=list(connect)))
        config.insert_json5("connect/exit_on_failure", "true")
        config.insert_json5("connect/timeout_ms", str(round(timeout * 1000)))
        retry = {"period_init_ms": RECONNECT_MS, "period_max_ms": RECONNECT_MS, "period_increase_factor": 1}
        config.insert_json5("connect/retry", json.dumps(retry))
    except (zenoh.ZError, ValueError) as e:
        raise DashboardError(f"--connect {' '.join(connect)}: {zenoh_message(e)}") from None
    try:
        return zenoh.open(config)
    except zenoh.ZError as e:
        if "Unable to connect" in str(e):
            raise DashboardError(
                f"nothing answered at {', '.join(connect)} within {timeout:g} s "
                "(is a rig running there? --connect names its endpoint)"
            ) from None
        raise DashboardError(f"cannot open Zenoh: {zenoh_message(e)}") from None


class RigFeed(Feed):
    """One rig's telemetry, appended as it comes (`wiprig/<rig>/**`)."""

    def __init__(self, rig: str) -> None:
        super().__init__(rig)
        self._timing: dict[str, Any] = {}
        self._last_seq: dict[str, int] = {}

    def new_run(self) -> None:
        """The same rig id started again: empty buffers, the scenario to be asked again."""
        self.clear()
        self._timing, self._last_seq = {}, {}
        self.state = "running"
        self.run += 1

    def on_sample(self, key: str, payload: bytes) -> bool:
        """One sample of `wiprig/<rig>/<key>` (a Zenoh thread); True when it starts a new run
        (its seq went back: the rig's publishers were declared again)."""
        try:
            msg = orjson.loads(payload)
        except orjson.JSONDecodeError:
            msg = None
        if not isinstance(msg, dict) or not isinstance(msg.get("t"), (int, float)):
            return False  # not a sample of the telemetry's schemas: nothing to draw
        seq = msg.get("seq")
        restarted = isinstance(seq, int) and seq < self._last_seq.get(key, -1)
        if restarted:
            self.new_run()
        if isinstance(seq, int):
            if key == "events":
                # the rig publishes without waiting (congestion control DROP): an event can be
                # dropped on the way, and the page says so rather than show a log that is short.
                # The run's events count from 0: those before the first that came were published
                # before this subscription reached the rig (the rig's first events race the
                # dashboard's discovery of it) or before the dashboard started; the log lacks them too.
                self.events_lost += max(seq - self._last_seq.get(key, -1) - 1, 0)
            self._last_seq[key] = seq
        values = msg.get("values") or {}
        if key == "plant":
            self.plant.append({"t": msg["t"], **values})
        elif key == "bus":
            self.bus.append(msg)
        elif key == "timing":
            self._timing = msg
        elif key == "events":
            self.events.append(msg)
            if msg.get("name") == "run_start":
                self.setup = self._setup_from_run_start(msg)
        elif key.startswith("controller/"):
            self._controller(key.removeprefix("controller/"), msg["t"], values)
        return restarted

    def _controller(self, name: str, t: float, values: dict[str, Any]) -> None:
        buffer = self.controllers.get(name)
        if buffer is None:
            buffer = self.controllers[name] = Rolling(["t"], CONTROLLER_CAPACITY)
        numeric = [k for k, v in values.items() if isinstance(v, (int, float)) or v is None]
        buffer.add_columns(numeric)
        buffer.append({"t": t, **values})

    def _setup_from_run_start(self, msg: dict[str, Any]) -> RunSetup:
        """The mode and scenario name from run_start, until the scenario itself is known."""
        details = msg.get("details") or {}
        s = self.setup
        if s.references_at is not None:
            return s
        return RunSetup(
            scenario=str(details.get("scenario") or s.scenario),
            controller=s.controller,
            mode=str(details.get("mode") or s.mode),
        )

    def timing(self, t: float) -> tuple[float | None, str]:
        m = self._timing
        return m.get("rtf"), lateness_text(m.get("lateness_p99_us"), m.get("lateness_max_us"))

    def end(self) -> None:
        self.state = "ended"


class Directory:
    """The rigs seen on the network, by rig id, each with its feed; the pages read `feeds`.

    The token subscriber and every rig's sample subscriber call back on Zenoh's threads and
    only hand over; the directory's thread declares subscribers and asks scenarios."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self.feeds: dict[str, RigFeed] = {}
        self._ended: list[str] = []  # ended rig ids, oldest first
        self._todo: queue.SimpleQueue[tuple[str, str, int] | None] = queue.SimpleQueue()  # (what, rig id, tries)
        self._subs: dict[str, Any] = {}
        self._thread = threading.Thread(target=self._work, name="dashboard-directory", daemon=True)
        self._thread.start()
        self._tokens = session.liveliness().declare_subscriber("wiprig/*/alive", self._on_token, history=True)

    def _on_token(self, sample: zenoh.Sample) -> None:  # a Zenoh thread
        parts = str(sample.key_expr).split("/")
        if len(parts) == 3:
            self._todo.put(("alive" if sample.kind == zenoh.SampleKind.PUT else "gone", parts[1], 0))

    def _work(self) -> None:
        while (item := self._todo.get()) is not None:
            what, rig, tries = item
            try:
                if what == "alive":
                    self._alive(rig)
                elif what == "gone" and rig in self.feeds:
                    self.feeds[rig].end()
                    self._ended.append(rig)
                    self._forget_old()
                elif what == "ask":
                    self._ask_scenario(rig, tries)
            except zenoh.ZError:  # the session is closing
                return

    def _alive(self, rig: str) -> None:
        feed = self.feeds.get(rig)
        if rig in self._ended:
            self._ended.remove(rig)
        if feed is None:
            feed = RigFeed(rig)
            prefix = f"wiprig/{rig}/"

            def on_sample(sample: zenoh.Sample) -> None:  # a Zenoh thread
                if feed.on_sample(str(sample.key_expr).removeprefix(prefix), sample.payload.to_bytes()):
                    self._todo.put(("ask", rig, SCENARIO_TRIES))

            self._subs[rig] = self.session.declare_subscriber(f"{prefix}**", on_sample)
            self.feeds[rig] = feed
        elif feed.state == "ended":
            feed.new_run()
        elif feed.setup.references_at is not None:  # already running, the scenario known: a new run's token
            return
        self._ask_scenario(rig)

    def _ask_scenario(self, rig: str, tries: int = SCENARIO_TRIES) -> None:
        """The rig's scenario, for the list and the references; asked again a second later while
        no answer comes (a queryable declared a moment ago is not routed to yet)."""
        feed = self.feeds.get(rig)
        if feed is None:
            return
        for reply in self.session.get(f"wiprig/{rig}/scenario?format=json", timeout=SCENARIO_TIMEOUT):
            if reply.ok is not None:
                try:
                    feed.setup = RunSetup.from_document(orjson.loads(reply.ok.payload.to_bytes()))
                    return
                except (orjson.JSONDecodeError, TypeError, ValueError, AttributeError):  # not a scenario
                    continue
        if tries > 1:
            threading.Timer(1.0, self._todo.put, args=(("ask", rig, tries - 1),)).start()

    def _forget_old(self) -> None:
        """Keep the newest MAX_ENDED ended rigs: an hour of short runs is not an hour of buffers."""
        while len(self._ended) > MAX_ENDED:
            rig = self._ended.pop(0)
            if self.feeds[rig].state != "ended":  # started again meanwhile (its samples came before its token)
                continue
            self.feeds.pop(rig)
            sub = self._subs.pop(rig, None)
            if sub is not None:
                sub.undeclare()

    def close(self) -> None:
        self._todo.put(None)
        self._thread.join(timeout=2.0)
        self._tokens.undeclare()
        for sub in self._subs.values():
            sub.undeclare()


class Live:
    """The live side of a dashboard: the Zenoh session, opened in the background so that the
    page is served (saying that it waits) while nothing answers yet, then the `Directory`.
    When nothing answers within the timeout, `error` says so and `failed` is called."""

    def __init__(self, connect: Sequence[str], timeout: float, failed: Callable[[], None]) -> None:
        self.error: DashboardError | None = None
        self._session: zenoh.Session | None = None
        self._directory: Directory | None = None
        self._thread = threading.Thread(target=self._open, args=(connect, timeout, failed), name="dashboard-connect",
                                        daemon=True)  # fmt: skip
        self._thread.start()

    def _open(self, connect: Sequence[str], timeout: float, failed: Callable[[], None]) -> None:
        try:
            self._session = open_session(connect, timeout)
        except DashboardError as e:
            self.error = e
            failed()
            return
        self._directory = Directory(self._session)

    def feeds(self) -> Mapping[str, RigFeed]:
        return self._directory.feeds if self._directory is not None else {}

    def close(self) -> None:
        self._thread.join(timeout=0.1)
        if self._directory is not None:
            self._directory.close()
        if self._session is not None:
            self._session.close()
