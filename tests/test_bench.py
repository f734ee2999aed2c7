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


@pytest.mark.parametrize("key", ["realtime_no_telemetry", "realtime_no_controller", "realtime_rt", "realtime_floor_rt"])
def test_realtime_variants_and_their_longest_steps(bench, key):
    """Each variant measured like E; the rig's variants list their longest steps, longest first,
    and the sampled one ("no controller") names what ran in them where its watcher saw it."""
    v = bench[key]
    assert v["steps"] == v["steps_expected"] == round(QUICK.realtime_s / 0.001)
    assert 0 <= v["p50_us"] <= v["p99_us"] <= v["max_us"] and 0 <= v["overruns"] <= v["overruns_worst"]
    if key.endswith("floor_rt"):
        return
    longest = v["longest"]
    assert 0 < len(longest) <= 5
    assert [e["duration_us"] for e in longest] == sorted((e["duration_us"] for e in longest), reverse=True)
    for e in longest:
        assert 0 <= e["step"] < v["steps"] and e["repeat"] in range(1, QUICK.repeats + 1)
        assert e["duration_us"] > 0 and e["cpu_us"] >= 0 and isinstance(e["ran"], dict)
        assert key == "realtime_no_controller" or not e["ran"], "only that variant is sampled"


def test_rt_reports_what_the_machine_granted(bench):
    for report in bench["realtime_hygiene"].values():
        assert set(report["granted"]) | set(report["refused"]) >= {"priority", "affinity", "lock_memory", "freeze_gc"}
        assert not set(report["granted"]) & set(report["refused"])
    assert {"rig", "floor"} == set(bench["realtime_hygiene"])
    for ratio in ("realtime_vs_floor", "realtime_rt_vs_floor_rt", "realtime_controller_share"):
        assert positive(bench[ratio]), ratio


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
    assert len(names) == 12 and len(set(names)) == 12
    for t in bench["targets"]:
        assert t["pass"] in (True, False, None) and isinstance(t["target"], str)
        assert (t["pass"] is None) == (t["value"] is None), t


def test_the_realtime_section_alone(plant_fmu2):
    """`wiprig bench --realtime`: E and E0 and their variants only, with E's targets."""
    r = bench_json("--realtime", "--repeats", "1", "--realtime-seconds", "0.5")
    assert "rig_rtf" not in r and "scale" not in r
    assert r["realtime"]["steps"] == r["realtime_floor_rt"]["steps"] == 500
    assert r["spread"]["realtime.p99_us"]["runs"] == 1
    names = [t["name"] for t in r["targets"]]
    assert len(names) == 6 and all(n.startswith("E") for n in names)
