"""`wiprig bench --dashboard`: how far behind a real-time rig the dashboard's page is, in a real
browser, whether a slow or a closed tab beside it changes that or the rig's timing, and what
the page holds in memory, side by side in one run.

A real-time `wiprig run` (the default scenario, telemetry on its own loopback port) and a
`wiprig dashboard` connected to it are started as processes, as a user would start them; a
headless chromium (Playwright, rig.dashboard.probe) opens the page, and a Zenoh subscriber in
this process receives the same plant samples and the rig's `timing`. Ten times a second the
rig's time now (its newest sample, plus the wall time since it came) minus the newest sample
the page's plots hold is one reading of the lag. The readings come in two halves: the page
alone, then beside a second tab about 20 times slower (its main thread held 95 % of the time
by a request answered late: a tab on a slow or busy machine, `PageProbe.hold`, which unlike
Chromium's CPU throttling takes no CPU from this machine) once a third tab was opened and
closed. Reported: the lag's p50, p99 and maximum in each half and over all; the rig's
real-time factor and lateness p99 (its `timing`) in each half; how many updates the page
alone got a second and the CPU its tab took per update (the browser's renderer processes' CPU
time: what the page costs, whatever else the machine runs, docs/dashboard.md); the page's JavaScript heap
and the dashboard's resident memory at the start and the end of the readings, and how many
rows the browser's copy of the plant source holds at the end (and that they are in time
order: the page's stall after rollover, docs/dashboard.md).

The targets (issue 16): the page within 250 ms of the rig at the p99 of the readings, in both
halves; the browser's plant source at most a window of rows (`plots.rollover`). The floor beside the
lag is what the page's design allows at best: it is updated every TICK_MS, so a sample waits
half a tick on average before it is sent. The browser and the dashboard take CPU from the rig:
on a machine of two cores the figures say how the three share it.
"""

from __future__ import annotations

import math
import os
import statistics
import tempfile
import time
from contextlib import ExitStack
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rig.dashboard.page import DEFAULT_WINDOW, TICK_MS
from rig.dashboard.plots import rollover
from rig.dashboard.probe import (
    Holder,
    PageProbe,
    PlantFeed,
    WiprigProcess,
    browser,
    free_port,
    measure_lag,
    renderer_cpu_s,
)
from rig.errors import BenchError
from rig.tools.bench import machine, target_lines

TARGET_S = 0.25  # the page within 250 ms of the rig (issue 16), at the p99 of the readings
SLOW_TAB_BUSY = 0.95  # the second half's other tab has its main thread held this much of the time: 20x slower
SLOW_TAB = f"beside a tab {1 / (1 - SLOW_TAB_BUSY):.0f}x slower"


@dataclass(frozen=True)
class DashboardPlan:
    run_s: float  # the real-time run's length [s]
    settle_s: float  # readings start once the page shows this much of the run [s]
    measure_s: float  # readings are taken for this long [s], half with the page alone


# The run outlasts the readings by far (it is stopped once they are taken, so its length costs
# nothing): a reading after the rig's end would count the time since its last sample as the
# page's lag. Before the readings come the start-up of the rig, the dashboard and the browser and
# up to CATCH_UP_S of waiting (on a loaded machine, 60 s of run were too few for a quick bench).
# The readings go past the page's rollover (a window: 10 s) even when quick.
DASHBOARD_FULL = DashboardPlan(run_s=300.0, settle_s=3.0, measure_s=70.0)
DASHBOARD_QUICK = DashboardPlan(run_s=300.0, settle_s=2.0, measure_s=12.0)


def rss_mb(pid: int) -> float:
    """A process's resident memory [MB] (Linux's /proc, as the rig's own hosts are)."""
    status = Path(f"/proc/{pid}/status").read_text()
    kb = next(line.split()[1] for line in status.splitlines() if line.startswith("VmRSS:"))
    return int(kb) / 1000


def lag_figures(lags: list[float]) -> dict[str, float]:
    if not lags:
        raise BenchError("no reading of the lag was taken: the page or the rig did not answer")
    return {
        "readings": len(lags),
        "p50_s": statistics.median(lags),
        "p99_s": float(np.percentile(lags, 99)),
        "max_s": max(lags),
        "over_target": sum(lag > TARGET_S for lag in lags) / len(lags),
    }


def rig_timing(timing: list[dict[str, Any]]) -> dict[str, float | None]:
    """The rig's own figures over some of its `timing` messages (one a simulated second)."""
    rtf = [m["rtf"] for m in timing if m.get("rtf") is not None]
    p99 = [m["lateness_p99_us"] for m in timing if m.get("lateness_p99_us") is not None]
    return {
        "seconds": len(timing),
        "rtf_min": min(rtf, default=None),
        "lateness_p99_us_median": statistics.median(p99) if p99 else None,
        "lateness_p99_us_max": max(p99, default=None),
    }


CATCH_UP_S = 30.0  # how long the readings wait for the page to catch up before they are taken anyway [s]


