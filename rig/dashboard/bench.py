"""`wiprig bench --dashboard`: how far behind a real-time rig the dashboard's page is, in a real
browser, side by side with the page's own floor in the same run.

A real-time `wiprig run` (the default scenario, telemetry on its own loopback port) and a
`wiprig dashboard` connected to it are started as processes, as a user would start them; a
headless chromium (Playwright, rig.dashboard.probe) opens the page, and a Zenoh subscriber in
this process receives the same plant samples. Ten times a second the newest sample this process
has minus the newest the page has is one reading of the lag. The floor is what the page's design
allows at best: it is updated every TICK_MS, so a sample waits half a tick on average before it
is sent. Reported: the readings' median, p90 and maximum, the median over that floor, and the
target (the page within 250 ms of the rig, the median). The browser and the dashboard take CPU
from the rig: on a machine of two cores the figure says how the three share it.
"""

from __future__ import annotations

import os
import statistics
import tempfile
from contextlib import ExitStack
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rig.dashboard.page import TICK_MS
from rig.dashboard.probe import PageProbe, PlantFeed, WiprigProcess, browser, free_port, measure_lag
from rig.errors import BenchError
from rig.tools.bench import machine, target_lines

TARGET_S = 0.25  # the page within 250 ms of the rig (issue 16), the median of the readings


@dataclass(frozen=True)
class DashboardPlan:
    run_s: float  # the real-time run's length [s]
    settle_s: float  # readings start once the page shows this much of the run [s]
    measure_s: float  # readings are taken for this long [s]


# The run outlasts the readings by far (it is stopped once they are taken): a reading after the
# rig's end would count the time since its last sample as the page's lag.
DASHBOARD_FULL = DashboardPlan(run_s=120.0, settle_s=3.0, measure_s=30.0)
DASHBOARD_QUICK = DashboardPlan(run_s=60.0, settle_s=2.0, measure_s=3.0)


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
        processes.append(WiprigProcess("run", "--quiet", "--mode", "realtime", "--duration", str(plan.run_s),
                                       "--rig-id", rig_id, "--zenoh-listen", f"tcp/127.0.0.1:{zport}",
                                       "--out", str(Path(d) / "run")))  # fmt: skip
        processes[-1].wait_for("telemetry:")
        feed = PlantFeed(zport, rig_id)
        stack.callback(feed.close)
        page = PageProbe(stack.enter_context(browser()), f"http://127.0.0.1:{http}/")
        page.wait(lambda: page.sim_time() > plan.settle_s, timeout=60, message="the page shows the run")
        log(f"reading the lag for {plan.measure_s:g} s")
        lags = measure_lag(page, feed, plan.measure_s)
        out["console_errors"] = page.errors
        if processes[-1].proc.poll() is not None:
            raise BenchError(f"the rig ended before the readings did: make run_s longer than {plan.run_s:g} s")
    floor = TICK_MS / 1000 / 2
    median = statistics.median(lags)
    out |= {
        "readings": len(lags),
        "lag_median_s": median,
        "lag_p90_s": float(np.percentile(lags, 90)),
        "lag_max_s": max(lags),
        "floor_s": floor,
        "lag_over_floor": median / floor,
        "load_average_end": list(os.getloadavg()),
        "targets": [
            {
                "name": "page behind the rig, median",
                "value": median,
                "target": f"< {TARGET_S}",
                "pass": median < TARGET_S,
            }
        ],
    }
    return out


def dashboard_table(r: dict[str, Any]) -> str:
    """The figures a person reads, then the target."""
    lines = [
        f"machine: {r['machine']}",
        f"plan: {r['plan']}",
        "",
        f"  the page behind a real-time rig, {r['readings']} readings ten times a second:",
        f"  median {1000 * r['lag_median_s']:.0f} ms, p90 {1000 * r['lag_p90_s']:.0f} ms, max {1000 * r['lag_max_s']:.0f} ms",
        f"  floor (half the page's {TICK_MS} ms update period) {1000 * r['floor_s']:.0f} ms: median x{r['lag_over_floor']:.1f}",
        f"  load average at the end {r['load_average_end']}; browser console errors: {len(r['console_errors'])}",
    ]
    return "\n".join(lines + target_lines(r["targets"]))
