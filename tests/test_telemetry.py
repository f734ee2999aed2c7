"""Telemetry over real Zenoh sessions on loopback: a rig process, a plain-Zenoh subscriber process, a router.

The publisher is a small script around rig.telemetry.Telemetry playing a
synthetic 2 s run in real time (1 kHz plant calls, decimated to 100 Hz). The
subscribers and the router are scripts that use the eclipse-zenoh API only,
so what they see is what any Zenoh client would. Every session has multicast
scouting off and explicit loopback endpoints; ports are in 17447+ (the next
free one is taken, so a running rig or a parallel test run does not clash).

Measured costs are printed (run with -s to see them); the asserts only check
that nothing blocks (medians well under a millisecond) and nothing raises.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any, Self

import pytest

jsonschema = pytest.importorskip("jsonschema")

from rig.telemetry import (
    NullTelemetry,
    Telemetry,
    TelemetryConfig,
    config_endpoints,
    config_json,
    endpoint_is_loopback,
    resolve_endpoint,
)

pytestmark = pytest.mark.xdist_group("zenoh")  # one worker for the real-time Zenoh process tests: one at a time

ROOT = Path(__file__).resolve().parents[1]
SCHEMAS = ROOT / "docs" / "telemetry-schema"
SCENARIO = 'name = "telemetry-test"\ndescription = "synthetic run"\n\n[rig]\nmode = "lockstep"\nduration = 2.0\n'
RUN_STEPS = 2000  # 2 s at 1 kHz
PLANT_RATE = 100.0
CONTROLLER_EVERY = 5  # 200 Hz controller samples
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "RUST_LOG": os.environ.get("RUST_LOG", "error")}

# -- the processes ----------------------------------------------------------------------------

PUBLISHER = textwrap.dedent(
    r"""
    import json, math, statistics, sys, time
    from rig.telemetry import Telemetry, TelemetryConfig

    a = json.loads(sys.argv[1])
    tel = Telemetry.open(TelemetryConfig(**a["cfg"]), a["rig"], a["scenario"])
    print("ENDPOINTS " + json.dumps(tel.endpoints), flush=True)
    deadline = time.monotonic() + a["wait"]
    while not all(tel.matching(k) for k in ("plant", "inputs", "bus", "timing", "events")):
        if time.monotonic() > deadline:
            print("NO SUBSCRIBER", flush=True)
            tel.close()
            sys.exit(3)
        time.sleep(0.02)
    time.sleep(0.3)  # let the liveliness subscriber and the query side settle too

    tel.event(0.0, "rig", "run_start", mode="lockstep")
    costs = []
    t_wall0 = time.perf_counter()
    for i in range(a["steps"]):
        t = i * 0.001
        delay = t_wall0 + t - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        y = {"alpha": 0.01 * math.sin(t), "theta": 0.1 * t, "x": t, "v": 0.5, "fallen": False,
             **{f"out{k}": k * t for k in range(20)}}
        c0 = time.perf_counter_ns()
        tel.plant(t, y)
        costs.append(time.perf_counter_ns() - c0)
        tel.inputs(t, {"tau_L": 0.1, "tau_R": -0.1, "tau_dist_pitch": math.sin(t)})
        if i % a["controller_every"] == 0:
            tel.controller(t, "lqr", {"u_L": 0.1, "u_R": -0.1, "x_hat_alpha": 0.01, "nan_here": float("nan")})
        if i == 500:
            tel.event(t, "plant", "slip_start", F_lat=12.5)
        if i == 1000:
            tel.bus(t, {"load": 0.21, "frames": 2600, "errors": 0, "period_s": 1.0,
                        "ids": {0x009: {"frames": 200, "errors": 0}, 0x18FF50E5: {"frames": 10, "errors": 0}}})
            tel.timing(t, {"rtf": 1.0, "lateness_us": 12.0, "lateness_max_us": 80.0, "overruns": 0})
    t_end = a["steps"] * 0.001
    tel.bus(t_end, {"load": 0.2, "frames": 5200, "errors": 1, "ids": {"0x009": {"frames": 400, "errors": 1}}}, final=True)
    tel.timing(t_end, {"rtf": 1.0, "lateness_us": None, "lateness_max_us": 95.0, "overruns": 0})
    time.sleep(a.get("linger", 0.3))  # the subscriber's scenario query may still be on its way
    tel.close(t_end, status="completed")
    tel.close()  # idempotent
    costs.sort()
    print("STATS " + json.dumps({"plant_calls": len(costs), "median_ns": costs[len(costs) // 2],
                                 "p99_ns": costs[int(len(costs) * 0.99)], "max_ns": costs[-1],
                                 "published": dict(tel.published), "errors": dict(tel.errors),
                                 "last_error": tel.last_error}), flush=True)
    """
)

# Plain eclipse-zenoh: no code of the rig.
PLAIN_SUBSCRIBER = textwrap.dedent(
    r"""
    import json, sys, threading, time
    import zenoh

    a = json.loads(sys.argv[1])
    rig = a["rig"]
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(a["mode"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps(a["connect"]))

    samples, alive = [], []
    run_start, run_end, gone = threading.Event(), threading.Event(), threading.Event()

    def on_sample(s):
        rec = {"key": str(s.key_expr), "encoding": str(s.encoding), "kind": str(s.kind),
               "payload": s.payload.to_string(), "wall": time.monotonic()}
        samples.append(rec)
        if rec["key"] == f"wiprig/{rig}/events":
            name = json.loads(rec["payload"]).get("name")
            (run_start if name == "run_start" else run_end if name == "run_end" else threading.Event()).set()

    def on_alive(s):
        alive.append({"key": str(s.key_expr), "kind": str(s.kind), "wall": time.monotonic()})
        if s.kind == zenoh.SampleKind.DELETE:
            gone.set()

    def query(selector):
        out = []
        for reply in session.get(selector, timeout=5.0):
            if reply.ok is not None:
                out.append({"key": str(reply.ok.key_expr), "encoding": str(reply.ok.encoding),
                            "payload": reply.ok.payload.to_string()})
        return out

    result = {}
    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(f"wiprig/{rig}/**", on_sample)
        tok = session.liveliness().declare_subscriber(f"wiprig/{rig}/alive", on_alive, history=True)
        print("READY", flush=True)
        result["saw_run_start"] = run_start.wait(a["timeout"])
        if result["saw_run_start"]:
            result["scenario"] = query(f"wiprig/{rig}/scenario")
            result["scenario_json"] = query(f"wiprig/{rig}/scenario?format=json")
        result["saw_run_end"] = run_end.wait(a["timeout"])
        result["saw_token_gone"] = gone.wait(a["timeout"])
        time.sleep(0.2)
    result["samples"] = list(samples)
    result["alive"] = list(alive)
    with open(a["out"], "w") as f:
        json.dump(result, f)
    """
)

# Plain eclipse-zenoh subscriber that takes 50 ms over every sample (blocking Zenoh's receive task).
SLOW_SUBSCRIBER = textwrap.dedent(
    r"""
    import json, sys, time
    import zenoh

    a = json.loads(sys.argv[1])
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps(a["connect"]))
    n = 0

    def slow(sample):
        global n
        n += 1
        time.sleep(0.05)
        with open(a["out"], "w") as f:
            f.write(str(n))

    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(a["key"], slow)
        print("READY", flush=True)
        time.sleep(a["timeout"])
    """
)

# A Zenoh router made with the eclipse-zenoh API (no zenohd on PyPI or in Debian).
ROUTER = textwrap.dedent(
    r"""
    import json, sys, time
    import zenoh

    a = json.loads(sys.argv[1])
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([a["listen"]]))
    conf.insert_json5("connect/endpoints", "[]")
    with zenoh.open(conf) as session:
        print("READY " + str(session.zid()), flush=True)
        sys.stdin.read()  # until the test closes our stdin
    """
)


def _spawn(script: str, args: dict[str, Any], stdin: Any = subprocess.DEVNULL) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-c", script, json.dumps(args)],
        cwd=ROOT,
        env=ENV,
        text=True,
        stdin=stdin,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def _line(proc: subprocess.Popen[str], prefix: str, timeout: float = 20.0) -> str:
    """The rest of the first stdout line starting with prefix (the process must print it within timeout)."""
    deadline = time.monotonic() + timeout
    assert proc.stdout is not None
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        if line.startswith(prefix):
            return line[len(prefix) :].strip()
    proc.kill()
    out, err = proc.communicate(timeout=5)
    pytest.fail(f"no {prefix!r} line from the process; stdout: {out[-2000:]} stderr: {err[-4000:]}")


def _stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.kill()
    if proc.stdin is not None and proc.stdin.closed:
        proc.stdin = None
    proc.communicate(timeout=10)


def _free(port: int) -> str:
    return resolve_endpoint(f"tcp/127.0.0.1:{port}")


@pytest.fixture(scope="module")
def schemas() -> dict[str, Any]:
    out = {}
    for path in SCHEMAS.glob("*.schema.json"):
        schema = json.loads(path.read_text())
        jsonschema.Draft202012Validator.check_schema(schema)
        out[path.name.removesuffix(".schema.json")] = jsonschema.Draft202012Validator(schema)
    assert set(out) == {"plant", "inputs", "bus", "timing", "events", "controller"}
    return out


# -- the synthetic run, checked from a plain subscriber ---------------------------------------


def _run(
    tmp_path: Path, rig: str, pub_cfg: dict[str, Any], sub_connect: list[str] | None, sub_mode: str = "peer"
) -> tuple[dict[str, Any], dict[str, Any], list[str]]:
    """Start the publisher, then the plain subscriber; returns (subscriber result, publisher stats, endpoints)."""
    out = tmp_path / f"{rig}.json"
    pub = _spawn(
        PUBLISHER,
        {
            "cfg": pub_cfg,
            "rig": rig,
            "scenario": SCENARIO,
            "wait": 30,
            "steps": RUN_STEPS,
            "controller_every": CONTROLLER_EVERY,
        },
    )
    sub = None
    try:
        endpoints = json.loads(_line(pub, "ENDPOINTS "))
        connect = sub_connect if sub_connect is not None else endpoints
        sub = _spawn(
            PLAIN_SUBSCRIBER, {"connect": connect, "mode": sub_mode, "rig": rig, "out": str(out), "timeout": 30}
        )
        _line(sub, "READY")
        stats = json.loads(_line(pub, "STATS ", timeout=60))
        sub.wait(timeout=60)
        assert pub.wait(timeout=30) == 0, pub.stderr.read() if pub.stderr else ""
        assert sub.returncode == 0, sub.stderr.read() if sub.stderr else ""
    finally:
        _stop(pub)
        if sub is not None:
            _stop(sub)
    return json.loads(out.read_text()), stats, endpoints


def _check_run(result: dict[str, Any], stats: dict[str, Any], rig: str, schemas: dict[str, Any]) -> None:
    prefix = f"wiprig/{rig}/"
    by_key: dict[str, list[dict[str, Any]]] = {}
    for rec in result["samples"]:
        assert rec["encoding"] == "application/json", rec
        assert rec["kind"] == "SampleKind.PUT" or rec["kind"].endswith("PUT"), rec
        assert rec["key"].startswith(prefix), rec
        by_key.setdefault(rec["key"][len(prefix) :], []).append(json.loads(rec["payload"]))
    assert set(by_key) == {"plant", "inputs", "bus", "timing", "events", "controller/lqr"}, sorted(by_key)

    for key, msgs in by_key.items():
        validator = schemas[key.split("/")[0]]
        for m in msgs:
            errors = sorted(validator.iter_errors(m), key=str)
            assert not errors, f"{key}: {m}: {errors[0].message}"
        seqs = [m["seq"] for m in msgs]
        ts = [m["t"] for m in msgs]
        assert seqs == sorted(set(seqs)), f"{key}: seq not strictly increasing: {seqs[:20]}"
        assert ts == sorted(ts), f"{key}: t going back"
        if key != "events":  # several events may share a time
            assert len(set(ts)) == len(ts), f"{key}: repeated t"

    expected = RUN_STEPS * 0.001 * PLANT_RATE  # 200 samples in the 2 s
    for key in ("plant", "inputs"):
        n = len(by_key[key])
        assert abs(n - expected) <= 0.05 * expected, f"{key}: {n} samples, expected {expected:.0f} +/- 5 %"
        dts = [b["t"] - a["t"] for a, b in zip(by_key[key], by_key[key][1:])]
        assert statistics.median(dts) == pytest.approx(1 / PLANT_RATE, rel=1e-6)
        assert by_key[key][0]["seq"] == 0
    plant = by_key["plant"]
    assert set(plant[0]["values"]) >= {"alpha", "theta", "x", "v", "fallen"}
    n_ctrl = len(by_key["controller/lqr"])
    assert abs(n_ctrl - RUN_STEPS / CONTROLLER_EVERY) <= 0.05 * RUN_STEPS / CONTROLLER_EVERY
    assert by_key["controller/lqr"][0]["values"]["nan_here"] is None  # NaN sent as null
    assert [m["final"] for m in by_key["bus"]] == [False, True]
    assert set(by_key["bus"][0]["ids"]) == {"0x009", "0x18FF50E5"}
    assert len(by_key["timing"]) == 2

    names = [m["name"] for m in by_key["events"]]
    assert names[0] == "run_start" and names[-1] == "run_end", names
    assert names.count("run_end") == 1 and "slip_start" in names
    for m in by_key["events"]:
        if m["name"] in ("run_start", "run_end"):
            assert m["details"]["scenario"] == "telemetry-test"
    assert by_key["events"][-1]["details"]["status"] == "completed"
    assert by_key["events"][-1]["t"] == pytest.approx(RUN_STEPS * 0.001)

    kinds = [a["kind"].rsplit(".", 1)[-1] for a in result["alive"]]
    assert kinds == ["PUT", "DELETE"], result["alive"]
    assert result["alive"][0]["key"] == f"wiprig/{rig}/alive"
    assert result["saw_run_start"] and result["saw_run_end"] and result["saw_token_gone"]

    assert len(result["scenario"]) == 1, result["scenario"]
    assert result["scenario"][0]["payload"] == SCENARIO
    assert result["scenario"][0]["encoding"] == "application/toml"
    assert json.loads(result["scenario_json"][0]["payload"])["name"] == "telemetry-test"

    assert stats["errors"] == {}, stats
    assert stats["median_ns"] < 500_000, stats  # well under a millisecond


def test_run_seen_by_plain_subscriber(tmp_path: Path, schemas: dict[str, Any]) -> None:
    """Peer to peer: the rig listens on loopback, a plain Zenoh peer connects to it."""
    listen = _free(17447)
    result, stats, endpoints = _run(tmp_path, "rig-p2p", {"listen": [listen]}, None)
    assert endpoints == [listen]
    _check_run(result, stats, "rig-p2p", schemas)
    print(
        f"\nplant() in a real-time loop with a subscriber: median {stats['median_ns'] / 1000:.1f} us, "
        f"p99 {stats['p99_ns'] / 1000:.1f} us, max {stats['max_ns'] / 1000:.1f} us over {stats['plant_calls']} calls "
        f"(1 in 10 publishes); published {stats['published']}"
    )


def test_run_through_a_router(tmp_path: Path, schemas: dict[str, Any]) -> None:
    """Publisher and subscriber connect only to a router process; neither listens, scouting off.

    Both are Zenoh clients: since Zenoh 1.9 a router does not relay between two
    peers of its own (south) region, which are expected to meet directly.
    """
    router_ep = _free(17460)
    router = _spawn(ROUTER, {"listen": router_ep}, stdin=subprocess.PIPE)
    try:
        _line(router, "READY")
        cfg = {"mode": "client", "listen": [], "connect": [router_ep], "gossip": False}
        result, stats, endpoints = _run(tmp_path, "rig-routed", cfg, [router_ep], sub_mode="client")
        assert endpoints == []
        _check_run(result, stats, "rig-routed", schemas)
    finally:
        if router.stdin:
            router.stdin.close()
        try:
            router.wait(timeout=10)
        finally:
            _stop(router)


# -- never blocking ---------------------------------------------------------------------------


def _values(n: int = 30) -> dict[str, float]:
    return {f"out_{k:03d}": 0.123456789 * k for k in range(n)}  # 30: about the plant's outputs, 700 bytes


def _time_plant(tel: Any, n: int = 10_000, n_values: int = 30) -> dict[str, float]:
    """Per-call cost of plant() over n calls, every one publishing (plant_rate_hz 0)."""
    values = _values(n_values)
    costs = []
    t0 = time.perf_counter()
    for i in range(n):
        c0 = time.perf_counter_ns()
        tel.plant(i * 0.001, values)
        costs.append(time.perf_counter_ns() - c0)
    total = time.perf_counter() - t0
    costs.sort()
    return {
        "median_us": costs[n // 2] / 1000,
        "p99_us": costs[int(n * 0.99)] / 1000,
        "max_us": costs[-1] / 1000,
        "total_s": total,
    }


def _report(label: str, m: dict[str, float]) -> None:
    print(
        f"\n{label:<38} median {m['median_us']:7.2f} us  p99 {m['p99_us']:8.2f} us  "
        f"max {m['max_us']:9.1f} us  total {m['total_s'] * 1000:7.1f} ms / 10 000"
    )


def _assert_not_blocking(m: dict[str, float], tel: Telemetry) -> None:
    assert m["median_us"] < 500, m  # well under the 1 ms step
    assert m["total_s"] < 10.0, m  # i.e. 1 ms a call on average at the very worst
    assert tel.errors == {}, (tel.errors, tel.last_error)


def test_null_telemetry_cost() -> None:
    tel = Telemetry.open(TelemetryConfig(enabled=False), "off", SCENARIO)
    assert isinstance(tel, NullTelemetry)
    m = _time_plant(tel)
    tel.event(0.0, "rig", "run_start")
    tel.inputs(0.0, {})
    tel.bus(0.0, {})
    tel.timing(0.0, {})
    tel.controller(0.0, "x", {})
    tel.close()
    tel.close()
    _report("NullTelemetry", m)


def test_no_subscriber_does_not_block() -> None:
    tel = Telemetry.open(TelemetryConfig(listen=[_free(17470)], plant_rate_hz=0), "rig-nosub", SCENARIO)
    try:
        m = _time_plant(tel)
        assert tel.published["plant"] == 10_000
        _assert_not_blocking(m, tel)
        _report("no subscriber (every call publishes)", m)
        decimated = Telemetry.open(TelemetryConfig(listen=[_free(17471)]), "rig-nosub-dec", SCENARIO)
        try:
            md = _time_plant(decimated)
            assert decimated.published["plant"] == 1000  # 10 s simulated at 100 Hz
            _report("no subscriber, decimated to 100 Hz", md)
        finally:
            decimated.close()
    finally:
        tel.close()


def test_slow_subscriber_does_not_block(tmp_path: Path) -> None:
    """A subscriber that sleeps 50 ms per sample: the queues fill, DROP drops, the rig does not wait."""
    tel = Telemetry.open(TelemetryConfig(listen=[_free(17475)], plant_rate_hz=0), "rig-slow", SCENARIO)
    count = tmp_path / "count"
    sub = _spawn(
        SLOW_SUBSCRIBER, {"connect": tel.endpoints, "key": "wiprig/rig-slow/plant", "out": str(count), "timeout": 60}
    )
    try:
        _line(sub, "READY")
        deadline = time.monotonic() + 20
        while not tel.matching("plant"):
            assert time.monotonic() < deadline, "the slow subscriber never matched"
            time.sleep(0.02)
        m = _time_plant(tel)
        _assert_not_blocking(m, tel)
        _report("subscriber sleeping 50 ms per sample", m)
        # 7 kB samples, 70 MB in all: far more than the socket buffers and Zenoh's queues hold
        heavy = _time_plant(tel, n_values=300)
        assert heavy["median_us"] < 2000 and tel.errors == {}, heavy
        _report("  the same with 300 values a sample", heavy)
        got = count.read_text() if count.exists() else "0"
        print(f"  (the slow subscriber had processed {got} of 20 000 samples by then)")
        tel.event(10.0, "rig", "fault", what="still publishing")
        assert tel.published["events"] == 1
    finally:
        tel.close()
        _stop(sub)
    assert tel.closed and tel.errors == {}


def test_unreachable_connect_does_not_block() -> None:
    """connect points at a loopback port nobody listens on."""
    nobody = _free(17480)
    tel = Telemetry.open(TelemetryConfig(listen=[], connect=[nobody], plant_rate_hz=0), "rig-alone", SCENARIO)
    try:
        m = _time_plant(tel)
        _assert_not_blocking(m, tel)
        _report("connect to a port nobody listens on", m)
    finally:
        tel.close()


def test_errors_are_counted_not_raised() -> None:
    tel = Telemetry.open(TelemetryConfig(listen=[_free(17482)]), "rig-err", SCENARIO)
    try:

        class Weird:
            def __repr__(self) -> str:
                raise RuntimeError("no")

        tel.controller(0.0, "bad/name*", {"a": 1.0})  # not a key chunk: counted
        tel.plant(0.0, {"x": Weird()})  # str() of it fails during serialisation: counted
        assert tel.errors["controller/bad/name*"] == 1
        assert tel.errors["plant"] == 1
        assert tel.last_error
    finally:
        tel.close()
    tel.plant(1.0, {"x": 1.0})  # after close: a no-op
    tel.close()


# -- config and ports -------------------------------------------------------------------------


@pytest.mark.parametrize(
    "cfg",
    [
        TelemetryConfig(),
        TelemetryConfig(mode="router"),
        TelemetryConfig(mode="client", listen=[], connect=["tcp/127.0.0.1:17447"]),
        TelemetryConfig(listen=["tcp/[::1]:17447"], gossip=False),
    ],
    ids=["default", "router", "client", "ipv6-no-gossip"],
)
def test_resolved_config_is_loopback_only(cfg: TelemetryConfig) -> None:
    d = config_json(cfg)
    assert d["scouting"]["multicast"]["enabled"] is False
    assert d["scouting"]["gossip"]["multihop"] is False
    assert d["scouting"]["gossip"]["enabled"] is cfg.gossip
    assert d["mode"] == cfg.mode
    endpoints = config_endpoints(d)
    assert endpoints == [*cfg.listen, *cfg.connect]
    assert all(endpoint_is_loopback(e) for e in endpoints), endpoints
    assert d["transport"]["link"]["tx"]["queue"]["congestion_control"]["drop"]["wait_before_drop"] == 0
    if cfg == TelemetryConfig():
        assert d["listen"]["endpoints"] == ["tcp/127.0.0.1:7447"] and d["connect"]["endpoints"] == []


def test_config_file_rules(tmp_path: Path) -> None:
    """A Zenoh file's own settings stand; explicit listen/connect override; multicast stays off unless it says."""
    plain = tmp_path / "plain.json5"
    plain.write_text(
        '{ connect: { endpoints: ["tcp/127.0.0.1:17999"] }, transport: { link: { tx: { lease: 3000 } } } }'
    )
    d = config_json(TelemetryConfig(config_file=plain))
    assert d["scouting"]["multicast"]["enabled"] is False
    assert d["connect"]["endpoints"] == ["tcp/127.0.0.1:17999"]  # the file's
    assert d["listen"]["endpoints"] == ["tcp/127.0.0.1:7447"]  # not Zenoh's [::] default
    assert d["transport"]["link"]["tx"]["lease"] == 3000
    d = config_json(TelemetryConfig(config_file=plain, connect=["tcp/127.0.0.1:17998"], listen=["tcp/127.0.0.1:17997"]))
    assert d["connect"]["endpoints"] == ["tcp/127.0.0.1:17998"] and d["listen"]["endpoints"] == ["tcp/127.0.0.1:17997"]
    chosen = tmp_path / "chosen.json5"
    chosen.write_text(
        '{ mode: "client", listen: { endpoints: ["tcp/127.0.0.1:17996"] }, scouting: { multicast: { enabled: true } } }'
    )
    d = config_json(TelemetryConfig(config_file=chosen))
    assert d["mode"] == "client" and d["listen"]["endpoints"] == ["tcp/127.0.0.1:17996"]
    assert d["scouting"]["multicast"]["enabled"] is True  # the user's own choice, not a default


