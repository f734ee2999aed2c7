"""`wiprig bench`: how fast the rig runs, side by side with plain fmpy, in one process.

Every figure is a rate, or a ratio of rates measured in the same invocation,
so that a slower or busier machine moves them together and the comparisons
(the rig against an fmpy user's loop, telemetry on against off) still mean
something. B, C and D are interleaved within each repeat for the same reason,
and a ratio is the median of the per-repeat ratios. The machine (cores,
versions, load average) is part of the record.

    A  bare plant   FMU2Slave set / doStep / get in a loop: the FMU's ceiling through fmpy
    B  peer         the same closed loop as C written the fmpy way: simulate_fmu + step_finished
    C  rig          the default scenario in lockstep over its default bus, the rig's own
                    in-process `inproc`, with the LQR node, telemetry off; and the same over
                    python-can's `virtual` (the same frames: the gain of the bus alone)
    C0 floor        beside each C run, the plant stepped and read as the rig does, and C's own
                    frames (by ID, size and period) sent, received and logged to BLF over two
                    python-can virtual buses, with nothing else: what any rig on that bus must
                    do (C/B cannot be better than C0/B); and the same over two `inproc` buses
    D  telemetry    C with Zenoh telemetry on in its default configuration (no subscriber)
    E  real time    the default scenario (telemetry as it says) paced to the wall clock at
                    1 kHz: lateness and overruns; also with telemetry off, with no controller
                    (the rig's step alone, its longest steps sampled: what ran in them) and
                    with --rt (rig.tools.bench_realtime)
    E0 floor        beside each E run, the same pacing with an empty step: the lateness the
                    machine itself gives (a figure of E cannot be better than this); also --rt
    F  scale        C at growing durations, each in a fresh process (time linear, memory flat);
                    and the worst bus load at 100, 200 and 500 Hz control

The bench reports and exits 0; `--check` makes a missed target exit 1. `--realtime` measures
only E and E0 (`run_realtime_bench`).
"""

from __future__ import annotations

import json
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import can
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi2 import FMU2Slave
from fmpy.simulation import Recorder

from can_dbc.bus import INPROC, open_bus
from can_dbc.codec import Frame, rig_database
from controllers.laws.on_truth import lqr_feedback
from controllers.reference import Reference
from rig import compiled
from rig.errors import BenchError, TelemetryError
from rig.loop.run import run_scenario
from rig.plant.fmu import INPUTS, Plant
from rig.plant.resources import fmu_path
from rig.scenario import Scenario, load_scenario
from rig.tools.bench_realtime import (
    TELEMETRY_OFF,
    longest_lines,
    measure_realtime,
    realtime_results,
    realtime_rows,
    realtime_targets,
)

SWEEP_RATES = (100, 200, 500)  # Hz: control, IMU and encoder feedback together
RIG_BUSES = {INPROC: "rig", "virtual": "rig_virtual"}  # C on each bus -> its figures' key
FLOOR_BUSES = {"virtual": "bus_floor", INPROC: "bus_floor_inproc"}  # C0 on each: on virtual, as it always was


@dataclass(frozen=True)
class Plan:
    """How long and how often each measurement runs."""

    repeats: int  # A to E
    bare_steps: int  # A: doStep calls per repeat
    loop_s: float  # B, C, D: simulated seconds per repeat
    realtime_s: float  # E: wall-clock seconds per repeat
    scale_s: tuple[float, ...]  # F: simulated seconds, smallest first
    scale_repeats: int  # F: one run of the largest is minutes, and already a long-run average
    sweep_s: float  # bus-load sweep: simulated seconds (lockstep load is deterministic: one run)


FULL = Plan(
    repeats=5,
    bare_steps=20_000,
    loop_s=10.0,
    realtime_s=10.0,
    scale_s=(10.0, 100.0, 1000.0),
    scale_repeats=1,
    sweep_s=5.0,
)
QUICK = Plan(  # every figure, briefly: what the tests check is that each is there and sane
    repeats=2, bare_steps=1_000, loop_s=1.0, realtime_s=1.0, scale_s=(1.0, 2.0, 4.0), scale_repeats=1, sweep_s=0.5
)


# -- the measurements -----------------------------------------------------------------------------


