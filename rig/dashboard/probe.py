"""A dashboard page as its reader sees it, and the rig it shows: what `wiprig bench --dashboard`
measures with and tests/test_dashboard.py checks with.

    with browser() as b:                          # Debian's chromium, headless, driven by Playwright
        page = PageProbe(b, url)                  # a tab of its own
        page.data("plant")["t"]                   # a data source's columns, as the browser has them
    rig = WiprigProcess("run", "--mode", "realtime", ...)   # a `wiprig` child process, its output read as it comes
    feed = PlantFeed(port, rig_id)                # the rig's plant samples and timing, straight from Zenoh
    with Holder() as holder:                      # a slow tab: its main thread held most of the time
        page.hold(holder, busy=0.95)
    measure_lag(page, feed, 5.0)                  # how far the page is behind the rig, ten times a second

Playwright (a test dependency, `pip install 'wiprig[test]'`) is imported only when a browser is
opened. The page's sources are read by name (`plant`, `status`, `event-log`, ...: rig.dashboard.page).
"""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import zenoh

from rig.errors import BenchError
from rig.telemetry.config import TelemetryConfig, zenoh_config

CHROMIUM = Path("/usr/bin/chromium")  # Debian's (scripts/install-system-deps): Playwright cannot download its own


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class WiprigProcess:
    """A `wiprig ...` child process whose output is read line by line as it comes."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "rig.cli", *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait_for(self, start: str, timeout: float = 60.0) -> str:
        """The first output line starting with `start`."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            found = [line for line in self.lines if line.startswith(start)]
            if found:
                return found[0]
            if self.proc.poll() is not None:
                raise BenchError(f"wiprig ended ({self.proc.returncode}): {self.lines}")
            time.sleep(0.05)
        raise BenchError(f"no line {start!r} from wiprig within {timeout} s: {self.lines}")

    def finish(self, timeout: float = 120.0) -> int:
        return self.proc.wait(timeout)

    def stop(self) -> None:
        """End it now (SIGTERM: a rig still running leaves a record nobody reads)."""
        if self.proc.poll() is None:
            self.proc.terminate()
            self.proc.wait(30)


class PlantFeed:
    """The rig's plant samples as this process receives them from Zenoh: (t, values) in order;
    and its `timing` messages (real-time factor, lateness over each simulated second)."""

    def __init__(self, zenoh_port: int, rig_id: str) -> None:
        self.session = zenoh.open(zenoh_config(TelemetryConfig(listen=[], connect=[f"tcp/127.0.0.1:{zenoh_port}"])))
        self.plant: list[tuple[float, dict[str, Any]]] = []
        self.timing: list[dict[str, Any]] = []
        self._received = math.nan  # the wall clock when the newest sample came
        self._subs = [
            self.session.declare_subscriber(f"wiprig/{rig_id}/plant", self._on_sample),
            self.session.declare_subscriber(f"wiprig/{rig_id}/timing", self._on_timing),
        ]

    def _on_sample(self, sample: zenoh.Sample) -> None:
        msg = json.loads(sample.payload.to_bytes())
        self.plant.append((msg["t"], msg["values"]))
        self._received = time.monotonic()

    def _on_timing(self, sample: zenoh.Sample) -> None:
        self.timing.append(json.loads(sample.payload.to_bytes()))

    def latest(self) -> float | None:
        return self.plant[-1][0] if self.plant else None

    def sim_now(self) -> float | None:
        """The rig's simulated time now, in a real-time run: the newest sample's, plus the wall
        time since it came (samples come every 10 ms, readings are taken at any moment)."""
        return self.plant[-1][0] + time.monotonic() - self._received if self.plant else None

    def at(self, t: float) -> dict[str, Any]:
        return next(v for ts, v in self.plant if abs(ts - t) < 1e-9)

    def close(self) -> None:
        self.session.close()


@contextmanager
def browser(chromium: Path = CHROMIUM) -> Iterator[Any]:
    """A headless chromium driven by Playwright; a clear error when either is missing."""
    if not chromium.exists():
        raise BenchError(f"no {chromium}: scripts/install-system-deps installs Debian's chromium")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as e:
        raise BenchError("the browser probe needs Playwright: pip install 'wiprig[test]'") from e
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=str(chromium), headless=True)
        try:
            yield b
        finally:
            b.close()


def renderer_cpu_s(browser: Any) -> float:
    """The CPU time [s] the browser's renderer processes (its tabs) have used so far (Chromium's
    DevTools protocol): with one tab open, what that tab costs, whatever else the machine runs."""
    cdp = browser.new_browser_cdp_session()
    try:
        processes = cdp.send("SystemInfo.getProcessInfo")["processInfo"]
    finally:
        cdp.detach()
    return sum(p["cpuTime"] for p in processes if p["type"] == "renderer")