def test_port_taken_picks_the_next_free_one() -> None:
    wanted = _free(17490)
    port = int(wanted.rsplit(":", 1)[1])
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", port))
        s.listen()
        chosen = resolve_endpoint(wanted)
        assert chosen != wanted
        assert int(chosen.rsplit(":", 1)[1]) > port
        tel = Telemetry.open(TelemetryConfig(listen=[wanted]), "rig-port", SCENARIO)
        try:
            assert tel.endpoints == [chosen]  # what the caller prints
            assert isinstance(tel, Telemetry)
            # Zenoh really listens there: a plain TCP connect succeeds
            with socket.create_connection(("127.0.0.1", int(chosen.rsplit(":", 1)[1])), timeout=2):
                pass
        finally:
            tel.close()
    assert resolve_endpoint("tcp/127.0.0.1:0") == "tcp/127.0.0.1:0"
    assert resolve_endpoint("tcp/192.0.2.1:7447") == "tcp/192.0.2.1:7447"  # never probed: not loopback


# -- a controller node in its own process, and the wiprig telemetry command ------------------

NODE = textwrap.dedent(
    r"""
    import json, sys, time
    from rig.telemetry import Telemetry, TelemetryConfig

    a = json.loads(sys.argv[1])
    tel = Telemetry.open(TelemetryConfig(listen=[a["listen"]], connect=[a["connect"]]), a["rig"], role="node")
    print("ENDPOINTS " + json.dumps(tel.endpoints), flush=True)
    i, t0 = 0, time.monotonic()
    while time.monotonic() - t0 < a["seconds"]:
        tel.controller(i * 0.005, "lqr", {"u_L": 0.01 * i, "u_R": -0.01 * i})
        i += 1
        time.sleep(0.005)
    tel.close()
    """
)