def bare_plant(steps: int) -> float:
    """A: doStep calls per second through fmpy's checked FMU2Slave methods, with the set of
    the inputs and the get of the outputs a loop needs: what any Python master starts from."""
    path = str(fmu_path(2))
    md = read_model_description(path)
    unzipdir = extract(path)
    fmu = FMU2Slave(
        guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bench"
    )
    vr = {v.name: v.valueReference for v in md.modelVariables}
    inputs = [vr[n] for n in INPUTS]
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    reals = [v.valueReference for v in outputs if v.type == "Real"]
    bools = [v.valueReference for v in outputs if v.type == "Boolean"]
    u, h = [0.0] * len(inputs), 1e-3
    try:
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        wall0 = time.perf_counter()
        for k in range(steps):
            fmu.setReal(inputs, u)
            fmu.doStep(k * h, h)
            fmu.getReal(reals)
            fmu.getBoolean(bools)
        wall = time.perf_counter() - wall0
        fmu.terminate()
    finally:
        fmu.freeInstance()
        shutil.rmtree(unzipdir, ignore_errors=True)
    return steps / wall


class _PeerController:
    """fmpy's step_finished callback: the LQR on the recorder's last row every control period,
    the scenario's disturbances every step, set with the FMU's own setReal."""

    def __init__(self, scenario: Scenario, input_vrs: list[int]) -> None:
        self.s = scenario
        self.input_vrs = input_vrs
        self.every = round(1.0 / (scenario.controller.rate_hz * scenario.rig.step))
        self.law = lqr_feedback(
            scenario.plant.model_dump(), period=1.0 / scenario.controller.rate_hz, reference=self._reference
        )
        self.tau = (0.0, 0.0)
        self.steps = 0
        self.columns: list[str] | None = None
        self.first: tuple[float, float] | None = None  # (simulated, wall) at the first callback
        self.last = (0.0, 0.0)

    def _reference(self, t: float) -> Reference:
        r = self.s.reference_at(t)
        return Reference(s=r.s, v=r.v, theta=r.theta, omega=r.omega)

    def __call__(self, t: float, recorder: Recorder) -> bool:
        if self.first is None:
            self.first = (t, time.perf_counter())
            self.columns = [c[0] for c in recorder.cols]
        if self.steps % self.every == 0:
            u = self.law(t, dict(zip(self.columns, recorder.rows[-1])))
            self.tau = (u["tau_L"], u["tau_R"])
        dist = self.s.disturbances_at(t)
        recorder.fmu.setReal(self.input_vrs, [*self.tau, *(dist[n] for n in INPUTS[2:])])
        self.steps += 1
        self.last = (t, time.perf_counter())
        return True


