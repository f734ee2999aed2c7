"""`wiprig bench --quick --json` end to end, in its own process: every figure is there, typed
and sane. Wall-clock thresholds are the bench's job (`--check`), not this test's: a busy CI
machine must not fail it."""

from __future__ import annotations

import math

import pytest
from bench_run import bench_json

from rig.tools.bench import QUICK, SWEEP_RATES

pytestmark = pytest.mark.xdist_group("bench")  # one worker: the module's ~100 s bench fixture is measured once

RATES = (
    "bare_steps_per_s",
    "peer_rtf",
    "rig_rtf",
    "rig_vs_peer",
    "rig_vs_floor",
    "rig_virtual_rtf",
    "rig_virtual_vs_peer",
    "rig_virtual_vs_floor",
    "bus_floor_rtf",
    "bus_floor_vs_peer",
    "bus_floor_inproc_rtf",
    "bus_floor_inproc_vs_peer",
)


@pytest.fixture(scope="module")
def bench(plant_fmu2) -> dict:
    return bench_json()


def positive(x: object) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0


def test_rates_and_ratios_are_positive(bench):
    for key in (*RATES, "rig_call_wall_s", "rig_call_cpu_s"):
        assert positive(bench[key]), (key, bench[key])
    assert bench["rig_vs_peer"] == pytest.approx(bench["spread"]["rig_vs_peer"]["median"])
    for key in RATES:
        s = bench["spread"][key]
        assert s["runs"] == QUICK.repeats and s["min"] <= s["median"] <= s["max"], (key, s)


def test_the_floor_moves_the_rigs_cyclic_frames(bench):
    """C0 is a floor of C because it carries C's own traffic: every cyclic frame C's run put on the
    bus (all but the few event frames of arming, a handful per run), received at the other end."""
    rig, floor = bench["rig_frames"], bench["bus_floor_frames"]
    assert 0.99 * rig <= floor <= rig, (floor, rig)


def test_c_and_c0_move_the_same_frames_on_either_bus(bench):
    """C and C0 are measured on the rig's inproc bus and on python-can's virtual: the same work."""
    assert bench["rig_virtual_frames"] == bench["rig_frames"]
    assert bench["bus_floor_inproc_frames"] == bench["bus_floor_frames"]


def test_telemetry_is_measured_or_skipped_with_a_reason(bench):
    if bench["rig_telemetry_rtf"] is None:
        assert bench["telemetry_ratio"] is None
        assert any("telemetry not available" in n for n in bench["notes"]), bench["notes"]
    else:
        assert positive(bench["rig_telemetry_rtf"]) and positive(bench["telemetry_ratio"])
        assert positive(bench["telemetry_samples"])


def test_realtime_figures(bench):
    rt = bench["realtime"]
    assert rt["steps"] == rt["steps_expected"] == round(QUICK.realtime_s / 0.001)
    assert 0 <= rt["p50_us"] <= rt["p99_us"] <= rt["max_us"]
    assert isinstance(rt["overruns_worst"], int) and 0 <= rt["overruns"] <= rt["overruns_worst"] <= rt["steps"]
    assert isinstance(rt["telemetry"], bool)
    floor = bench["realtime_floor"]
    assert floor["steps"] == rt["steps_expected"]
    assert 0 <= floor["p50_us"] <= floor["p99_us"] <= floor["max_us"]
    assert isinstance(floor["overruns_worst"], int) and 0 <= floor["overruns"] <= floor["overruns_worst"]


def test_scale_has_increasing_durations_and_real_figures(bench):
    scale = bench["scale"]
    assert [e["sim_s"] for e in scale] == list(QUICK.scale_s)
    for e in scale:
        assert positive(e["wall_s"]) and positive(e["call_s"]) and positive(e["peak_rss_mb"]), e
        assert e["wall_s"] <= e["call_s"]


def test_bus_load_increases_with_control_rate(bench):
    loads = [bench["bus_load"][str(r)] for r in SWEEP_RATES]
    assert all(0 < x < 100 for x in loads), loads
    assert loads == sorted(loads) and len(set(loads)) == len(loads), loads


def test_machine_and_targets(bench):
    m = bench["machine"]
    assert m["cores"] >= 1 and m["python"].count(".") == 2 and m["fmpy"] and m["python_can"]
    names = [t["name"] for t in bench["targets"]]
    assert len(names) == 10 and len(set(names)) == 10
    for t in bench["targets"]:
        assert t["pass"] in (True, False, None) and isinstance(t["target"], str)
        assert (t["pass"] is None) == (t["value"] is None), t