class _Rig:
    """A rig publishing in a thread of this process, in real time, until stopped."""

    def __init__(self, port: int, rig: str) -> None:
        import threading

        self.tel = Telemetry.open(TelemetryConfig(listen=[_free(port)]), rig, SCENARIO)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)

    def _loop(self) -> None:
        import math

        self.tel.event(0.0, "rig", "run_start")
        i, t0 = 0, time.perf_counter()
        while not self.stop.is_set():
            t = i * 0.001
            delay = t0 + t - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            self.tel.plant(t, {"alpha": 0.02 * math.sin(t), "theta": 0.1 * t, "v": 0.5, "fallen": False})
            self.tel.inputs(t, {"tau_L": 0.3, "tau_R": -0.2})
            if i % 250 == 0:
                self.tel.bus(t, {"load": 0.2, "frames": 100, "errors": 0, "ids": {9: {"frames": 10, "errors": 0}}})
                self.tel.timing(t, {"rtf": 1.0, "lateness_us": 15.0, "lateness_max_us": 90.0})
            i += 1

    def __enter__(self) -> Self:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(timeout=5)
        self.tel.close()


def _cli(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "rig.cli", "telemetry", *args],
        cwd=ROOT,
        env=ENV,
        text=True,
        capture_output=True,
        timeout=timeout,
        check=False,
    )


