"""A real rig run seen over Zenoh by a plain eclipse-zenoh subscriber, directly and through a
router; and telemetry that changes nothing about the run, whoever listens or not."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import zenoh

from rig.loop.run import run_scenario
from rig.scenario import load_scenario
from rig.telemetry import TelemetryConfig

pytestmark = pytest.mark.xdist_group("zenoh")  # one worker for the real-time Zenoh process tests: one at a time

BASE_PORT = 27447  # away from the default 7447 and from tests/test_telemetry.py's range
WALL_CLOCK = {"wall_time", "real_time_factor", "started_utc", "folder", "telemetry"}


def plain_session(listen: list[str] = (), connect: list[str] = (), mode: str = "peer") -> zenoh.Session:
    """eclipse-zenoh itself, no project code: multicast scouting off, loopback only."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return zenoh.open(conf)


def collect(session: zenoh.Session, rig_id: str) -> list[tuple[str, dict]]:
    samples: list[tuple[str, dict]] = []
    session.declare_subscriber(
        f"wiprig/{rig_id}/**", lambda s: samples.append((str(s.key_expr), json.loads(s.payload.to_bytes())))
    )
    return samples


def wiprig_run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "rig.cli", "run", "--quiet", *args], capture_output=True, text=True, timeout=300
    )


def check_run_seen(samples: list[tuple[str, dict]], rig_id: str, duration: float) -> None:
    by_key: dict[str, list[dict]] = {}
    for key, payload in samples:
        by_key.setdefault(key.removeprefix(f"wiprig/{rig_id}/"), []).append(payload)
    plant = by_key["plant"]
    assert len(plant) == pytest.approx(100 * duration, rel=0.05), "100 Hz of simulated time"
    assert all(b["seq"] > a["seq"] and b["t"] > a["t"] for a, b in zip(plant, plant[1:])), "in order"
    assert {"alpha", "theta", "v", "F_lat", "friction_use"} <= plant[0]["values"].keys()
    assert {"tau_L", "tau_R", "F_dist_L"} <= by_key["inputs"][0]["values"].keys()
    bus = by_key["bus"]
    assert len(bus) >= duration and bus[-1]["final"] and 0.2 < bus[0]["load"] < 0.5 and bus[0]["frames"] > 1000
    assert len(by_key["timing"]) >= duration and by_key["timing"][0]["rtf"] > 0
    controller = by_key["controller/lqr"]
    assert len(controller) == pytest.approx(50 * duration, rel=0.05) and "e_theta" in controller[0]["values"]
    names = [e["name"] for e in by_key["events"]]
    assert names[0] == "run_start" and names[-1] == "run_end" and "armed" in names
    assert by_key["events"][0]["details"]["scenario"] == "default"


def test_a_plain_subscriber_in_another_process_sees_the_whole_run(plant_fmu2, tmp_path):
    port = BASE_PORT
    with plain_session(listen=[f"tcp/127.0.0.1:{port}"]) as sub:
        samples = collect(sub, "hil1")
        r = wiprig_run(
            "--duration",
            "3",
            "--out",
            str(tmp_path / "run"),
            "--rig-id",
            "hil1",
            "--zenoh-listen",
            f"tcp/127.0.0.1:{port + 1}",
            "--zenoh-connect",
            f"tcp/127.0.0.1:{port}",
        )
        assert r.returncode == 0, r.stderr
        time.sleep(0.5)
    assert f"tcp/127.0.0.1:{port + 1}" in r.stdout, "the endpoint used is printed"
    check_run_seen(samples, "hil1", 3.0)


ROUTER = textwrap.dedent("""
    import json, sys, time, zenoh
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([sys.argv[1]]))
    conf.insert_json5("connect/endpoints", json.dumps(sys.argv[2:]))
    with zenoh.open(conf):
        print("up", flush=True)
        time.sleep(600)
""")


