"""`wiprig telemetry`: watch, record or query a running rig's telemetry (see rig/telemetry.py).

    wiprig telemetry                          live view of the first rig seen on tcp/127.0.0.1:7447
    wiprig telemetry --rig bench2 --connect tcp/127.0.0.1:7448
    wiprig telemetry --record run.parquet --exit-on-end     record (.csv or .parquet) until the run ends
    wiprig telemetry --once                   one sample of each key as JSON lines, then exit
    wiprig telemetry --query-scenario         the running scenario (TOML)
    wiprig telemetry --mode client --connect tcp/127.0.0.1:7447   through a Zenoh router

The session is a Zenoh peer (or client) that listens nowhere, connects to the
given endpoints only, with multicast scouting off; `--zenoh-config FILE` uses a
Zenoh JSON5 file instead (its connect / listen / mode stand unless given here).

Recording: one row per sample with `rig`, `key` (plant, bus, controller/lqr...),
`t`, `seq` and the sample's fields flattened with dots (values.alpha,
ids.0x009.frames, details.scenario). Rows are spooled to FILE.partial.jsonl as
they come and converted when the recording ends (Ctrl-C and SIGTERM included), so a
killed recorder leaves the spool to convert again with `--convert-spool`.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import queue
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Self

from rig.errors import TelemetryError
from rig.signals import handled

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
PERIODIC = ("plant", "inputs", "bus", "timing")  # what --once waits for (events and controllers if they come)
ONCE_SETTLE = 3.0  # --once: stop this long after the last new key once something came [s]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        default=None,
        help=f"Zenoh endpoint of the rig or a router (repeatable; default {DEFAULT_CONNECT})",
    )
    p.add_argument("--zenoh-config", type=Path, metavar="FILE", help="Zenoh JSON5 config file (TLS, ACL, ...)")
    p.add_argument(
        "--mode",
        choices=("peer", "client"),
        default=None,
        help="Zenoh mode (default peer; use client through a router)",
    )
    p.add_argument("--rig", metavar="ID", help="rig id (default: the first rig seen alive)")
    p.add_argument("--record", type=Path, metavar="FILE", help="record every sample to FILE (.csv or .parquet)")
    p.add_argument("--once", action="store_true", help="print one sample of each key as JSON lines and exit")
    p.add_argument("--query-scenario", action="store_true", help="print the running scenario (TOML) and exit")
    p.add_argument(
        "--timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="--once / --query-scenario: give up after S seconds, exit 1 if nothing came (default 10)",
    )
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop the live view after S seconds")
    p.add_argument("--exit-on-end", action="store_true", help="stop when the rig's run ends (run_end or token gone)")
    p.add_argument("--refresh", type=float, default=4.0, metavar="HZ", help="live view refresh rate (default 4)")
    p.add_argument(
        "--convert-spool",
        type=Path,
        metavar="SPOOL",
        help="convert a left-over FILE.partial.jsonl spool to --record FILE and exit",
    )


# -- the session ------------------------------------------------------------------------------


def session_config(args: argparse.Namespace) -> Any:
    """The Zenoh config: no listening, connect to --connect, multicast off (or the file's own rules)."""
    import zenoh

    from rig.telemetry.config import TelemetryConfig, zenoh_config

    file = args.zenoh_config
    connect = list(args.connect) if args.connect else ([] if file else [DEFAULT_CONNECT])
    config = zenoh_config(TelemetryConfig(listen=[], connect=connect, config_file=file, mode=args.mode or "peer"))
    if file is not None:
        own, default = zenoh.Config.from_file(str(file)), zenoh.Config()
        if own.get_json("listen/endpoints") != default.get_json("listen/endpoints"):
            config.insert_json5("listen/endpoints", own.get_json("listen/endpoints"))
        if args.mode is None and own.get_json("mode") != default.get_json("mode"):
            config.insert_json5("mode", own.get_json("mode"))
        if not args.connect and json.loads(own.get_json("connect/endpoints")) in ([], {}):
            config.insert_json5("connect/endpoints", json.dumps([DEFAULT_CONNECT]))
    return config


class RigFinder:
    """Discovers rigs by their liveliness tokens (wiprig/<id>/alive): the id of the first one seen.

    One subscriber serves a whole wait, however many calls it is split into (the live view waits
    a refresh period at a time): the tokens already there come as the subscriber's history, once
    and after a round trip, so a subscriber declared for each call could miss them every time."""

    def __init__(self, session: Any) -> None:
        self.rig: str | None = None
        self._seen = threading.Event()
        self._sub = session.liveliness().declare_subscriber("wiprig/*/alive", self._on_token, history=True)

    def _on_token(self, sample: Any) -> None:  # a Zenoh thread
        parts = str(sample.key_expr).split("/")
        if len(parts) == 3 and str(sample.kind).endswith("PUT") and not self._seen.is_set():
            self.rig = parts[1]
            self._seen.set()

    def wait(self, timeout: float) -> str | None:
        """The first rig seen, waiting up to timeout for one; None if none came yet."""
        self._seen.wait(max(timeout, 0.0))
        return self.rig

    def close(self) -> None:
        self._sub.undeclare()


def query_scenario(session: Any, rig: str | None, timeout: float, fmt: str | None = None) -> str | None:
    selector = f"wiprig/{rig or '*'}/scenario" + (f"?format={fmt}" if fmt else "")
    for reply in session.get(selector, timeout=timeout):
        if reply.ok is not None:
            return reply.ok.payload.to_string()
    return None


def run(args: argparse.Namespace) -> int:
    """`wiprig telemetry`; a bad option or endpoint is a TelemetryError (one line, exit 2, from the CLI)."""
    from rig.telemetry.config import key_chunk, zenoh_message  # imports Zenoh: not before it is needed

    if args.record is not None and args.record.suffix.lower() not in (".csv", ".parquet"):
        raise TelemetryError(f"--record: {args.record} must end in .csv or .parquet")
    if args.convert_spool is not None:
        if args.record is None:
            raise TelemetryError("--convert-spool needs --record FILE")
        Recorder.convert(args.convert_spool, args.record)
        print(args.record)
        return 0
    if args.rig is not None:
        key_chunk(args.rig, "rig id")
    import zenoh

    try:
        session = zenoh.open(session_config(args))
    except (zenoh.ZError, ValueError) as e:
        raise TelemetryError(f"cannot open Zenoh: {zenoh_message(e)}") from None
    with session:
        if args.query_scenario:
            text = query_scenario(session, args.rig, args.timeout)
            if text is None:
                print(f"no rig answered wiprig/{args.rig or '*'}/scenario within {args.timeout:g} s", file=sys.stderr)
                return 1
            sys.stdout.write(text if text.endswith("\n") else text + "\n")
            return 0
        return Watcher(session, args).run()


# -- receiving --------------------------------------------------------------------------------


class Watcher:
    """Subscribes to one rig's keys and feeds the live view, --once and the recorder."""

    def __init__(self, session: Any, args: argparse.Namespace) -> None:
        self.session = session
        self.args = args
        self.rig: str | None = args.rig
        self.q: queue.SimpleQueue[tuple[str, str]] = queue.SimpleQueue()
        self.latest: dict[str, dict[str, Any]] = {}
        self.counts: Counter[str] = Counter()
        self.lost: Counter[str] = Counter()
        self.bad = 0
        self.last_seq: dict[str, int] = {}
        self.last_event: dict[str, Any] | None = None
        self.scenario: str | None = None
        self.status = "waiting for a rig"
        self.ended = threading.Event()
        self.recorder = Recorder(args.record) if args.record else None
        self._subs: list[Any] = []
        self._finder: RigFinder | None = None  # while waiting for a rig to show up (no --rig)

    # subscriptions

    def _attach(self, rig: str) -> None:
        self.rig = rig
        self.status = "connected"
        self._subs.append(self.session.declare_subscriber(f"wiprig/{rig}/**", self._on_sample))
        self._subs.append(
            self.session.liveliness().declare_subscriber(f"wiprig/{rig}/alive", self._on_token, history=True)
        )

    def _on_sample(self, sample: Any) -> None:  # a Zenoh thread: hand over and return
        self.q.put((str(sample.key_expr), sample.payload.to_string()))

    def _on_token(self, sample: Any) -> None:
        if str(sample.kind).endswith("DELETE"):
            self.status = "rig gone"
            self.ended.set()
        else:
            self.status = "running"

    def _handle(self, key: str, text: str) -> tuple[str, dict[str, Any]] | None:
        sub = key.split("/", 2)[2] if key.count("/") >= 2 else key
        try:
            msg = json.loads(text)
        except ValueError:
            msg = None
        if not isinstance(msg, dict):
            self.bad += 1
            return None
        self.counts[sub] += 1
        seq = msg.get("seq")
        if isinstance(seq, int):
            last = self.last_seq.get(sub)
            if last is not None and seq > last + 1:
                self.lost[sub] += seq - last - 1
            self.last_seq[sub] = seq
        self.latest[sub] = msg
        if sub == "events":
            self.last_event = msg
            if msg.get("name") == "run_start":
                self.scenario = (msg.get("details") or {}).get("scenario") or self.scenario
                self.status = "running"
            elif msg.get("name") == "run_end":
                self.status = "run ended"
                self.ended.set()
        if self.recorder is not None:
            self.recorder.add(self.rig or "", sub, msg)
        return sub, msg

    # main loops

    def run(self) -> int:
        try:
            with ended_by_signals():
                if self.args.once:
                    return self._once()
                return self._live()
        finally:
            for s in self._subs:
                try:
                    s.undeclare()
                except Exception:  # noqa: BLE001, S110 - the session is closing anyway
                    pass
            if self.recorder is not None:
                self.recorder.close()
                print(f"recorded {self.recorder.rows} samples to {self.recorder.path}", file=sys.stderr)

    def _discover(self, deadline: float) -> bool:
        """Attach to --rig, or to the first rig whose liveliness token shows up before deadline."""
        if self._subs:
            return True
        rig = self.rig
        if rig is None:
            if self._finder is None:
                self._finder = RigFinder(self.session)
            rig = self._finder.wait(deadline - time.monotonic())
            if rig is None:
                return False
            self._finder.close()
            print(f"rig {rig}", file=sys.stderr)
        self._attach(rig)
        return True

    def _once(self) -> int:
        deadline = time.monotonic() + self.args.timeout
        if not self._discover(deadline):
            print(f"no rig seen within {self.args.timeout:g} s", file=sys.stderr)
            return 1
        printed: set[str] = set()
        last_new = None
        while time.monotonic() < deadline:
            if set(PERIODIC) <= printed or (last_new is not None and time.monotonic() - last_new > ONCE_SETTLE):
                break
            try:
                key, text = self.q.get(timeout=0.1)
            except queue.Empty:
                continue
            handled = self._handle(key, text)
            if handled is None or handled[0] in printed:
                continue
            printed.add(handled[0])
            last_new = time.monotonic()
            print(json.dumps({"key": key, "sample": handled[1]}), flush=True)
        if not printed:
            print(f"nothing from rig {self.rig} within {self.args.timeout:g} s", file=sys.stderr)
            return 1
        missing = [k for k in PERIODIC if k not in printed]
        if missing:
            print(f"not seen: {', '.join(missing)}", file=sys.stderr)
        return 0

    def _drain(self, until: float) -> None:
        while True:
            left = until - time.monotonic()
            try:
                key, text = self.q.get(timeout=max(left, 0.0)) if left > 0 else self.q.get_nowait()
            except queue.Empty:
                return
            self._handle(key, text)

    def _live(self) -> int:
        start = time.monotonic()
        end = start + self.args.duration if self.args.duration else math.inf
        period = 1.0 / max(self.args.refresh, 0.1)
        view = LiveView(self)
        with view:
            while time.monotonic() < end:
                if not self._subs:
                    if not self._discover(min(time.monotonic() + period, end)):
                        view.update()
                        continue
                    if self.scenario is None:
                        self.scenario = _scenario_name(self.session, self.rig)
                self._drain(min(time.monotonic() + period, end))
                view.update()
                if self.args.exit_on_end and self.ended.is_set():
                    self._drain(time.monotonic() + 0.3)  # what was still on its way
                    break
        view.update()
        return 0


@contextmanager
def ended_by_signals() -> Iterator[None]:
    """Ctrl-C and SIGTERM end the watcher as a KeyboardInterrupt, whatever it inherited: started
    from a shell's `cmd &`, a process has SIGINT ignored and Python then never raises it (a
    `wiprig telemetry` started so by a test or a script ran on through its Ctrl-C), and SIGTERM's
    default would end it without closing the recording. The rig's own run does the same
    (rig.loop.run.stop_on_signals)."""

    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt(f"signal {signum}")

    with handled(interrupt):
        yield


def _scenario_name(session: Any, rig: str | None) -> str | None:
    try:
        text = query_scenario(session, rig, 2.0, fmt="json")
        return json.loads(text).get("name") if text else None
    except Exception:  # noqa: BLE001 - only a label
        return None


# -- the live view ----------------------------------------------------------------------------


def _value(w: Watcher, key: str, name: str) -> Any:
    return ((w.latest.get(key) or {}).get("values") or {}).get(name)


def _fmt(x: Any, scale: float = 1.0, digits: int = 2, unit: str = "") -> str:
    if isinstance(x, bool) or x is None:
        return "-" if x is None else str(x).lower()
    if isinstance(x, (int, float)):
        return f"{x * scale:.{digits}f}{unit}"
    return str(x)


def view_rows(w: Watcher) -> list[tuple[str, str]]:
    """What the live view shows, as (label, text) rows."""
    deg = 180.0 / math.pi
    plant, bus, timing = w.latest.get("plant") or {}, w.latest.get("bus") or {}, w.latest.get("timing") or {}

    def torque(side: str) -> Any:
        v = _value(w, "inputs", f"tau_{side}")
        return v if v is not None else _value(w, "plant", f"tau_{side}")

    late_p99 = timing.get("lateness_p99_us")
    late_max = timing.get("lateness_max_us")
    ev = w.last_event
    rows = [
        ("rig", f"{w.rig or '?'}  ({w.status})"),
        ("scenario", w.scenario or "-"),
        ("sim time", _fmt(plant.get("t"), digits=3, unit=" s")),
        ("tilt alpha", _fmt(_value(w, "plant", "alpha"), deg, 2, " deg")),
        ("heading theta", _fmt(_value(w, "plant", "theta"), deg, 1, " deg")),
        ("speed v", _fmt(_value(w, "plant", "v"), 1, 3, " m/s")),
        ("torques L / R", f"{_fmt(torque('L'), unit=' N m')} / {_fmt(torque('R'), unit=' N m')}"),
        (
            "bus load",
            (
                f"{_fmt(bus.get('load'), 100, 1, ' %')}   frames {_fmt(bus.get('frames'), digits=0)}  "
                f"errors {_fmt(bus.get('errors'), digits=0)}"
            ),
        ),
        (
            "lateness",
            (
                f"p99 {_fmt(late_p99, digits=0, unit=' us')}  max {_fmt(late_max, digits=0, unit=' us')}  "
                f"rtf {_fmt(timing.get('rtf'), digits=3)}"
            ),
        ),
        ("last event", f"{ev['name']} at {_fmt(ev.get('t'), digits=3)} s ({ev.get('source')})" if ev else "-"),
        (
            "samples",
            "  ".join(f"{k} {n}" + (f" (-{w.lost[k]})" if w.lost[k] else "") for k, n in sorted(w.counts.items()))
            or "-",
        ),
    ]
    return rows


class LiveView:
    """A rich Live table when rich and a terminal are there, else one line per refresh on stderr."""

    def __init__(self, watcher: Watcher) -> None:
        self.w = watcher
        self.live: Any = None
        try:
            from rich.console import Console

            self.console = Console()
            self.rich = self.console.is_terminal
        except ImportError:
            self.rich = False

    def _table(self) -> Any:
        from rich.table import Table

        t = Table(title="wiprig telemetry", show_header=False, expand=False)
        t.add_column(style="bold cyan", no_wrap=True)
        t.add_column()
        for label, text in view_rows(self.w):
            t.add_row(label, text)
        return t

    def __enter__(self) -> Self:
        if self.rich:
            from rich.live import Live

            self.live = Live(self._table(), console=self.console, auto_refresh=False, transient=False)
            self.live.__enter__()
        return self

    def update(self) -> None:
        if self.live is not None:
            self.live.update(self._table(), refresh=True)
        else:
            rows = dict(view_rows(self.w))
            keys = ("rig", "sim time", "tilt alpha", "heading theta", "torques L / R", "bus load", "lateness")
            print(" | ".join(f"{k}: {rows[k]}" for k in keys), file=sys.stderr, flush=True)

    def __exit__(self, *exc: object) -> None:
        if self.live is not None:
            self.live.__exit__(None, None, None)


# -- recording --------------------------------------------------------------------------------


def flatten(msg: dict[str, Any], prefix: str = "", out: dict[str, Any] | None = None) -> dict[str, Any]:
    """{"values": {"alpha": 1}} -> {"values.alpha": 1}; lists become JSON text."""
    out = {} if out is None else out
    for k, v in msg.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            flatten(v, name + ".", out)
        elif isinstance(v, list):
            out[name] = json.dumps(v)
        else:
            out[name] = v
    return out


class Recorder:
    """Spools flattened rows as JSON lines, converts them to CSV or Parquet at close."""

    FIRST = ("rig", "key", "t", "seq")
    BATCH = 50_000

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.spool = self.path.with_name(self.path.name + ".partial.jsonl")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = self.spool.open("w")
        self.rows = 0
        self._last_flush = time.monotonic()

    def add(self, rig: str, key: str, msg: dict[str, Any]) -> None:
        row = {"rig": rig, "key": key, **flatten(msg)}
        self._f.write(json.dumps(row) + "\n")
        self.rows += 1
        if time.monotonic() - self._last_flush > 1.0:
            self._f.flush()
            self._last_flush = time.monotonic()

    def close(self) -> None:
        if self._f.closed:
            return
        self._f.close()
        self.convert(self.spool, self.path)
        self.spool.unlink()

    @classmethod
    def _scan(cls, spool: Path) -> tuple[list[str], dict[str, str]]:
        """Columns in order of appearance (rig, key, t, seq first) and each one's type."""
        kinds: dict[str, set[type]] = {}
        for line in spool.open():
            if not line.strip():
                continue
            try:
                row = json.loads(line)
            except ValueError:  # a cut last line
                continue
            for k, v in row.items():
                seen = kinds.setdefault(k, set())
                if v is not None:
                    seen.add(type(v))
        cols = [c for c in cls.FIRST if c in kinds] + [c for c in kinds if c not in cls.FIRST]
        types = {}
        for c, seen in kinds.items():
            if not seen or str in seen:
                types[c] = "string"
            elif seen == {bool}:
                types[c] = "bool"
            elif seen == {int}:
                types[c] = "int64"
            else:
                types[c] = "float64"
        return cols, types

    @staticmethod
    def _rows(spool: Path) -> Any:
        for line in spool.open():
            try:
                yield json.loads(line)
            except ValueError:
                continue

    @classmethod
    def convert(cls, spool: Path, path: Path) -> None:
        cols, types = cls._scan(spool)
        if path.suffix.lower() == ".parquet":
            cls._parquet(spool, path, cols, types)
        else:
            cls._csv(spool, path, cols)

    @classmethod
    def _csv(cls, spool: Path, path: Path, cols: list[str]) -> None:
        with path.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=cols, restval="", extrasaction="ignore")
            w.writeheader()
            for row in cls._rows(spool):
                w.writerow({k: (int(v) if isinstance(v, bool) else "" if v is None else v) for k, v in row.items()})

    @classmethod
    def _parquet(cls, spool: Path, path: Path, cols: list[str], types: dict[str, str]) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        arrow = {"string": pa.string(), "bool": pa.bool_(), "int64": pa.int64(), "float64": pa.float64()}
        schema = pa.schema([(c, arrow[types[c]]) for c in cols])

        def cell(v: Any, kind: str) -> Any:
            if v is None:
                return None
            if kind == "string":
                return v if isinstance(v, str) else json.dumps(v)
            if kind == "float64":
                return float(v)
            return v

        with pq.ParquetWriter(str(path), schema) as writer:
            batch: list[dict[str, Any]] = []

            def flush() -> None:
                data = {c: [cell(r.get(c), types[c]) for r in batch] for c in cols}
                writer.write_table(pa.table(data, schema=schema))
                batch.clear()

            for row in cls._rows(spool):
                batch.append(row)
                if len(batch) >= cls.BATCH:
                    flush()
            if batch or not cols:
                flush()