@pytest.mark.serial  # waits a fixed 3 s for a CLI process to subscribe, records 3 s of wall clock
def test_cli_once_query_record_and_a_node(tmp_path: Path, schemas: dict[str, Any]) -> None:
    pa = pytest.importorskip("pyarrow.parquet")
    with _Rig(17500, "rig-cli") as rig:
        ep = rig.tel.endpoints[0]
        node = _spawn(NODE, {"listen": _free(17510), "connect": ep, "rig": "rig-cli", "seconds": 30})
        try:
            node_ep = json.loads(_line(node, "ENDPOINTS "))
            assert node_ep and node_ep != [ep]

            once = _cli("--connect", ep, "--once", "--timeout", "20")
            assert once.returncode == 0, once.stderr
            lines = [json.loads(line) for line in once.stdout.splitlines()]
            keys = {d["key"].removeprefix("wiprig/rig-cli/") for d in lines}
            assert {"plant", "inputs", "bus", "timing"} <= keys, once.stdout
            for d in lines:
                key = d["key"].removeprefix("wiprig/rig-cli/").split("/")[0]
                assert not list(schemas[key].iter_errors(d["sample"]))

            q = _cli("--connect", ep, "--rig", "rig-cli", "--query-scenario", "--timeout", "10")
            assert q.returncode == 0, q.stderr
            assert q.stdout == SCENARIO

            # the CLI connects to the rig only; gossip brings it to the node for controller/lqr
            for suffix in ("parquet", "csv"):
                out = tmp_path / f"rec.{suffix}"
                rec = _cli("--connect", ep, "--record", str(out), "--duration", "3")
                assert rec.returncode == 0, rec.stderr
                assert "tilt alpha" in rec.stderr  # the plain live view (no terminal here)
                assert out.exists() and not (tmp_path / f"rec.{suffix}.partial.jsonl").exists()
            table = pa.read_table(tmp_path / "rec.parquet").to_pylist()
            seen = {r["key"] for r in table}
            assert {"plant", "inputs", "controller/lqr"} <= seen, seen
            assert {"rig", "key", "t", "seq", "values.alpha", "values.u_L"} <= set(table[0])
            plant = [r for r in table if r["key"] == "plant"]
            assert 0.8 * 300 <= len(plant) <= 1.05 * 300 and all(r["rig"] == "rig-cli" for r in plant)
            assert [r["seq"] for r in plant] == sorted(r["seq"] for r in plant)
            with (tmp_path / "rec.csv").open() as f:
                rows = list(csv.DictReader(f))
            assert {"plant", "controller/lqr"} <= {r["key"] for r in rows}
            assert {r["values.fallen"] for r in rows if r["key"] == "plant"} == {"0"}  # Booleans as 0/1
        finally:
            _stop(node)

        end = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "rig.cli",
                "telemetry",
                "--connect",
                ep,
                "--record",
                str(tmp_path / "end.csv"),
                "--exit-on-end",
                "--refresh",
                "2",
            ],
            cwd=ROOT,
            env=ENV,
            text=True,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        time.sleep(3)
    try:  # the rig closed (run_end, token gone): the recorder ends by itself
        _, err = end.communicate(timeout=20)
    finally:
        _stop(end)
    assert end.returncode == 0, err
    with (tmp_path / "end.csv").open() as f:
        names = [r["name"] for r in csv.DictReader(f) if r["key"] == "events"]
    assert names[-1:] == ["run_end"]