def catch_up(page: PageProbe, feed: PlantFeed, timeout: float = CATCH_UP_S) -> float | None:
    """Wait until the page is within TARGET_S of the rig for 0.4 s of readings in a row; the wall
    seconds that took, or None when it had not after `timeout`. A tab that opens (the page's own,
    or another one in this browser, drawing on this machine's CPU where a reader's would use their
    own) makes the page fall behind for a few seconds; the readings are of the page following the
    rig, so they wait for that, but not forever: on a loaded machine the page may never get within
    the target, and then the readings (which say so) are the answer, not an error."""
    start = time.monotonic()
    deadline = start + timeout
    while max(measure_lag(page, feed, 0.4) or [math.inf]) >= TARGET_S:
        if time.monotonic() > deadline:
            return None
    return time.monotonic() - start


def run_dashboard_bench(plan: DashboardPlan, log: Any = lambda m: None) -> dict[str, Any]:
    """The `--json` object of `wiprig bench --dashboard`."""
    out: dict[str, Any] = {"plan": asdict(plan), "machine": machine()}
    zport, http, rig_id = free_port(), free_port(), f"bench{os.getpid()}"
    with tempfile.TemporaryDirectory(prefix="wiprig-bench-dashboard-") as d, ExitStack() as stack:
        log(f"dashboard on 127.0.0.1:{http}, a real-time rig of {plan.run_s:g} s on tcp/127.0.0.1:{zport}")
        processes: list[WiprigProcess] = []
        stack.callback(lambda: [p.stop() for p in reversed(processes)])
        processes.append(WiprigProcess("dashboard", "--port", str(http), "--connect", f"tcp/127.0.0.1:{zport}",
                                       "--connect-timeout", "60"))  # fmt: skip
        processes[-1].wait_for("dashboard: http")
        server = processes[-1].proc.pid
        processes.append(WiprigProcess("run", "--quiet", "--mode", "realtime", "--duration", str(plan.run_s),
                                       "--rig-id", rig_id, "--zenoh-listen", f"tcp/127.0.0.1:{zport}",
                                       "--out", str(Path(d) / "run")))  # fmt: skip
        processes[-1].wait_for("telemetry:")
        feed = PlantFeed(zport, rig_id)
        stack.callback(feed.close)
        holder = stack.enter_context(Holder())  # closed after the browser: the slow tab is held to its end
        b = stack.enter_context(browser())
        url = f"http://127.0.0.1:{http}/"
        page = PageProbe(b, url)
        page.wait(lambda: page.sim_time() > plan.settle_s, timeout=60, message="the page shows the run")
        caught_up = {"page_opened_s": catch_up(page, feed)}
        memory_start = {"browser_heap_mb": page.heap_bytes() / 1e6, "server_rss_mb": rss_mb(server)}

        log(f"reading the lag for {plan.measure_s / 2:g} s, the page alone")
        first, cpu, updates = len(feed.timing), renderer_cpu_s(b), page.updates()
        alone = measure_lag(page, feed, plan.measure_s / 2)
        timing_alone = feed.timing[first:]
        cpu, updates = renderer_cpu_s(b) - cpu, page.updates() - updates
        PageProbe(b, url).page.close()  # a tab opened and closed
        slow = PageProbe(b, url)
        slow.hold(holder, SLOW_TAB_BUSY)
        caught_up["slow_tab_opened_s"] = catch_up(page, feed)
        log(f"reading the lag for {plan.measure_s / 2:g} s, {SLOW_TAB}")
        first, cpu_beside, slow_updates, page_updates = (
            len(feed.timing),
            renderer_cpu_s(b),
            slow.updates(),
            page.updates(),
        )
        beside = measure_lag(page, feed, plan.measure_s / 2)
        timing_beside = feed.timing[first:]
        cpu_beside, slow_updates = renderer_cpu_s(b) - cpu_beside, slow.updates() - slow_updates
        page_updates = page.updates() - page_updates

        shown = page.data("plant")["t"]
        memory_end = {"browser_heap_mb": page.heap_bytes() / 1e6, "server_rss_mb": rss_mb(server)}
        out["console_errors"] = page.errors + slow.errors
        if processes[-1].proc.poll() is not None:
            raise BenchError(f"the rig ended before the readings did: make run_s longer than {plan.run_s:g} s")
        rate = (len(feed.plant) - 1) / (feed.plant[-1][0] - feed.plant[0][0])
    # a window of rows as the page's Lane keeps it (rig.dashboard.plots.rollover), and one for the rate's rounding
    held_bound = rollover(math.ceil(DEFAULT_WINDOW * rate)) + 1
    ordered = bool(np.all(np.diff(shown) > 0))
    lag = lag_figures(alone + beside)
    lag_beside = lag_figures(beside)
    out |= {
        "lag": lag,
        "lag_alone": lag_figures(alone),
        "lag_beside_slow_tab": lag_beside,
        "floor_s": TICK_MS / 1000 / 2,
        "lag_over_floor": lag["p50_s"] / (TICK_MS / 1000 / 2),
        "browser_alone": {
            "updates_per_s": updates / (plan.measure_s / 2),
            "cpu_per_update_ms": 1000 * cpu / updates if updates else None,
            "cpu_share": cpu / (plan.measure_s / 2),
        },
        "beside_slow_tab": {
            "page_updates_per_s": page_updates / (plan.measure_s / 2),
            "slow_tab_updates_per_s": slow_updates / (plan.measure_s / 2),
            "renderers_cpu_share": cpu_beside / (plan.measure_s / 2),
        },
        "caught_up_after": caught_up,
        "rig_alone": rig_timing(timing_alone),
        "rig_beside_slow_tab": rig_timing(timing_beside),
        "memory_start": memory_start,
        "memory_end": memory_end,
        "plant_rows_held": len(shown),
        "plant_rows_bound": held_bound,
        "plant_rows_in_order": ordered,
        "load_average_end": list(os.getloadavg()),
        "targets": [
            {"name": "page behind the rig, p99 [s]", "value": lag["p99_s"], "target": f"< {TARGET_S}",
             "pass": lag["p99_s"] < TARGET_S},
            {"name": "the same, beside a slow tab, p99 [s]", "value": lag_beside["p99_s"], "target": f"< {TARGET_S}",
             "pass": lag_beside["p99_s"] < TARGET_S},
            {"name": "browser's plant rows, in order", "value": len(shown), "target": f"<= {held_bound}",
             "pass": ordered and len(shown) <= held_bound},
        ],
    }  # fmt: skip
    return out