def test_the_same_through_two_routers(plant_fmu2, tmp_path):
    """The lab layout of docs/telemetry.md: the rig a client of router A (the rig PC), the
    subscriber a client of router B (another machine), B connected to A; loopback stands in."""
    a_ep, b_ep = f"tcp/127.0.0.1:{BASE_PORT + 10}", f"tcp/127.0.0.1:{BASE_PORT + 11}"
    routers = [subprocess.Popen([sys.executable, "-c", ROUTER, a_ep], stdout=subprocess.PIPE, text=True)]
    try:
        assert routers[0].stdout.readline().strip() == "up"
        routers.append(subprocess.Popen([sys.executable, "-c", ROUTER, b_ep, a_ep], stdout=subprocess.PIPE, text=True))
        assert routers[1].stdout.readline().strip() == "up"
        config = tmp_path / "client.json5"
        config.write_text(
            json.dumps(
                {
                    "mode": "client",
                    "connect": {"endpoints": [a_ep]},
                    "listen": {"endpoints": []},
                    "scouting": {"multicast": {"enabled": False}},
                }
            )
        )
        with plain_session(connect=[b_ep], mode="client") as sub:
            samples = collect(sub, "hil2")
            time.sleep(0.5)
            r = wiprig_run(
                "--duration", "3", "--out", str(tmp_path / "run"), "--rig-id", "hil2", "--zenoh-config", str(config)
            )
            assert r.returncode == 0, r.stderr
            time.sleep(0.5)
        check_run_seen(samples, "hil2", 3.0)
    finally:
        for router in routers:
            router.kill()
            router.wait()


SLOW_SUBSCRIBER = textwrap.dedent("""
    import json, sys, time, zenoh
    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([sys.argv[1]]))
    with zenoh.open(conf) as s:
        s.declare_subscriber("wiprig/**", lambda sample: time.sleep(0.05))
        print("up", flush=True)
        time.sleep(600)
""")


def test_telemetry_changes_nothing_about_the_run(plant_fmu2, tmp_path):
    s = load_scenario("default", ["rig.duration=4", "rig.seed=3"])
    off = run_scenario(
        load_scenario("default", ["rig.duration=4", "rig.seed=3", "rig.telemetry=false"]),
        out=tmp_path / "off",
        report=False,
    )
    slow_ep = f"tcp/127.0.0.1:{BASE_PORT + 20}"
    slow = subprocess.Popen([sys.executable, "-c", SLOW_SUBSCRIBER, slow_ep], stdout=subprocess.PIPE, text=True)
    try:
        assert slow.stdout.readline().strip() == "up"
        configs = {
            "nobody": TelemetryConfig(listen=[f"tcp/127.0.0.1:{BASE_PORT + 21}"]),
            "slow-subscriber": TelemetryConfig(listen=[f"tcp/127.0.0.1:{BASE_PORT + 22}"], connect=[slow_ep]),
            "unreachable-router": TelemetryConfig(listen=[], connect=[f"tcp/127.0.0.1:{BASE_PORT + 23}"]),
        }
        results = {
            name: run_scenario(s, out=tmp_path / name, telemetry=cfg, report=False) for name, cfg in configs.items()
        }
    finally:
        slow.kill()
        slow.wait()
    base = {k: v for k, v in off.summary.items() if k not in WALL_CLOCK}
    for name, r in results.items():
        assert {k: v for k, v in r.summary.items() if k not in WALL_CLOCK} == base, name
        assert (r.folder / "plant.csv").read_bytes() == (off.folder / "plant.csv").read_bytes(), name
        assert r.summary["telemetry"]["enabled"] and r.summary["telemetry"]["published"]["plant"] == pytest.approx(
            400, abs=1
        )


def test_no_default_sends_beyond_loopback():
    from rig.telemetry import config_endpoints, config_json

    resolved = config_json(TelemetryConfig())
    assert resolved["scouting"]["multicast"]["enabled"] is False
    assert config_endpoints(resolved) == ["tcp/127.0.0.1:7447"]
    assert (
        Path(__file__)
        .parent.joinpath("..", "rig", "scenario", "library", "default.toml")
        .resolve()
        .read_text()
        .count("telemetry = true")
        == 1
    )