def test_cli_nothing_there_exits_non_zero() -> None:
    nobody = _free(17520)
    once = _cli("--connect", nobody, "--once", "--timeout", "2")
    assert once.returncode == 1 and "no rig" in once.stderr
    q = _cli("--connect", nobody, "--query-scenario", "--timeout", "2")
    assert q.returncode == 1
    assert _cli("--record", "x.txt").returncode == 2


def test_close_sends_run_end_once() -> None:
    tel = Telemetry.open(TelemetryConfig(listen=[_free(17484)]), "rig-end", SCENARIO)
    tel.event(0.0, "rig", "run_start")
    tel.event(5.0, "rig", "run_end", status="completed")  # the master's own run_end
    tel.close()
    tel.close()
    assert tel.published["events"] == 2 and tel.errors == {}
    other = Telemetry.open(TelemetryConfig(listen=[_free(17484)]), "rig-end2", SCENARIO)
    other.plant(3.0, {"x": 1.0})
    other.close(status="interrupted")  # no run_end yet: close sends it, at the last t seen
    assert other.published["events"] == 1 and other.stats()["published"] == {"plant": 1, "events": 1}


def test_register_adds_the_subcommand() -> None:
    import argparse

    from rig.cli.telemetry import register
    from rig.telemetry.watch import run

    p = argparse.ArgumentParser(prog="wiprig")
    register(p.add_subparsers(dest="command", required=True))
    args = p.parse_args(["telemetry", "--once", "--timeout", "3", "--rig", "bench"])
    assert args.func is run and args.once and args.timeout == 3.0 and args.rig == "bench"
    assert args.connect is None and args.record is None