def dashboard_table(r: dict[str, Any]) -> str:
    """The figures a person reads, then the targets."""

    def lag_line(name: str, f: dict[str, float]) -> str:
        return (
            f"  {name:<34} p50 {1000 * f['p50_s']:5.0f} ms  p99 {1000 * f['p99_s']:5.0f} ms  "
            f"max {1000 * f['max_s']:5.0f} ms  over {1000 * TARGET_S:.0f} ms: {100 * f['over_target']:4.1f} % "
            f"of {f['readings']}"
        )

    def rig_line(name: str, t: dict[str, Any]) -> str:
        if not t["seconds"]:
            return f"  {name:<34} no timing message"
        return (
            f"  {name:<34} real-time factor min {t['rtf_min']:.3f}, lateness p99 median "
            f"{t['lateness_p99_us_median']:.0f} µs, max {t['lateness_p99_us_max']:.0f} µs over {t['seconds']} s"
        )

    def browser_line(b: dict[str, Any]) -> str:
        per_update = "-" if b["cpu_per_update_ms"] is None else f"{b['cpu_per_update_ms']:.0f} ms"
        return (
            f"  the page alone: {b['updates_per_s']:.1f} updates a second (of {1000 / TICK_MS:g}), "
            f"the tab's CPU {per_update} an update, {100 * b['cpu_share']:.0f} % of a core"
        )

    def slow_line(b: dict[str, Any]) -> str:
        return (
            f"  beside the slow tab: the page got {b['page_updates_per_s']:.1f} updates a second, the slow tab "
            f"{b['slow_tab_updates_per_s']:.1f}; both tabs' CPU {100 * b['renderers_cpu_share']:.0f} % of a core"
        )

    def caught_line(c: dict[str, float | None]) -> str:
        def after(s: float | None) -> str:
            return f"not in {CATCH_UP_S:g} s" if s is None else f"{s:.1f} s"

        return (
            f"  within {1000 * TARGET_S:.0f} ms of the rig before the readings: {after(c['page_opened_s'])} "
            f"after the page opened, {after(c['slow_tab_opened_s'])} after the slow tab did"
        )

    m0, m1 = r["memory_start"], r["memory_end"]
    memory = (
        f"  memory: browser heap {m0['browser_heap_mb']:.1f} -> {m1['browser_heap_mb']:.1f} MB, "
        f"dashboard RSS {m0['server_rss_mb']:.1f} -> {m1['server_rss_mb']:.1f} MB"
    )
    held = (
        f"  the browser's plant source: {r['plant_rows_held']} rows (bound {r['plant_rows_bound']}), "
        f"in time order: {r['plant_rows_in_order']}"
    )
    lines = [
        f"machine: {r['machine']}",
        f"plan: {r['plan']}",
        "",
        "  the page behind a real-time rig, read ten times a second:",
        lag_line("all readings", r["lag"]),
        lag_line("the page alone", r["lag_alone"]),
        lag_line(SLOW_TAB, r["lag_beside_slow_tab"]),
        f"  floor (half the page's {TICK_MS} ms update period) {1000 * r['floor_s']:.0f} ms: p50 x{r['lag_over_floor']:.1f}",
        browser_line(r["browser_alone"]),
        slow_line(r["beside_slow_tab"]),
        caught_line(r["caught_up_after"]),
        "  the rig (its timing key):",
        rig_line("while the page is alone", r["rig_alone"]),
        rig_line("beside the slow tab", r["rig_beside_slow_tab"]),
        memory,
        held,
        f"  load average at the end {r['load_average_end']}; browser console errors: {len(r['console_errors'])}",
    ]
    return "\n".join(lines + target_lines(r["targets"]))