class PageProbe:
    """A browser tab on the dashboard, reading the page's data sources as the browser has them."""

    def __init__(self, browser: Any, url: str) -> None:
        # a context of its own: a renderer process of its own, as a tab of another browser would have
        self.page = browser.new_context(viewport={"width": 1500, "height": 1250}).new_page()
        self.errors: list[str] = []
        self.page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.page.goto(url)
        self.page.wait_for_function("() => window.Bokeh && Bokeh.documents.length > 0", timeout=60_000)

    def data(self, name: str) -> dict[str, list[Any]]:
        """The columns of the page's source `name`."""
        return self.page.evaluate(
            """(name) => { const m = Bokeh.documents[0].get_model_by_name(name);
                           return Object.fromEntries(Object.entries(m.data).map(([k, v]) => [k, Array.from(v)])) }""",
            name,
        )

    def last_t(self) -> float | None:
        """The time of the newest plant sample the page has (a quicker read than the whole source)."""
        return self.page.evaluate(
            "() => { const t = Bokeh.documents[0].get_model_by_name('plant').data.t; return t.length ? t[t.length - 1] : null }"
        )

    def updates(self) -> int:
        """How many updates the page's server has sent this tab (it sends one once the tab has
        applied the one before: rig.dashboard.page's flow control)."""
        return int(self.page.evaluate("() => Bokeh.documents[0].get_model_by_name('ticks').data.sent[0]"))

    def heap_bytes(self) -> int:
        """The tab's JavaScript heap in use, after a garbage collection (Chromium's DevTools protocol)."""
        cdp = self.page.context.new_cdp_session(self.page)
        try:
            cdp.send("HeapProfiler.collectGarbage")
            return int(cdp.send("Runtime.getHeapUsage")["usedSize"])
        finally:
            cdp.detach()

    def hold(self, holder: Holder, busy: float, period: float = 1.0) -> None:
        """Make this a slow tab: its main thread held for `busy` of every `period` [s] (a
        synchronous request that `holder` answers late), so that it applies updates about
        1 / (1 - busy) times slower, as a tab on a slow or busy machine does, while using no
        CPU of this one. Chromium's own CPU throttling (`Emulation.setCPUThrottlingRate`) would
        keep a core of this machine busy instead (an idle about:blank tab throttled 20 times
        used 116 % of a core here), which measures the machine's load, not a slow tab."""
        held_ms, free_ms = round(1000 * busy * period), round(1000 * (1 - busy) * period)
        self.page.evaluate(
            """([url, held, free]) => { const hold = () => { const r = new XMLHttpRequest();
                 r.open("GET", `${url}?ms=${held}`, false); try { r.send() } catch (e) {} setTimeout(hold, free) };
               setTimeout(hold, free) }""",
            [holder.url, held_ms, free_ms],
        )

    def drawn_plots(self, prefix: str) -> list[str]:
        """The names (sorted) of the plots starting with `prefix` that are on screen: a view of
        each, laid out and visible (BokehJS hides a tab not in view with `visibility: hidden`)."""
        return self.page.evaluate(
            """(prefix) => { const names = [];
                 const shown = (el) => el.getClientRects().length > 0 && getComputedStyle(el).visibility === "visible";
                 const walk = (v) => { if (v == null) return;
                   if (v.canvas_view && (v.model.name ?? "").startsWith(prefix) && shown(v.el)) names.push(v.model.name);
                   for (const c of v.child_views ?? []) walk(c) };
                 for (const v of Object.values(Bokeh.index)) walk(v);
                 return names.sort() }""",
            prefix,
        )

    def x_range(self) -> tuple[float, float]:
        """The plots' time axis [s]."""
        return tuple(
            self.page.evaluate(
                "() => { const r = Bokeh.documents[0].get_model_by_name('plot-tilt').x_range; return [r.start, r.end] }"
            )
        )

    def status(self) -> dict[str, str]:
        s = self.data("status")
        return dict(zip(s["label"], s["value"], strict=True))

    def sim_time(self) -> float:
        text = self.status().get("simulated time", "")
        return float(text.removesuffix(" s")) if text else -1.0

    def rigs(self) -> dict[str, str]:
        r = self.data("rigs")
        return dict(zip(r["rig"], r["state"], strict=True))

    def set(self, name: str, value: Any) -> None:
        """Set a widget's value as a person would (the change goes to the server)."""
        self.page.evaluate("([name, v]) => { Bokeh.documents[0].get_model_by_name(name).value = v }", [name, value])

    def wait(self, what: Callable[[], bool], timeout: float = 30.0, message: str = "") -> None:
        deadline = time.monotonic() + timeout
        while not what():
            if time.monotonic() > deadline:
                raise BenchError(message or "the page did not get there in time")
            time.sleep(0.1)

    def screenshot(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.page.screenshot(path=str(path), timeout=60_000)


class _LateAnswer(BaseHTTPRequestHandler):
    def do_GET(self) -> None:
        ms = int(self.path.partition("?ms=")[2] or 0)
        time.sleep(ms / 1000)
        self.send_response(204)
        self.send_header("Access-Control-Allow-Origin", "*")  # asked from the dashboard's page
        self.end_headers()

    def log_message(self, *args: Any) -> None:
        pass


class Holder:
    """An HTTP server on 127.0.0.1 that answers `GET /?ms=N` after N ms: what holds a slow
    tab's main thread (`PageProbe.hold`) without using CPU."""

    def __init__(self) -> None:
        self.server = ThreadingHTTPServer(("127.0.0.1", 0), _LateAnswer)
        self.server.daemon_threads = True
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/"
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()

    def __enter__(self) -> Holder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def measure_lag(
    page: PageProbe, feed: PlantFeed, seconds: float, realtime: bool = True, until: float = math.inf
) -> list[float]:
    """How far the page is behind the rig, read ten times a second for `seconds` [wall s] (once
    for 0) or until the rig's simulated time passes `until` (a lockstep run's speed is the
    machine's): in real time the rig's time now (`PlantFeed.sim_now`, which is wall seconds)
    minus the newest sample the page has; otherwise the newest sample this process received
    minus the page's (divide by the real-time factor for wall seconds). The rig's time is taken
    before and after the call into the browser and the two averaged: the page is read in between."""
    rig_time = feed.sim_now if realtime else feed.latest
    lags = []
    end = time.monotonic() + seconds
    while True:
        before, t, after = rig_time(), page.last_t(), rig_time()
        if before is not None and t is not None:
            lags.append(max((before + after) / 2 - t, 0.0))
        if time.monotonic() >= end or (after is not None and after > until):
            return lags
        time.sleep(0.1)