def test_a_node_in_its_own_process_publishes_its_internals_to_the_rig(schemas: dict[str, Any]) -> None:
    """controllers.telemetry.NodeTelemetry (what `python -m controllers --rig-id` publishes with):
    it listens nowhere, joins the rig's session, and its samples follow the controller schema."""
    from controllers.telemetry import NodeTelemetry, NodeTelemetryError

    with _Rig(17530, "rig-node") as rig:
        got: list[dict[str, Any]] = []
        sub = rig.tel.session.declare_subscriber(
            "wiprig/rig-node/controller/**", lambda s: got.append(json.loads(s.payload.to_bytes()))
        )
        with NodeTelemetry("rig-node", rig.tel.endpoints) as node:
            deadline = time.monotonic() + 30
            i = 0
            while len(got) < 20 and time.monotonic() < deadline:
                node.controller(i * 0.005, "lqr", {"u_L": 0.01 * i, "k": float("nan")})
                i += 1
                time.sleep(0.005)
            assert node.errors == 0
        sub.undeclare()
    assert len(got) >= 20, got
    for sample in got:
        schemas["controller"].validate(sample)
    seqs = [s["seq"] for s in got]
    assert seqs == sorted(seqs) and got[0]["values"]["k"] is None, "NaN is sent as null"
    with pytest.raises(NodeTelemetryError, match="cannot be a key chunk"):
        NodeTelemetry("a b", ["tcp/127.0.0.1:1"])


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_a_recorder_started_with_sigint_ignored_still_ends_on_a_signal_with_its_file(tmp_path: Path, sig) -> None:
    """`wiprig telemetry --record` started as a shell's `cmd &` starts it (SIGINT ignored, which
    Python honours by never raising KeyboardInterrupt) ends on Ctrl-C and on SIGTERM alike: exit
    130 and a whole recording, its spool converted."""
    out = tmp_path / "rec.csv"
    with _Rig(17600, "rig-sig") as rig:
        proc = subprocess.Popen(
            [sys.executable, "-m", "rig.cli", "telemetry", "--connect", rig.tel.endpoints[0], "--record", str(out)],
            cwd=ROOT,
            env=ENV,
            text=True,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),  # noqa: PLW1509 - before exec only
        )
        spool = tmp_path / "rec.csv.partial.jsonl"
        deadline = time.monotonic() + 60
        while not (spool.exists() and spool.stat().st_size > 10_000):
            assert time.monotonic() < deadline and proc.poll() is None, proc.communicate(timeout=5)
            time.sleep(0.1)
        proc.send_signal(sig)
        try:
            _, err = proc.communicate(timeout=30)
        finally:
            _stop(proc)
    assert proc.returncode == 130, err[-2000:]
    assert "interrupted" in err and not spool.exists(), err[-2000:]
    with out.open() as f:
        assert sum(r["key"] == "plant" for r in csv.DictReader(f)) > 10, "the samples recorded before the signal"
