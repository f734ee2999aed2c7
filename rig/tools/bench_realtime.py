"""The bench's real-time figures (E, E0 and their variants), side by side in each repeat.

    E                 the default scenario paced to the wall clock at 1 kHz (LQR node in the rig's
                      process, telemetry as the scenario says): lateness and overruns
    E telemetry off   the same with rig.telemetry = false
    E no controller   the same with no controller and telemetry off: the rig's own step alone,
                      sampled by the step probe (rig.loop.step_probe) so that its longest steps
                      say what ran in them; beside "E telemetry off" it gives the controller
                      thread's share (it takes the GIL from the loop)
    E --rt            E with the real-time hygiene of rig.loop.hygiene (`[rig] realtime = {}`)
    E0                the same pacing with an empty step: the lateness the machine itself gives
                      (no figure of E can be better than this one measured beside it)
    E0 --rt           E0 under the same hygiene: what the machine grants, and what it changes

Each run reports its longest steps (duration, the loop thread's CPU time in them, what ran in
them when sampled), so that a stall is named by the bench instead of looked for. The variants
of a repeat run one after the other, so a busy machine moves them together; the ratio E/E0 is
the median of each repeat's ratio.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from typing import Any

from rig.loop.hygiene import RealtimeHygiene
from rig.loop.pacing import Lateness
from rig.scenario import RealtimeTable, load_scenario

TELEMETRY_OFF = "rig.telemetry=false"
FIGURES = ("p50_us", "p99_us", "max_us", "overruns", "steps")
LONGEST = 5  # longest steps kept per variant, over all its repeats

# key -> (label, overrides, controller or None for the scenario's, sample the steps)
RIG_RUNS: dict[str, tuple[str, list[str], str | None, bool]] = {
    "realtime": ("E rig", [], None, False),
    "realtime_no_telemetry": ("E telemetry off", [TELEMETRY_OFF], None, False),
    "realtime_no_controller": ("E no controller", [TELEMETRY_OFF], "external", True),
    "realtime_rt": ("E --rt", ["rig.realtime={}"], None, False),
}
FLOORS: dict[str, tuple[str, RealtimeTable | None]] = {
    "realtime_floor": ("E0 empty loop", None),
    "realtime_floor_rt": ("E0 empty loop --rt", RealtimeTable()),
}
LABELS = {key: entry[0] for key, entry in (*RIG_RUNS.items(), *FLOORS.items())}


def pacing_floor(seconds: float, step: float, hygiene: RealtimeTable | None = None) -> dict[str, Any]:
    """E's floor: the real-time loop's pacing (absolute deadlines, sleep then spin) with no work
    in the step, under `hygiene` if given. Its lateness is the machine's and the OS's, which no
    step can beat: a figure of E is only as good as this one measured beside it."""
    lateness = Lateness()
    with RealtimeHygiene(hygiene) as rt:
        pace = rt.pace
        anchor = time.perf_counter()
        for k in range(round(seconds / step)):
            deadline = anchor + k * step
            pace(deadline)
            late = time.perf_counter() - deadline
            lateness.values.append(late)
            lateness.overruns += late > step
    return {**lateness.summary(step), "hygiene": rt.report()}


def measure_realtime(
    seconds: float,
    repeats: int,
    rig_run: Callable[..., dict[str, Any]],
    add: Callable[[str, float], None],
    notes: list[str],
    log: Callable[[str], None],
) -> dict[str, Any]:
    """Every variant `repeats` times, interleaved; each figure goes to `add("<key>.<figure>")`.
    Returns the longest steps of each rig variant over its repeats and the last --rt hygiene
    report (what this machine granted and refused)."""
    longest: dict[str, list[dict[str, Any]]] = {key: [] for key in RIG_RUNS}
    hygiene: dict[str, Any] = {}
    step = 0.0
    for i in range(repeats):
        log(f"repeat {i + 1}/{repeats}: E real time ({', '.join(LABELS.values())}), {seconds:g} s each")
        p99: dict[str, float] = {}
        for key, (label, overrides, controller, sample) in RIG_RUNS.items():
            scenario = load_scenario("default", ['rig.mode="realtime"', f"rig.duration={seconds}", *overrides])
            step = scenario.rig.step
            summary = rig_run(scenario, must_stay_up=False, controller=controller, sample_steps=sample)
            if summary["metrics"]["fell"] and controller is None:
                notes.append(f"{label} repeat {i + 1}: the robot fell (lateness is still the loop's)")
            rt = summary["realtime"]
            for figure in FIGURES:
                add(f"{key}.{figure}", rt[figure])
            longest[key] += [{**e, "repeat": i + 1} for e in rt["step"]["longest"]]
            if rt["hygiene"]:
                hygiene["rig"] = rt["hygiene"]
            p99[key] = rt["p99_us"]
        for key, (_, settings) in FLOORS.items():
            floor = pacing_floor(seconds, step, settings)
            for figure in FIGURES:
                add(f"{key}.{figure}", floor[figure])
            if floor["hygiene"]:
                hygiene["floor"] = floor["hygiene"]
            p99[key] = floor["p99_us"]
        add("realtime_vs_floor", p99["realtime"] / max(p99["realtime_floor"], 1e-3))
        add("realtime_rt_vs_floor_rt", p99["realtime_rt"] / max(p99["realtime_floor_rt"], 1e-3))
        add("realtime_controller_share", p99["realtime_no_telemetry"] / max(p99["realtime_no_controller"], 1e-3))
    return {
        "longest": {k: sorted(v, key=lambda e: -e["duration_us"])[:LONGEST] for k, v in longest.items()},
        "hygiene": hygiene,
        "steps_expected": round(seconds / step),
    }


def realtime_results(runs: dict[str, list[float]], measured: dict[str, Any]) -> dict[str, Any]:
    """The `--json` entries of the real-time figures: per variant the medians, the worst run's
    overruns and (rig variants) the longest steps; and the side-by-side ratios."""
    out: dict[str, Any] = {}
    for key in LABELS:
        entry: dict[str, Any] = {f: statistics.median(runs[f"{key}.{f}"]) for f in FIGURES}
        entry["overruns_worst"] = max(runs[f"{key}.overruns"])
        entry["steps_expected"] = measured["steps_expected"]
        if key in RIG_RUNS:
            entry["longest"] = measured["longest"][key]
        out[key] = entry
    for ratio in ("realtime_vs_floor", "realtime_rt_vs_floor_rt", "realtime_controller_share"):
        out[ratio] = statistics.median(runs[ratio])
    out["realtime_hygiene"] = measured["hygiene"]
    return out


def realtime_targets(r: dict[str, Any]) -> list[dict[str, Any]]:
    """E's goals: absolute ones (which a loaded machine misses with E0 beside it saying so), and E
    against E0 measured beside it (within 1.2x in p99, no more overruns)."""
    rt, floor = r["realtime"], r["realtime_floor"]
    return [
        {"name": "E lateness p99 [us]", "value": rt["p99_us"], "target": "< 200", "pass": rt["p99_us"] < 200.0},
        {
            "name": "E overruns, worst run",
            "value": rt["overruns_worst"],
            "target": "== 0",
            "pass": rt["overruns_worst"] == 0,
        },
        {
            "name": "E0 floor: empty loop p99 [us]",
            "value": floor["p99_us"],
            "target": "< 200",
            "pass": floor["p99_us"] < 200.0,
        },
        {
            "name": "E0 floor: overruns, worst run",
            "value": floor["overruns_worst"],
            "target": "== 0",
            "pass": floor["overruns_worst"] == 0,
        },
        {
            "name": "E/E0 lateness p99",
            "value": r["realtime_vs_floor"],
            "target": "<= 1.2",
            "pass": r["realtime_vs_floor"] <= 1.2,
        },
        {
            "name": "E - E0 overruns (medians)",
            "value": rt["overruns"] - floor["overruns"],
            "target": "<= 0",
            "pass": rt["overruns"] <= floor["overruns"],
        },
    ]


def realtime_rows(row: Callable[[str, str, str], str]) -> list[str]:
    """The table's real-time rows, by `row(label, key, format)`."""
    lines = []
    for key, label in LABELS.items():
        lines += [
            row(f"{label} lateness p50 [us]", f"{key}.p50_us", "{:,.1f}"),
            row(f"{label} lateness p99 [us]", f"{key}.p99_us", "{:,.1f}"),
            row(f"{label} lateness max [us]", f"{key}.max_us", "{:,.1f}"),
            row(f"{label} overruns", f"{key}.overruns", "{:.0f}"),
        ]
    lines += [
        row("E/E0 lateness p99", "realtime_vs_floor", "{:.2f}"),
        row("E --rt / E0 --rt lateness p99", "realtime_rt_vs_floor_rt", "{:.2f}"),
        row("E telemetry off / no controller p99", "realtime_controller_share", "{:.2f}"),
    ]
    return lines


def longest_lines(r: dict[str, Any]) -> list[str]:
    """The longest steps of each rig variant, and what this machine granted to --rt."""
    lines = ["", "  longest real-time steps (all repeats; cpu: the loop thread's CPU time in the step):"]
    for key in RIG_RUNS:
        lines.append(f"    {LABELS[key]}:")
        for e in r[key]["longest"]:
            ran = "; ".join(f"{where} x{n}" for where, n in e["ran"].items()) or (
                "nothing sampled" if key == "realtime_no_controller" else "not sampled"
            )
            late = "-" if e["next_lateness_us"] is None else f"{e['next_lateness_us'] / 1000:.1f} ms"
            lines.append(
                f"      repeat {e['repeat']} step {e['step']:>6} (t {e['time']:.3f} s): {e['duration_us'] / 1000:6.1f} ms, "
                f"cpu {e['cpu_us'] / 1000:.1f} ms, next step late {late}: {ran}"
            )
    for where, report in r["realtime_hygiene"].items():
        refused = "; ".join(f"{k}: {v}" for k, v in report["refused"].items()) or "none"
        lines.append(f"  --rt ({where}): granted {', '.join(report['granted'])}; refused {refused}")
    return lines
