"""`wiprig dashboard` in a real browser (Playwright driving Debian's chromium, headless) against
real `wiprig run`s over Zenoh on loopback, and replaying a real record.

Each rig gets its own Zenoh port and rig id, each dashboard its own HTTP port; the dashboard is
started first and the rig once it waits for it, so that it sees the run from its start. What
the page shows is read from the browser's own copies of the page's data sources (by name:
`plant`, `status`, `event-log`, `robot-side`...), and compared with the rig's telemetry (a
Zenoh subscriber of the test's own) and with its record. Screenshots go to tmp_path; with
WIPRIG_DOCS_PICTURES=1 those of the live page and of the replay go to docs/dashboard/ instead
(docs/dashboard.md shows them), so that `make test` leaves the checkout as it found it.
"""

from __future__ import annotations

import json
import math
import os
import re
import socket
import statistics
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from bench_run import bench_json
from bokeh.document import Document
from bokeh.server.callbacks import NextTickCallback

from rig.dashboard.events import LOG_LENGTH, MARKED, kind
from rig.dashboard.page import LOG_ROWS, Page
from rig.dashboard.plots import rollover
from rig.dashboard.probe import CHROMIUM, Holder, PageProbe, PlantFeed, WiprigProcess, free_port, measure_lag
from rig.dashboard.probe import browser as open_browser
from rig.record.reader import RunReader

pytestmark = pytest.mark.xdist_group("dashboard")

DOCS = Path(__file__).resolve().parents[1] / "docs" / "dashboard"
# s: a page this far behind is falling behind (without the flow control, a tab on a loaded machine
# was 7 s behind within 20 s and kept falling). How close it keeps is a speed figure, measured by
# `wiprig bench --dashboard` (its target 250 ms), not asserted by a test.
LAG_BOUND = 2.0
WALL_CLOCK = {"wall_time", "real_time_factor", "started_utc", "folder", "telemetry"}  # differ between any two runs
DEG = 180 / math.pi


# -- processes ----------------------------------------------------------------------------------


@pytest.fixture
def processes() -> Iterator[Callable[..., WiprigProcess]]:
    """Start `wiprig` processes; every one is stopped at the end of the test."""
    started: list[WiprigProcess] = []

    def start(*args: str) -> WiprigProcess:
        started.append(WiprigProcess(*args))
        return started[-1]

    yield start
    for p in reversed(started):
        p.stop()


def dashboard(start: Callable[..., WiprigProcess], *args: str) -> str:
    """The address of a dashboard on a free port, once it serves its page."""
    port = free_port()
    d = start("dashboard", "--port", str(port), "--connect-timeout", "60", *args)
    d.wait_for("dashboard: http")
    return f"http://127.0.0.1:{port}/"


def rig(start: Callable[..., WiprigProcess], rig_id: str, zenoh_port: int, out: Path, *args: str) -> WiprigProcess:
    """A `wiprig run` publishing as `rig_id` on its own loopback port, once it is publishing."""
    r = start("run", "--quiet", "--rig-id", rig_id, "--zenoh-listen", f"tcp/127.0.0.1:{zenoh_port}", "--out", str(out),
              *args)  # fmt: skip
    line = r.wait_for("telemetry:")
    assert f"tcp/127.0.0.1:{zenoh_port} " in line, f"the rig took another port than the one asked: {line}"
    return r


# -- the browser --------------------------------------------------------------------------------


@pytest.fixture
def pictures(tmp_path: Path) -> Path:
    """Where the screenshots docs/dashboard.md shows go: docs/dashboard/ when asked for
    (WIPRIG_DOCS_PICTURES=1), the test's own folder otherwise."""
    return DOCS if os.environ.get("WIPRIG_DOCS_PICTURES") == "1" else tmp_path


@pytest.fixture(scope="module")
def holder() -> Iterator[Holder]:
    """What holds a slow tab's main thread (rig.dashboard.probe.Holder); it outlives the browser."""
    with Holder() as h:
        yield h


@pytest.fixture(scope="module")
def browser(holder: Holder) -> Iterator[Any]:
    if not CHROMIUM.exists():
        pytest.skip(f"no {CHROMIUM}: scripts/install-system-deps installs Debian's chromium")
    with open_browser() as b:
        yield b


# -- checks -------------------------------------------------------------------------------------