def peer(scenario: Scenario) -> float:
    """B: simulated seconds per wall second of the closed loop written with fmpy.simulate_fmu,
    timed from the first step_finished to the last (fmpy's extraction and set-up excluded,
    as the rig's real-time factor excludes its own)."""
    path = str(fmu_path(2))
    md = read_model_description(path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    loop = _PeerController(scenario, [vr[n] for n in INPUTS])
    step = scenario.rig.step
    result = simulate_fmu(
        path,
        fmi_type="CoSimulation",
        start_time=0.0,
        stop_time=scenario.rig.duration,
        step_size=step,
        output_interval=step,
        start_values=scenario.plant.model_dump(),
        step_finished=loop,
        model_description=md,
    )
    if result["fallen"].any():
        raise BenchError("the fmpy peer's robot fell: its loop is not the rig's closed loop")
    (t0, w0), (t1, w1) = loop.first, loop.last
    return (t1 - t0) / (w1 - w0)


def rig_run(
    scenario: Scenario,
    must_stay_up: bool = True,
    controller: str | None = None,
    sample_steps: bool = False,
    report: bool = False,
) -> dict[str, Any]:
    """C (and D, E, F): one run_scenario into a temporary folder, report.png only if `report` (a
    plot drawn after the run, not the rig's loop); its summary, and the call's wall and CPU time
    (CPU well below wall means the machine was busy with something else). A fall
    changes the work a run does, so it is an error unless `must_stay_up` is False. `controller`,
    `sample_steps` and `report` go to run_scenario."""
    with tempfile.TemporaryDirectory(prefix="wiprig-bench-") as d:
        wall0, cpu0 = time.perf_counter(), time.process_time()
        result = run_scenario(
            scenario, out=Path(d) / "run", controller=controller, report=report, sample_steps=sample_steps
        )
        wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    if not result.completed:
        raise BenchError(
            f"{scenario.name} ({scenario.rig.mode}) ended {result.summary['status']}: {result.summary.get('error')}"
        )
    if must_stay_up and result.summary["metrics"]["fell"]:
        raise BenchError(f"{scenario.name} ({scenario.rig.mode}): the robot fell")
    return {**result.summary, "call_wall_s": wall, "call_cpu_s": cpu}


def on_bus(scenario: Scenario, interface: str, channel: str | None = None) -> Scenario:
    """`scenario` with its bus on `interface` (and `channel`)."""
    bus = {"interface": interface} | ({"channel": channel} if channel else {})
    return scenario.model_copy(update={"bus": scenario.bus.model_copy(update=bus)})


def bus_floor(scenario: Scenario, per_id: dict[str, dict[str, Any]], interface: str) -> tuple[float, int]:
    """C0: simulated seconds per wall second, and frames moved, of the plant (set, step, read, as
    the rig calls it) and the cyclic frames of a C run (`per_id` from its summary), each sent on
    its period by the side that sends it (the controller's commands the other way), received,
    and logged to BLF once, as the rig does, over two buses of `interface`. No device, codec,
    controller, record or metric."""
    db, dt = rig_database(), scenario.rig.step
    schedule: dict[bool, list[tuple[int, int, int]]] = {True: [], False: []}  # from the rig? -> (every, ID, DLC)
    for key, entry in per_id.items():
        if entry["period"]:
            m = db.message_by_id(int(key, 16))
            schedule["Controller" not in m.senders].append((round(entry["period"] / dt), m.frame_id, m.length))
    config = on_bus(scenario, interface, f"wiprig-bench-floor-{os.getpid()}").bus
    with (
        tempfile.TemporaryDirectory(prefix="wiprig-bench-") as d,
        Plant(instance_name="floor") as plant,
        open_bus(config, simulated_time=True) as rig_bus,
        open_bus(config, simulated_time=True) as node_bus,
        can.Logger(str(Path(d) / "bus.blf")) as log,
    ):
        plant.setup(scenario.plant.model_dump())
        u = [0.0] * len(INPUTS)
        n = round(scenario.rig.duration / dt)
        frames = 0
        wall0 = time.perf_counter()
        for k in range(n):
            t = k * dt
            for sender, receiver, side in ((rig_bus, node_bus, True), (node_bus, rig_bus, False)):
                for every, frame_id, length in schedule[side]:
                    if k % every == 0:
                        msg = Frame.of(t, frame_id, bytes(length))
                        sender.send(msg)
                        log(msg)
                for _ in iter(lambda: receiver.recv(0.0), None):  # noqa: B023 - called inside the same iteration
                    frames += 1
            plant.set_inputs(u)
            plant.step(dt)
            plant.real_values()
            plant.bool_values()
        wall = time.perf_counter() - wall0
    return n * dt / wall, frames


def scale_child(sim_s: float) -> None:
    """F, in a fresh process: one lockstep run of `sim_s` seconds, printed as one JSON line with
    this process's peak RSS, so the figure is that run's and nothing else's. The call's CPU time
    is there too: on a busy machine it, not the wall time, shows whether the cost is linear. The
    run is the whole of `wiprig run`'s, report.png included: the report's memory is the run's too."""
    summary = rig_run(load_scenario("default", [TELEMETRY_OFF, f"rig.duration={sim_s}"]), report=True)
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    print(
        json.dumps(
            {
                "sim_s": sim_s,
                "wall_s": summary["sim_time"] / summary["real_time_factor"],
                "call_s": summary["call_wall_s"],
                "call_cpu_s": summary["call_cpu_s"],
                "peak_rss_mb": peak_kb / 1024,
            }
        )
    )


def _scale_run(sim_s: float) -> dict[str, float]:
    # python-can without asammdf, as the CLI starts (can_dbc/mf4.py): the peak is the run's own
    code = (
        "from can_dbc.mf4 import import_can_without_mf4; import_can_without_mf4(); "
        f"from rig.tools.bench import scale_child; scale_child({sim_s!r})"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    if p.returncode:
        raise BenchError(f"scale run of {sim_s} s failed ({p.returncode}): {p.stderr.strip()[-2000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def bus_load(rate: int, sim_s: float) -> float:
    """Worst 100 ms bus load [%] with control, IMU and encoder feedback all at `rate` Hz."""
    s = load_scenario(
        "default",
        [
            TELEMETRY_OFF,
            f"controller.rate_hz={float(rate)}",
            f"imu.rate_hz={float(rate)}",
            f"drives.feedback.encoder={1.0 / rate}",
            f"rig.duration={sim_s}",
        ],
    )
    return 100.0 * rig_run(s)["metrics"]["bus"]["load_worst"]


# -- the whole bench --------------------------------------------------------------------------------


def machine() -> dict[str, Any]:
    """What the figures depend on besides the code: a figure without it cannot be compared."""

    def version(dist: str) -> str | None:
        try:
            return metadata.version(dist)
        except metadata.PackageNotFoundError:
            return None

    return {
        "cores": os.cpu_count(),
        "cores_usable": len(os.sched_getaffinity(0)),
        "load_average": list(os.getloadavg()),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "fmpy": version("fmpy"),
        "python_can": version("python-can"),
        "eclipse_zenoh": version("eclipse-zenoh"),
        "OPENBLAS_CORETYPE": os.environ.get("OPENBLAS_CORETYPE"),
        "hot_path": compiled.summary_line(),  # which of rig.compiled.MODULES run compiled (WIPRIG_PURE=1: none)
    }


def spread(values: Sequence[float]) -> dict[str, float]:
    return {"median": statistics.median(values), "min": min(values), "max": max(values), "runs": len(values)}


def run_bench(plan: Plan, log: Callable[[str], None] = lambda m: None) -> dict[str, Any]:
    """Every measurement of `plan`; the result is the `--json` object (figures are medians,
    `spread` has their min, max and number of runs)."""
    out: dict[str, Any] = {"plan": asdict(plan), "machine": machine()}
    notes: list[str] = []
    runs: dict[str, list[float]] = {}

    def add(key: str, value: float) -> None:
        runs.setdefault(key, []).append(value)

    lockstep = load_scenario("default", [TELEMETRY_OFF, f"rig.duration={plan.loop_s}"])
    with_telemetry = load_scenario("default", ["rig.telemetry=true", f"rig.duration={plan.loop_s}"])
    telemetry_ok = True
    for i in range(plan.repeats):
        log(
            f"repeat {i + 1}/{plan.repeats}: A bare plant, B fmpy peer, C rig and C0 bus floor "
            f"({' and '.join(RIG_BUSES)}), D rig + telemetry"
        )
        add("bare_steps_per_s", bare_plant(plan.bare_steps))
        b = peer(lockstep)
        add("peer_rtf", b)
        rigs = {bus: rig_run(on_bus(lockstep, bus)) for bus in RIG_BUSES}
        c = rigs[INPROC]
        add("rig_call_wall_s", c["call_wall_s"])
        add("rig_call_cpu_s", c["call_cpu_s"])
        floors = {bus: bus_floor(lockstep, c["metrics"]["bus"]["per_id"], bus) for bus in FLOOR_BUSES}
        for bus, key in FLOOR_BUSES.items():
            add(f"{key}_rtf", floors[bus][0])
            add(f"{key}_frames", floors[bus][1])
            add(f"{key}_vs_peer", floors[bus][0] / b)
        for bus, key in RIG_BUSES.items():
            add(f"{key}_rtf", rigs[bus]["real_time_factor"])
            add(f"{key}_frames", rigs[bus]["metrics"]["bus"]["frames"])
            add(f"{key}_vs_peer", rigs[bus]["real_time_factor"] / b)
            add(f"{key}_vs_floor", rigs[bus]["real_time_factor"] / floors["virtual"][0])  # C0 as it always was
        if telemetry_ok:
            try:
                d = rig_run(with_telemetry)
            except TelemetryError as e:  # Zenoh could not open here: skipped, not faked
                telemetry_ok = False
                notes.append(f"D skipped: telemetry not available: {e}")
                continue
            add("rig_telemetry_rtf", d["real_time_factor"])
            add("telemetry_ratio", d["real_time_factor"] / c["real_time_factor"])
            add("telemetry_samples", sum(d["telemetry"]["published"].values()))

    realtime = measure_realtime(plan.realtime_s, plan.repeats, rig_run, add, notes, log)

    scale_runs: dict[float, list[dict[str, float]]] = {s: [] for s in plan.scale_s}
    for i in range(plan.scale_repeats):
        for sim_s in plan.scale_s:
            log(f"repeat {i + 1}/{plan.scale_repeats}: F scale, {sim_s:g} s simulated in a fresh process")
            scale_runs[sim_s].append(_scale_run(sim_s))

    log("bus-load sweep: " + ", ".join(f"{r} Hz" for r in SWEEP_RATES))
    out["bus_load"] = {str(r): bus_load(r, plan.sweep_s) for r in SWEEP_RATES}
    notes.append("bus_load: lockstep frames follow simulated time, so each rate is run once")

    med = {k: statistics.median(v) for k, v in runs.items()}
    for key in (
        "bare_steps_per_s",
        "peer_rtf",
        "rig_rtf",
        "rig_call_wall_s",
        "rig_call_cpu_s",
        "rig_vs_peer",
        "rig_vs_floor",
        "rig_frames",
        "rig_virtual_rtf",
        "rig_virtual_vs_peer",
        "rig_virtual_vs_floor",
        "rig_virtual_frames",
        "bus_floor_rtf",
        "bus_floor_vs_peer",
        "bus_floor_frames",
        "bus_floor_inproc_rtf",
        "bus_floor_inproc_vs_peer",
        "bus_floor_inproc_frames",
    ):
        out[key] = med[key]
    out["rig_telemetry_rtf"] = med.get("rig_telemetry_rtf")
    out["telemetry_ratio"] = med.get("telemetry_ratio")
    out["telemetry_samples"] = med.get("telemetry_samples")
    out.update(realtime_results(runs, realtime))
    out["realtime"]["telemetry"] = load_scenario("default").rig.telemetry
    out["scale"] = []
    for sim_s, rs in scale_runs.items():
        entry = {k: statistics.median(r[k] for r in rs) for k in ("wall_s", "call_s", "call_cpu_s", "peak_rss_mb")}
        out["scale"].append({"sim_s": sim_s, **entry, "wall_per_sim_s": entry["wall_s"] / sim_s, "runs": len(rs)})
        runs[f"scale.{sim_s:g}.wall_s"] = [r["wall_s"] for r in rs]
    out["spread"] = {k: spread(v) for k, v in runs.items()}
    out["machine"]["load_average_end"] = list(os.getloadavg())
    out["targets"] = targets(out)
    out["notes"] = notes
    return out


def run_realtime_bench(plan: Plan, log: Callable[[str], None] = lambda m: None) -> dict[str, Any]:
    """`--realtime`: only E and E0 and their variants, with `plan`'s repeats and durations."""
    out: dict[str, Any] = {"plan": asdict(plan), "machine": machine()}
    notes: list[str] = []
    runs: dict[str, list[float]] = {}

    def add(key: str, value: float) -> None:
        runs.setdefault(key, []).append(value)

    out.update(realtime_results(runs, measure_realtime(plan.realtime_s, plan.repeats, rig_run, add, notes, log)))
    out["realtime"]["telemetry"] = load_scenario("default").rig.telemetry
    out["spread"] = {k: spread(v) for k, v in runs.items()}
    out["machine"]["load_average_end"] = list(os.getloadavg())
    out["targets"] = realtime_targets(out)
    out["notes"] = notes
    return out


def targets(r: dict[str, Any]) -> list[dict[str, Any]]:
    """The goals beside the figures; `pass` is None when the figure could not be measured."""
    scale = r["scale"]
    per_s = [e["wall_per_sim_s"] for e in scale]
    mem = scale[-1]["peak_rss_mb"] / scale[0]["peak_rss_mb"]
    tel = r["telemetry_ratio"]
    return [
        {
            "name": "C/B rig vs fmpy peer",
            "value": r["rig_vs_peer"],
            "target": ">= 1.0",
            "pass": r["rig_vs_peer"] >= 1.0,
        },
        {
            "name": "C0/B floor: plant + frames alone",
            "value": r["bus_floor_vs_peer"],
            "target": ">= 1.0",
            "pass": r["bus_floor_vs_peer"] >= 1.0,
        },
        {"name": "C rig real-time factor", "value": r["rig_rtf"], "target": ">= 20", "pass": r["rig_rtf"] >= 20.0},
        {
            "name": "D/C telemetry on vs off",
            "value": tel,
            "target": ">= 0.95",
            "pass": None if tel is None else tel >= 0.95,
        },
        *realtime_targets(r),
        {"name": "F peak RSS largest/smallest", "value": mem, "target": "<= 1.10", "pass": mem <= 1.10},
        {
            "name": "F wall per sim s max/min",
            "value": max(per_s) / min(per_s),
            "target": "<= 1.10",
            "pass": max(per_s) / min(per_s) <= 1.10,
        },
    ]


# -- output -------------------------------------------------------------------------------------


def _row_of(r: dict[str, Any]) -> Callable[..., str]:
    """`row(label, key, format)`: one figure of `r` with its spread, as the tables print it."""
    sp = r["spread"]

    def row(label: str, key: str, fmt: str = "{:,.1f}") -> str:
        if key not in sp:
            return f"  {label:<40} {'skipped':>14}"
        s = sp[key]
        rng = f"{fmt.format(s['min'])} .. {fmt.format(s['max'])}"
        return f"  {label:<40} {fmt.format(s['median']):>14}   [{rng}] n={s['runs']}"

    return row


def _head(r: dict[str, Any]) -> list[str]:
    return [
        f"machine: {r['machine']}",
        f"plan: {r['plan']}",
        "",
        f"  {'figure':<40} {'median':>14}   [min .. max] runs",
    ]


def table(r: dict[str, Any]) -> str:
    """The figures a person reads, each with its spread, then the targets."""
    row = _row_of(r)
    lines = [
        *_head(r),
        row("A bare plant [doStep/s]", "bare_steps_per_s", "{:,.0f}"),
        row("B fmpy peer [x real time]", "peer_rtf", "{:.2f}"),
        row("C rig, inproc [x real time]", "rig_rtf", "{:.2f}"),
        row("C rig, whole call [s]", "rig_call_wall_s", "{:.2f}"),
        row("C rig, whole call CPU [s]", "rig_call_cpu_s", "{:.2f}"),
        row("C/B", "rig_vs_peer", "{:.3f}"),
        row("C/C0", "rig_vs_floor", "{:.3f}"),
        row("C rig, virtual [x real time]", "rig_virtual_rtf", "{:.2f}"),
        row("C/B, virtual", "rig_virtual_vs_peer", "{:.3f}"),
        row("C/C0, virtual", "rig_virtual_vs_floor", "{:.3f}"),
        row("C0 floor, virtual [x real time]", "bus_floor_rtf", "{:.2f}"),
        row("C0/B, virtual", "bus_floor_vs_peer", "{:.3f}"),
        row("C0 floor, inproc [x real time]", "bus_floor_inproc_rtf", "{:.2f}"),
        row("C0/B, inproc", "bus_floor_inproc_vs_peer", "{:.3f}"),
        row("D rig + telemetry [x real time]", "rig_telemetry_rtf", "{:.2f}"),
        row("D/C", "telemetry_ratio", "{:.3f}"),
        row("D samples published", "telemetry_samples", "{:.0f}"),
        *realtime_rows(row),
        row("E steps", "realtime.steps", "{:.0f}"),
        "",
        "  F scale (fresh process per run):",
    ]
    for e in r["scale"]:
        lines.append(
            f"    {e['sim_s']:>7g} s simulated: loop {e['wall_s']:8.2f} s ({1000 * e['wall_per_sim_s']:.1f} ms "
            f"per sim s), whole call {e['call_s']:8.2f} s ({e['call_cpu_s']:.2f} s CPU), "
            f"peak RSS {e['peak_rss_mb']:.1f} MB"
        )
    lines.append("  bus load worst: " + ", ".join(f"{k} Hz {v:.1f} %" for k, v in r["bus_load"].items()))
    lines += longest_lines(r)
    lines += target_lines(r["targets"])
    lines += [f"  note: {n}" for n in r["notes"]]
    return "\n".join(lines)


def realtime_table(r: dict[str, Any]) -> str:
    """`wiprig bench --realtime`: the real-time figures, the longest steps, E's targets."""
    row = _row_of(r)
    lines = [*_head(r), *realtime_rows(row), row("E steps", "realtime.steps", "{:.0f}"), *longest_lines(r)]
    lines += target_lines(r["targets"])
    lines += [f"  note: {n}" for n in r["notes"]]
    return "\n".join(lines)


def target_lines(targets: list[dict[str, Any]]) -> list[str]:
    """The targets part of a bench's table (this one's, the campaign's, the dashboard's): each
    target's name, value, bound and verdict."""
    lines = ["", "  targets:"]
    for t in targets:
        verdict = {True: "pass", False: "FAIL", None: "skipped"}[t["pass"]]
        value = "-" if t["value"] is None else f"{t['value']:.3f}"
        lines.append(f"    {t['name']:<36} {value:>8}  {t['target']:<8} {verdict}")
    return lines


def missed(r: dict[str, Any]) -> list[str]:
    return [t["name"] for t in r["targets"] if t["pass"] is False]