def steady(lags: list[float]) -> float:
    """The page's lag past its start: the median of the second half of the readings. A tab's first
    updates on a loaded machine (BokehJS starting, the first layout of every plot) can leave it
    seconds behind, once; a tab that falls behind is further behind at every reading, so its
    second half is its worst."""
    return statistics.median(lags[len(lags) // 2 :])


def check_values(shown: dict[str, list[float]], truth: Callable[[float], dict[str, float]]) -> int:
    """Every row the page shows has the rig's tilt, heading and speed at its time; returns the rows."""
    for i, t in enumerate(shown["t"]):
        v = truth(t)
        assert shown["alpha"][i] == pytest.approx(v["alpha"] * DEG, abs=1e-9), f"tilt at {t}"
        assert shown["theta"][i] == pytest.approx(v["theta"] * DEG, abs=1e-9), f"heading at {t}"
        assert shown["v"][i] == pytest.approx(v["v"], abs=1e-12), f"speed at {t}"
    return len(shown["t"])


def recorded_events(folder: Path) -> dict[str, list]:
    """A record's events as an event log's columns."""
    events = [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines()]
    return {
        "t": [e["time"] for e in events],
        "source": [e["source"] for e in events],
        "name": [e["name"] for e in events],
    }


def logged_events(log: dict[str, list], until: float, after: float = -math.inf) -> Counter[tuple[str, str]]:
    """How often each (source, name) of the kinds marked on the plots occurs after `after` and
    before `until`: a live page may join after the run's start, and the controller's last words
    come after the rig stopped publishing."""
    rows = zip(log["t"], log["source"], log["name"], strict=True)
    return Counter((s, n) for t, s, n in rows if after < t < until and kind({"name": n}) in MARKED)


def log_starts(shown: dict[str, list], recorded: dict[str, list]) -> float:
    """How far back a live page's event log reaches: the dashboard keeps the newest LOG_LENGTH
    events it received (of every kind) and the page shows the newest LOG_ROWS of those it logs.
    A loaded machine's run whose controller went stale a hundred times records some 1300 events
    (each episode disarms and arms both drives), and the oldest fall off: past the newest
    LOG_LENGTH of the record (what was received is a part of it, so the page's kept events reach
    back at least as far) and past the oldest row of a full log. -inf while every event is kept."""
    kept = recorded["t"][-LOG_LENGTH] if len(recorded["t"]) > LOG_LENGTH else -math.inf
    return max(kept, min(shown["t"]) if len(shown["t"]) >= LOG_ROWS else -math.inf)


def record_rows(folder: Path) -> Callable[[float], dict[str, float]]:
    """The record's plant row at a time (its step grid, within half a step)."""
    plant = RunReader(folder).plant.read(["time", "alpha", "theta", "v"])

    def at(t: float) -> dict[str, float]:
        i = int(np.argmin(np.abs(plant["time"] - t)))
        assert abs(plant["time"][i] - t) < 5e-4, f"no record row at {t}"
        return {k: float(plant[k][i]) for k in ("alpha", "theta", "v")}

    return at


def summary_without_wall_clock(folder: Path) -> dict[str, Any]:
    return {k: v for k, v in json.loads((folder / "summary.json").read_text()).items() if k not in WALL_CLOCK}


# -- live ---------------------------------------------------------------------------------------


def test_a_real_time_run_live(browser, processes, tmp_path):
    """Simulated time advances, the plots and the robot show the plant's own values, the fault
    is logged and marked, the page does not fall behind the rig, and the end is shown."""
    zport, rig_id = free_port(), f"live{os.getpid()}"
    page = PageProbe(browser, dashboard(processes, "--connect", f"tcp/127.0.0.1:{zport}"))
    run = rig(processes, rig_id, zport, tmp_path / "run", "--mode", "realtime", "--duration", "9",
              "--fault", "bus_off:t=2+0.3")  # fmt: skip
    telemetry = PlantFeed(zport, rig_id)
    try:
        page.wait(lambda: page.sim_time() > 1.5, message="the page shows the run")
        first = page.sim_time()
        lags = measure_lag(page, telemetry, 4.0)
        assert page.sim_time() > first + 2.0, "simulated time advances on the page"
        page.wait(lambda: page.sim_time() > 4.0)
        page.screenshot(tmp_path / "live-realtime.png")

        log = page.data("event-log")
        logged = {(n, d.split(" ")[0]) for n, d in zip(log["name"], log["details"], strict=True)}
        assert {("fault_start", "fault=bus_off:t=2.0+0.3"), ("fault_end", "fault=bus_off:t=2.0+0.3")} <= logged
        assert "stale_input" in log["name"], "the controller's stale input is logged"
        faults = page.data("fault-windows")
        assert (faults["start"], faults["end"]) == ([pytest.approx(2.0)], [pytest.approx(2.3)]), "shaded on the plots"
        assert any(abs(t - 2.0) < 1e-6 for t in page.data("event-marks")["t"]), "marked on the time axis"

        shown = page.data("plant")
        since = telemetry.plant[0][0]  # the test's subscriber joined after the dashboard
        seen = {c: [x for x, t in zip(v, shown["t"], strict=True) if t >= since] for c, v in shown.items()}
        assert check_values(seen, telemetry.at) > 100, "the plots show the telemetry's own samples"
        robot = page.data("robot-side")
        assert robot["alpha"][0] == pytest.approx(telemetry.at(robot["t"][0])["alpha"], abs=1e-12), "the picture's tilt"
        assert page.data("commanded")["t"], "the commanded torques are drawn"
        assert page.status()["controller"] in ("armed", "stale input", "safe")
        assert re.fullmatch(r"p99 \d+ µs", page.status()["lateness"]), "the last second's lateness p99"

        assert run.finish() == 0
        page.wait(lambda: page.rigs().get(rig_id) == "ended", timeout=10, message="the rig's end is shown")
        assert page.status()["rig"] == "ended"
        check_values(shown, record_rows(tmp_path / "run"))
        # Which trips a bus-off causes depends on timing in real time (a controller whose input went
        # stale first may disarm the drives itself): the page logs what the rig's record says.
        # The rig publishes without waiting (congestion control DROP): on a loaded machine an event
        # can be dropped on the way, and the status line then counts it (a gap in the events' seq).
        shown_log, recorded_log = page.data("event-log"), recorded_events(tmp_path / "run")
        since = log_starts(shown_log, recorded_log)
        shown, recorded = logged_events(shown_log, 9.0, since), logged_events(recorded_log, 9.0, since)
        missing = recorded - shown
        assert not shown - recorded, "the page logs only what the record has"
        assert missing.total() <= int(page.status().get("events lost", "0")), (missing, page.status())
    finally:
        telemetry.close()
    print(f"\nlive, real time: page behind the rig by {1000 * steady(lags):.0f} ms past its start, "
          f"max {1000 * max(lags):.0f} ms over {len(lags)} readings (load {os.getloadavg()[0]:.1f})")  # fmt: skip
    assert steady(lags) < LAG_BOUND, f"behind the rig by {lags}"
    assert page.errors == [], "no errors in the browser's console"


def test_lockstep_at_full_rate_changes_nothing_whoever_watches(browser, holder, processes, tmp_path, pictures):
    """A lockstep run publishes several times faster than real time: a page keeps up, a slow tab
    (its main thread held 95 % of the time: PageProbe.hold) and a tab closed mid-run slow neither
    it nor the run, whose record is the same, to the byte, as that of the same run with no
    dashboard."""
    zport, rig_id = free_port(), f"lock{os.getpid()}"
    url = dashboard(processes, "--connect", f"tcp/127.0.0.1:{zport}")
    page, slow = PageProbe(browser, url), PageProbe(browser, url)
    slow.hold(holder, busy=0.95)
    args = ("--duration", "30", "--seed", "7", "--fault", "bus_off:t=10+0.3", "--fault", "push:force=60:t=15+0.2")
    run = rig(processes, rig_id, zport, tmp_path / "watched", *args)
    telemetry = PlantFeed(zport, rig_id)
    try:
        page.wait(lambda: page.sim_time() > 2.0)
        t0, w0 = telemetry.latest(), time.monotonic()
        lags = measure_lag(page, telemetry, 5.0, realtime=False, until=20.0)  # the run's last 10 s for what follows
        rtf = (telemetry.latest() - t0) / (time.monotonic() - w0)
        lags = [lag / rtf for lag in lags]
        assert run.proc.poll() is None, f"the rig ended before the readings did: {lags}"
        slow.wait(lambda: slow.sim_time() > 0, timeout=60, message="the slow tab is served too")  # a few s here
        PageProbe(browser, url).page.close()  # a tab opened and closed mid-run
        alone = rig(processes, f"alone{os.getpid()}", free_port(), tmp_path / "alone", *args)  # the same, unwatched
        page.set("window", 30)  # the whole run, the drive-off and both faults, in docs/dashboard.md's picture
        page.wait(lambda: page.x_range()[1] - page.x_range()[0] == pytest.approx(30), timeout=10,
                  message="the window widens")  # fmt: skip
        assert run.finish() == 0
        page.wait(lambda: page.status()["rig"] == "ended", timeout=10)
        page.screenshot(pictures / "live.png")
        assert page.rigs()[rig_id] == "ended" and page.data("rigs")["scenario"] == ["default"]
    finally:
        telemetry.close()
    print(f"\nlive, lockstep at x{rtf:.1f} real time: page behind by {1000 * steady(lags):.0f} ms past its start, "
          f"max {1000 * max(lags):.0f} ms over {len(lags)} readings (load {os.getloadavg()[0]:.1f})")  # fmt: skip
    assert steady(lags) < LAG_BOUND, f"behind the rig by {lags}"

    assert alone.finish() == 0
    assert (tmp_path / "watched/plant.csv").read_bytes() == (tmp_path / "alone/plant.csv").read_bytes()
    assert summary_without_wall_clock(tmp_path / "watched") == summary_without_wall_clock(tmp_path / "alone")
    assert page.errors == [] and slow.errors == []


def test_two_rigs_are_listed_and_a_rig_that_starts_again_is_followed(browser, processes, tmp_path):
    """Both rigs in the list; the one that ends is shown ended, the other running; the same rig
    id started again is running again, on the same page, from its new run's start."""
    port_a, port_b = free_port(), free_port()
    a, b = f"a{os.getpid()}", f"b{os.getpid()}"
    page = PageProbe(
        browser, dashboard(processes, "--connect", f"tcp/127.0.0.1:{port_a}", "--connect", f"tcp/127.0.0.1:{port_b}")
    )
    run_a = rig(processes, a, port_a, tmp_path / "a1", "--mode", "realtime", "--duration", "10")
    rig(processes, b, port_b, tmp_path / "b", "--mode", "realtime", "--duration", "25")  # runs on past a's end
    page.wait(lambda: page.rigs() == {a: "running", b: "running"}, message=f"both rigs listed: {page.rigs()}")
    page.page.get_by_text(a, exact=True).click()  # pick rig a in the list
    # a may be near its end already when b has started on a loaded machine: shown, running or ended
    page.wait(lambda: page.status()["rig"] in ("running", "ended") and page.sim_time() > 2.5)
    page.screenshot(tmp_path / "two-rigs.png")
    assert run_a.finish() == 0
    page.wait(lambda: page.rigs() == {a: "ended", b: "running"}, timeout=10, message=f"a ended: {page.rigs()}")
    ended_at = page.sim_time()

    run_a2 = rig(processes, a, port_a, tmp_path / "a2", "--mode", "realtime", "--duration", "4")
    page.wait(lambda: page.rigs()[a] == "running", timeout=15, message="the new run of rig a is seen")
    page.wait(lambda: 0 < page.sim_time() < ended_at - 1, timeout=15, message="and shown from its start")

    # The controller's internals, live (controller/<name>): a plot of each field it publishes, the
    # values those its record holds.
    page.page.get_by_text("controller internals").click()
    assert run_a2.finish() == 0
    page.wait(lambda: page.rigs()[a] == "ended", timeout=10, message="the new run's end is shown")
    check_internals(page, tmp_path / "a2")
    assert page.errors == []


# -- replay -------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def record(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("record") / "run"
    args = ["run", "--quiet", "--no-telemetry", "--duration", "12", "--fault", "bus_off:t=2+0.3", "--out", str(folder)]
    r = subprocess.run([sys.executable, "-m", "rig.cli", *args], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return folder


def test_a_record_replayed(browser, processes, record, pictures):
    """At replay time T the page shows the record's values at T, the picture included; play moves on."""
    page = PageProbe(browser, dashboard(processes, "--replay", str(record)))
    truth = record_rows(record)
    for T, faults, controller in ((2.1, "bus_off:t=2.0+0.3", "stale input"), (6.0, "none", "armed")):
        page.set("replay-time", T)
        # The status line and the plots are separate sources: wait for both (each update sends what changed).
        at_t = lambda T=T: page.sim_time() == T and page.data("plant")["t"][-1:] == [pytest.approx(T)]  # noqa: E731
        page.wait(at_t, message=f"the page, its status line and its plots, at {T} s")
        shown = page.data("plant")
        assert check_values(shown, truth) > 100
        robot = page.data("robot-side")
        assert robot["t"][0] == pytest.approx(T) and robot["alpha"][0] == pytest.approx(truth(T)["alpha"], abs=1e-12)
        status = page.status()
        assert (status["faults"], status["controller"]) == (faults, controller)
    assert "fault_start" in page.data("event-log")["name"]
    assert min(page.data("bus")["load"]) == 0.0, "the bus load falls to nothing while the bus is off"
    page.screenshot(pictures / "replay.png")

    # Play from 1 s: the 12 s record then plays for 11 wall seconds, whatever the machine's speed
    # (play is paced by the wall clock), and both counts below are taken while it moves.
    page.set("replay-time", 1.0)
    page.wait(lambda: page.sim_time() == 1.0, message="the page at 1 s")
    page.page.get_by_text("play / ").click()
    # rig.dashboard.template's script: while playing, fewer style recalculations an update with it
    with_script = style_recalcs_per_update(page, 2.0)
    page.page.evaluate(UNPATCH)
    without = style_recalcs_per_update(page, 2.0)
    print(f"\nstyle recalculations an update, replay playing: {with_script:.1f} with the script, {without:.1f} without")
    assert with_script < without / 4, (with_script, without)
    page.wait(lambda: page.sim_time() > 7.0, timeout=10, message="play moves the replay on")
    page.page.get_by_text("play / ").click()

    # The controller's internals (controller.csv): a plot of each field, showing the record's values up to T.
    page.page.get_by_text("controller internals").click()
    page.set("replay-time", 6.0)
    check_internals(page, record, until=6.0)
    assert page.errors == []


def check_internals(page: PageProbe, folder: Path, until: float | None = None) -> None:
    """The internals tab draws a plot of each field of the record's controller.csv, and its source
    holds the record's values (up to `until` [s], if given: its newest row is the record's last by then)."""
    record = RunReader(folder)
    name, recorded = record.summary["controller"]["name"], record.controller.read()
    fields = sorted(c for c in recorded if c != "time")
    source = f"controller/{name}"
    newest = None if until is None else recorded["time"][recorded["time"] <= until + 1e-9][-1]

    def there() -> bool:
        t = page.data(source)["t"] if page.drawn_plots("internal-") else []
        return bool(t) and (newest is None or t[-1] == pytest.approx(newest, abs=1e-9))

    page.wait(there, message=f"the internals tab draws its plots (at {until} s)")
    assert page.drawn_plots("internal-") == [f"internal-{name}-{f}" for f in fields]
    shown = page.data(source)
    rows = {round(t, 9): i for i, t in enumerate(recorded["time"])}
    assert len(shown["t"]) > 50
    for k, t in enumerate(shown["t"]):
        assert round(t, 9) in rows, f"the page's internals at {t} s, a time of no row of {folder}/controller.csv"
        i = rows[round(t, 9)]
        assert {f: shown[f][k] for f in fields} == pytest.approx({f: recorded[f][i] for f in fields}, abs=1e-9), t


UNPATCH = """() => {
    for (const [module, name, method] of [["core/dom", "InlineStyleSheet", "_update"],
                                          ["models/renderers/glyph_renderer", "GlyphRendererView", "update_position"]]) {
        const proto = Bokeh.require(module)[name].prototype
        proto[method] = proto[method].unpatched
    }
}"""  # rig.dashboard.template's script undone: BokehJS as it comes


def style_recalcs_per_update(page: PageProbe, seconds: float) -> float:
    """How often the tab recomputed its styles per update it was sent, over `seconds` (Chromium's
    `Performance` metrics: a count, whatever the machine's speed)."""
    cdp = page.page.context.new_cdp_session(page.page)
    try:
        cdp.send("Performance.enable")
        metric = "RecalcStyleCount"

        def count() -> float:
            return next(m["value"] for m in cdp.send("Performance.getMetrics")["metrics"] if m["name"] == metric)

        before, updates = count(), page.updates()
        time.sleep(seconds)
        return (count() - before) / max(page.updates() - updates, 1)
    finally:
        cdp.detach()


# -- what a page holds, and bad input -------------------------------------------------------------


def test_a_tick_held_for_the_browser_is_made_up_when_it_acknowledges():
    """Flow control: an update waits until the browser has applied the one before; a tick that
    found it unapplied is made up as the acknowledgement comes, not a whole tick later."""
    doc = Document()
    page = Page(doc, dict, "here", replay=False)

    def made_up() -> list[NextTickCallback]:
        return [c for c in doc.session_callbacks if isinstance(c, NextTickCallback)]

    page.tick()
    assert page.ticks.data["sent"] == [1]
    page.tick()  # update 1 not acknowledged yet: nothing goes
    assert page.ticks.data["sent"] == [1] and not made_up()
    page.ticks.tags = [1]  # the browser's acknowledgement (ACK_JS)
    (tick,) = made_up()
    tick.callback()  # as the server's loop runs it, once (it then leaves the document)
    assert page.ticks.data["sent"] == [2] and not made_up()
    page.ticks.tags = [2]  # acknowledged before the next tick: nothing to make up
    assert not made_up()


def test_events_lost_on_the_way_are_counted_and_shown():
    """Gaps in the events' seq (the rig publishes without waiting: an event can be dropped), and
    the events before the first that came (a run's count from 0: published before the
    dashboard's subscription reached the rig), are counted, shown on the status line, and start
    again from nothing with the rig's next run."""
    from rig.dashboard.live import RigFeed
    from rig.dashboard.status import status_items

    feed = RigFeed("gaps")
    for seq in (4, 5, 7, 10):  # 0 to 3 came before the subscription; 6, 8 and 9 did not come
        feed.on_sample("events", json.dumps({"t": seq / 10, "seq": seq, "source": "rig", "name": "x"}).encode())
    assert feed.events_lost == 7 and len(feed.events.upto(10.0)) == 4
    assert ("events lost", "7") in [item[:2] for item in status_items(feed.status(1.0), "running")]
    feed.on_sample("events", json.dumps({"t": 0.0, "seq": 0, "source": "rig", "name": "run_start"}).encode())
    assert feed.events_lost == 0, "the same rig started again"
    assert "events lost" not in [item[0] for item in status_items(feed.status(0.0), "running")]


def test_an_hour_of_telemetry_holds_no_more_than_a_window():
    """An hour of a rig's telemetry at its full rate through a feed and a page (no browser: the
    page's own sources): every buffer stays at its capacity, every source at about a window."""
    from rig.dashboard.feed import CAPACITY
    from rig.dashboard.live import RigFeed

    feed = RigFeed("hour")
    page = Page(Document(), lambda: {"hour": feed}, "test", replay=False)
    seq = {"plant": 0, "controller/lqr": 0, "events": 0}

    def send(key: str, t: float, **fields: Any) -> None:
        feed.on_sample(key, json.dumps({"t": t, "seq": seq[key], **fields}).encode())
        seq[key] += 1

    for second in range(3600):
        for k in range(100):
            t = second + k / 100
            send("plant", t, values={"alpha": 0.01, "theta": t / 100, "v": 0.5, "x": t, "y": 0.0, "tau_L": 0.1,
                                     "tau_R": 0.1, "friction_use": 0.0, "phi_L": t, "phi_R": t})  # fmt: skip
            if k % 2 == 0:
                send("controller/lqr", t, values={"e_v": 0.0, "tau_L": 0.1, "tau_R": 0.1})
        send("events", second + 0.5, source="plant", name="slip_start", details={})
        if second % 10 == 0:
            page._update(10.0)
    assert feed.plant.rows == 360_000 and feed.plant.latest()["t"] == pytest.approx(3599.99)
    assert feed.plant.read()[1]["t"].size == CAPACITY
    assert len(feed.events.upto(math.inf)) == 1000
    assert len(page.plots.sources["plant"].data["t"]) <= 1.1 * 100 * 10, "a window of rows"
    assert len(page.log.data["t"]) == 200


def test_a_lane_never_lowers_its_rollover():
    """BokehJS does not shorten a typed-array column longer than a stream's rollover: a rollover
    lowered by one (the rate wobbling around 100 Hz) left the browser's newest row stale for good
    (docs/dashboard.md). Here the rate falls from 101 to under 100 Hz while a lane streams: the
    rollover it streams with stays where it was, and the source keeps a window's rows."""
    from bokeh.document.events import ColumnsStreamedEvent
    from bokeh.models import ColumnDataSource

    from rig.dashboard.buffers import Rolling
    from rig.dashboard.plots import Lane

    doc, source = Document(), ColumnDataSource({"t": np.empty(0), "x": np.empty(0)})
    doc.add_root(source)
    rollovers: list[int] = []
    doc.on_change(lambda e: rollovers.append(e.rollover) if isinstance(e, ColumnsStreamedEvent) else None)
    lane, buffer, t = Lane(source, dict), Rolling(["t", "x"], 10_000), 0.0
    for tick in range(400):  # ten rows a tick, as the page's 100 ms ticks get them at 100 Hz
        for _ in range(10):
            t += 1 / 101 if tick < 150 else 1 / 99
            buffer.append({"t": t, "x": t})
        lane.show(buffer, t, 10.0, fresh=tick == 0)
    from_rate_now = rollover(math.ceil(buffer.rate() * 10.0))
    assert from_rate_now < rollovers[0], "the rate fell far enough to lower a rollover taken from it"
    assert rollovers == sorted(rollovers) and len(source.data["t"]) == rollovers[-1] >= 10.0 * 99


def test_the_top_view_frames_the_path_and_seldom_moves():
    """The top view's frame holds the path and the robot, at equal scales, and is kept while they
    fit it well (an auto-ranged view gets new tick labels, so a new layout, at every update): a
    robot driving off at 1 m/s for 40 s, its path over a window, reframed a few times."""
    from bokeh.models import ColumnDataSource

    from rig.dashboard.robot import ASPECT, RobotPicture
    from rig.dashboard.signals import RunSetup

    robot, setup, frames = RobotPicture(ColumnDataSource({"x": [], "y": []})), RunSetup(), []
    xr, yr = robot.top_view.x_range, robot.top_view.y_range
    for tick in range(400):  # ten updates a second
        x = tick / 10
        path = (max(x - 10.0, 0.0), x, -0.01 * x, 0.0)
        robot.show({"t": x, "x": x, "y": -0.01 * x}, setup, path)
        assert xr.start < path[0] and path[1] < xr.end and yr.start < path[2] and path[3] < yr.end, tick
        assert (xr.end - xr.start) / (yr.end - yr.start) == pytest.approx(ASPECT), "equal scales"
        frames.append((xr.start, xr.end, yr.start, yr.end))
    assert 1 < len(set(frames)) <= 10, "reframed as the robot drives off, not at every update"


def test_the_time_plots_frame_what_they_show_and_seldom_move():
    """Each time plot's y range is set by the server (the browser's auto-ranging gives new tick
    labels, so a new layout, at nearly every update): over 40 s at ten updates a second, of a tilt
    that rings down, a heading that ramps and a bus load that steps, every plot's range holds what
    its lines show over the window, friction's holds 0 and 1 (sliding), and each plot is
    reframed a few times, not at every update."""
    from rig.dashboard.buffers import Rolling
    from rig.dashboard.plots import PLOTS, TimePlots, lines_of, source_of
    from rig.dashboard.signals import BUS_COLUMNS, PLANT_COLUMNS, RunSetup

    plots, window = TimePlots(RunSetup), 10.0
    plant, bus = Rolling(PLANT_COLUMNS, 60_000), Rolling(BUS_COLUMNS, 1_000)
    commanded = Rolling(("t", "tau_L", "tau_R"), 60_000)  # the controller's own, larger than delivered
    frames: dict[str, set[tuple[float, float]]] = {plot.name: set() for plot in PLOTS}
    rng = np.random.default_rng(7)
    for tick in range(400):
        for i in range(10):  # 100 Hz
            t = tick / 10 + i / 100
            alpha = 0.1 * math.exp(-t / 8) * math.cos(3 * t) + 1e-4 * rng.standard_normal()
            row = dict.fromkeys(PLANT_COLUMNS, 0.0) | {"t": t, "alpha": alpha, "theta": 0.05 * t, "v": 0.5,
                                                       "tau_L": 2 * alpha, "tau_R": -2 * alpha, "friction_use": 0.1}  # fmt: skip
            plant.append(row)
            commanded.append({"t": t, "tau_L": 3 * alpha, "tau_R": -3 * alpha})
        bus.append({"t": tick / 10, "load": 0.3 if tick % 50 < 25 else 0.1, "errors": 0})
        t_end = tick / 10 + 0.09
        plots.plant.show(plant, t_end, window, fresh=tick == 0)
        plots.bus.show(bus, t_end, window, fresh=tick == 0)
        plots.commanded.show(commanded, t_end, window, fresh=tick == 0)
        plots.frame_y(t_end, window)
        shown = {name: getattr(plots, name).shown(t_end, window) for name in ("plant", "bus", "commanded")}
        for plot in PLOTS:
            y = plots.y_ranges[plot.name]
            for line in lines_of(plot):
                values = shown[source_of(plot, line)][line.column]
                if np.isfinite(values).any():
                    assert y.start <= np.nanmin(values) and np.nanmax(values) <= y.end, (plot.name, line, tick)
            assert y.end - y.start >= plot.min_span, plot.name
            frames[plot.name].add((y.start, y.end))
    friction = plots.y_ranges["friction"]
    assert friction.start <= 0.0 and friction.end >= 1.0
    assert all(len(frames[name]) >= 2 for name in ("tilt", "heading")), frames  # ringing down, ramping
    assert all(len(f) <= 12 for f in frames.values()), f"reframed a few times, not at every update: {frames}"


def test_a_frame_is_round_holds_its_data_and_leaves_room_ahead():
    """rig.dashboard.frames: a new frame's size is 1, 2 or 5 times a power of ten at or above the
    span over USE; data that left through one side gets room on that side; a single value, or
    data that is not a number, never makes a frame of no size or an error."""
    from rig.dashboard.frames import USE, frame, keeps

    for lo, hi, min_span in ((0.0, 0.3, 1.0), (-3.2, 7.9, 0.0), (1e-4, 3e-4, 0.0), (2.0, 2.0, 0.0)):
        start, end = frame(lo, hi, min_span)
        size = end - start
        assert start <= lo and hi <= end and size > 0, (lo, hi, start, end)
        mantissa = size / 10 ** math.floor(math.log10(size))
        assert any(mantissa == pytest.approx(m) for m in (1, 2, 5)), size
        if hi > lo:
            assert max(hi - lo, min_span) / USE <= size * (1 + 1e-9), "at least the span over USE"
            assert keeps(lo, hi, start, end, min_span), "a new frame keeps its own data"
    up = frame(5.0, 9.0, old=(0.0, 8.0))  # a ramp left through the top: the room is above it
    assert up[1] - 9.0 > 5.0 - up[0]
    down = frame(-9.0, -5.0, old=(-8.0, 0.0))
    assert -9.0 - down[0] > down[1] - (-5.0)
    assert not keeps(0.0, 0.1, -10.0, 10.0), "data shrunk to a small part of its frame (under FILL of it)"
    assert keeps(math.nan, 1.0, 0.0, 0.5), "data that is not a number keeps the frame"


def test_strips_and_marks_are_hidden_while_there_are_none():
    """An empty renderer costs a paint as a full one does: the fault strips and the event marks
    are drawn only while there is a fault window or a marked event to draw."""
    from rig.dashboard.plots import TimePlots
    from rig.dashboard.signals import RunSetup

    plots = TimePlots(RunSetup)
    events = (plots.axis.faults, plots.axis.marks)
    drawn = [r for f in plots.figures.values() for r in f.renderers if r.data_source in events]
    assert len(drawn) == 2 * len(plots.figures) and not any(r.visible for r in drawn)
    start = {"t": 0.0, "source": "rig", "name": "run_start", "details": {}}  # logged, not marked
    plots.axis.show_events([start], 3.0, 10.0)
    assert not any(r.visible for r in drawn)
    fault = {"t": 2.0, "source": "faults", "name": "fault_start", "details": {"fault": "bus_off"}}
    plots.axis.show_events([start, fault], 3.0, 10.0)
    assert all(r.visible for r in drawn), (plots.axis.faults.data, plots.axis.marks.data)
    plots.axis.show_events([start], 30.0, 10.0)  # a replay moved back before the fault
    assert not any(r.visible for r in drawn)


def test_bad_input_is_one_line_naming_it(record, tmp_path):
    def wiprig(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "rig.cli", "dashboard", *args], capture_output=True, text=True,
                              timeout=120)  # fmt: skip

    r = wiprig("--replay", str(tmp_path), "--port", str(free_port()))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and f"--replay {tmp_path}: not a run record" in r.stderr

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        r = wiprig("--replay", str(record), "--port", str(port))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and f"port {port} is in use" in r.stderr

    nobody = free_port()
    r = wiprig("--connect", f"tcp/127.0.0.1:{nobody}", "--connect-timeout", "1", "--port", str(free_port()))
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert f"nothing answered at tcp/127.0.0.1:{nobody} within 1 s" in r.stderr


def test_the_dashboard_bench_reads_the_lag_in_a_real_browser(browser):
    """`wiprig bench --dashboard --quick --json`: a real-time rig, a dashboard and a headless
    chromium, the lag read ten times a second, the page alone then beside a slow tab; its figures
    are consistent, the targets are there (whether the lag's pass is the machine's business), the
    browser's plant source is bounded and in time order past its rollover, no error was said."""
    r = bench_json("--dashboard")
    for lag in (r["lag"], r["lag_alone"], r["lag_beside_slow_tab"]):
        assert lag["readings"] >= 2, r  # ten a second on a quiet machine; each is a call into the browser
        assert lag["p50_s"] <= lag["p99_s"] <= lag["max_s"] and lag["p50_s"] < LAG_BOUND, r
    assert r["floor_s"] == 0.05 and r["lag_over_floor"] == pytest.approx(r["lag"]["p50_s"] / 0.05)
    assert [t["name"] for t in r["targets"]] == [
        "page behind the rig, p99 [s]",
        "the same, beside a slow tab, p99 [s]",
        "browser's plant rows, in order",
    ]
    assert r["plant_rows_in_order"] and r["plant_rows_held"] <= r["plant_rows_bound"], r
    assert r["rig_alone"]["seconds"] > 0 and r["memory_end"]["browser_heap_mb"] > 0
    assert r["browser_alone"]["updates_per_s"] > 0 and r["browser_alone"]["cpu_per_update_ms"] > 0, r
    beside = r["beside_slow_tab"]  # flow control: the slow tab gets fewer updates, the page is not held to its pace
    assert 0 < beside["slow_tab_updates_per_s"] < beside["page_updates_per_s"], r
    assert r["console_errors"] == []
