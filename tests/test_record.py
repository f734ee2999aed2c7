"""The run record (folder, CSV, bus log, events, summary), the metrics behind the
summary (bus load against hand-computed frame lengths), the report PNG, and a record that
a full disk ends: every file it leaves is readable."""

from __future__ import annotations

import csv
import errno
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from can_dbc import DBC_DIR
from can_dbc.timing import frame_bits
from rig.cli.run import summary_text
from rig.loop.run import SETTLING_TIME, run_scenario
from rig.record.metrics import Metrics
from rig.record.reader import read_csv as read_plant_csv
from rig.record.report import (
    DERIVED,
    envelope,
    reduce_plant,
    write_report,
)
from rig.record.writer import RunRecord, run_folder
from rig.scenario import Scenario, load_scenario, model_info

COLUMNS = [v.name for v in model_info().variables if v.kind == "input"] + [
    v.name for v in model_info().variables if v.kind == "output"
]
READERS = {"blf": can.BLFReader, "asc": can.ASCReader, "mf4": can.MF4Reader}
pytest_plugins = ["pytester"]


@pytest.fixture
def scenario() -> Scenario:
    return load_scenario("default", ["rig.duration=2.0"])


def plant_values(t: float) -> dict[str, float | bool]:
    """A made-up but varied plant sample: every column, floats that need repr, two booleans."""
    values: dict[str, float | bool] = {name: 0.0 for name in COLUMNS}
    values.update(alpha=0.01 * math.sin(7 * t) + 1 / 3, theta=0.1 * t, v=0.5, tau_L=1.0, tau_R=-2.0)
    values.update(friction_use=0.25, slipping=0.4 <= t < 0.6, fallen=False)
    return values


def frames() -> list[can.Message]:
    """Frames of every shape, at simulated times that are not on a millisecond grid."""
    return [
        can.Message(timestamp=0.0125, arbitration_id=0x109, data=bytes(range(8)), is_extended_id=False),
        can.Message(timestamp=0.0130, arbitration_id=0x12E, data=b"\x00\x00\x80\x3f", is_extended_id=False),
        can.Message(timestamp=0.2, arbitration_id=0x103, dlc=8, is_remote_frame=True, is_extended_id=False),
        can.Message(timestamp=0.75, arbitration_id=0x022, data=bytes([1, 2, 3, 4, 5, 6]), is_extended_id=False),
        can.Message(timestamp=1.5, arbitration_id=0x1ABCDE, data=b"\xff", is_extended_id=True),
    ]


def write_run(record: RunRecord, rows: int = 11, step: float = 0.1) -> None:
    for k in range(rows):
        t = k * step
        values = plant_values(t)
        record.plant_row(t, [values[c] for c in COLUMNS])
    for msg in frames():
        record.frame(msg)
    record.event(0.3, "odrive.L", "watchdog", axis_error=0x01000000, state=np.int64(1))


# -- the record ------------------------------------------------------------------------------------


@pytest.mark.parametrize("log_format", ["blf", "asc", "mf4"])
def test_record_is_readable(tmp_path: Path, scenario: Scenario, log_format: str) -> None:
    folder = tmp_path / "run"
    with RunRecord(folder, scenario, COLUMNS, log_format) as record:
        write_run(record)
        summary = record.close({"realtime": {"late_steps": 0}})

    assert sorted(p.name for p in folder.iterdir()) == sorted(
        ["scenario.toml", f"bus.{log_format}", "plant.csv", "events.jsonl", "summary.json", "report.png"]
    )
    assert load_scenario(folder / "scenario.toml") == scenario

    with open(folder / "plant.csv", newline="") as f:
        table = list(csv.reader(f))
    assert table[0] == ["time", *COLUMNS]
    assert len(table) == 1 + 11
    row = dict(zip(table[0], table[6]))  # t = 0.5: slipping
    assert (row["slipping"], row["fallen"]) == ("1", "0")
    assert float(row["alpha"]) == plant_values(0.5)["alpha"]  # repr precision: exact
    assert float(row["time"]) == 0.5

    logged = list(READERS[log_format](str(folder / f"bus.{log_format}")))
    assert len(logged) == len(frames())
    for got, sent in zip(logged, frames()):
        # ASC writes microseconds; python-can's MF4 writer stores times less the wall clock at its
        # start (~1.8e9 s), which leaves a few 1e-7 s of round-off on the rig's run times
        assert got.timestamp == pytest.approx(sent.timestamp, abs=1e-8 if log_format == "blf" else 1e-6)
        assert (got.arbitration_id, got.is_extended_id, got.is_remote_frame, got.dlc) == (
            sent.arbitration_id,
            sent.is_extended_id,
            sent.is_remote_frame,
            sent.dlc,
        )
        if not sent.is_remote_frame:
            assert bytes(got.data) == bytes(sent.data)

    events = [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines()]
    assert events == [
        {"time": 0.3, "source": "odrive.L", "name": "watchdog", "details": {"axis_error": 0x01000000, "state": 1}}
    ]

    on_disk = json.loads((folder / "summary.json").read_text())
    assert on_disk == summary
    for field in ("status", "error", "scenario", "started_utc", "wall_time", "sim_time", "metrics", "faults"):
        assert field in on_disk, field
    assert (on_disk["status"], on_disk["error"], on_disk["scenario"]) == ("completed", None, "default")
    assert (on_disk["rows"], on_disk["frames"], on_disk["events"], on_disk["sim_time"]) == (11, 5, 1, 1.0)
    assert on_disk["realtime"] == {"late_steps": 0}  # the master's part is merged in
    assert "report_error" not in on_disk and "close_error" not in on_disk


def test_summary_carries_the_metrics(tmp_path: Path, scenario: Scenario) -> None:
    metrics = Metrics(scenario.bus.bitrate)
    with RunRecord(tmp_path / "run", scenario, COLUMNS, metrics=metrics) as record:
        for k in range(1001):
            t = k * 0.001
            values = plant_values(t)
            metrics.plant_step(t, values, v_ref=0.5, theta_ref=0.1 * t)
            record.plant_row(t, [values[c] for c in COLUMNS])
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())["metrics"]
    assert summary["slip"]["events"] == 1
    assert summary["control_effort"]["tau_R"] == pytest.approx(4.0)  # (-2 N m)^2 for 1 s
    assert summary["fell"] is False
    assert set(summary["bus"]) >= {"load_worst", "load_mean", "per_id", "frames"}


def test_an_exception_leaves_a_readable_record_with_status_error(tmp_path: Path, scenario: Scenario) -> None:
    folder = tmp_path / "run"
    with pytest.raises(RuntimeError, match="plant exploded"):  # noqa: PT012 - the record is written then fails
        with RunRecord(folder, scenario, COLUMNS) as record:
            write_run(record, rows=3)
            raise RuntimeError("plant exploded")
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["status"] == "error"
    assert summary["error"] == "RuntimeError: plant exploded"
    assert len(read_plant_csv(folder / "plant.csv", ["time"])["time"]) == 3
    assert len(list(can.BLFReader(str(folder / "bus.blf")))) == len(frames())
    assert len((folder / "events.jsonl").read_text().splitlines()) == 1
    assert (folder / "report.png").stat().st_size > 0


def test_ctrl_c_is_recorded_as_interrupted(tmp_path: Path, scenario: Scenario) -> None:
    with pytest.raises(KeyboardInterrupt):  # noqa: PT012 - the record is written then fails
        with RunRecord(tmp_path / "run", scenario, COLUMNS) as record:
            write_run(record, rows=2)
            raise KeyboardInterrupt
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["status"] == "interrupted"


def test_close_is_idempotent(tmp_path: Path, scenario: Scenario) -> None:
    with RunRecord(tmp_path / "run", scenario, COLUMNS) as record:
        first = record.close({"status": "completed"})
        assert record.close({"status": "error"}) is first
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["status"] == "completed"


def test_plant_csv_is_flushed_every_simulated_second(tmp_path: Path, scenario: Scenario) -> None:
    with RunRecord(tmp_path / "run", scenario, COLUMNS) as record:
        write_run(record, rows=25, step=0.1)  # 0 .. 2.4 s: flushed at 1.0 and 2.0
        on_disk = (tmp_path / "run" / "plant.csv").read_text().splitlines()
        assert len(on_disk) >= 1 + 21
        assert read_plant_csv(tmp_path / "run" / "plant.csv", ["time"])["time"][-1] >= 2.0


def test_a_used_folder_is_refused(tmp_path: Path, scenario: Scenario) -> None:
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "plant.csv").write_text("old")
    with pytest.raises(FileExistsError):
        RunRecord(tmp_path / "run", scenario, COLUMNS)


def test_run_folder_names(tmp_path: Path) -> None:
    first = run_folder("my scenario", tmp_path)
    assert first.parent == tmp_path
    assert first.name.endswith("-my-scenario") and len(first.name.split("-")[0]) == 8
    first.mkdir()
    second = run_folder("my scenario", tmp_path)  # within the same second: first.name + "-2"
    assert second != first and not second.exists()


def test_wrong_row_length_is_an_error(tmp_path: Path, scenario: Scenario) -> None:
    with RunRecord(tmp_path / "run", scenario, COLUMNS) as record:
        with pytest.raises(ValueError, match="values for"):
            record.plant_row(0.0, [0.0])


# -- bus load ----------------------------------------------------------------------------------------


def test_frame_bits_by_hand() -> None:
    # 8 data bytes: 44 + 64 = 108 bits, + 3 intermission = 111; stuffable 34 + 64 = 97 bits,
    # floor(96 / 4) = 24 stuff bits at worst: 135 (the figures of docs/can-message-set.md).
    assert frame_bits(8) == 135
    assert frame_bits(8) - (34 + 64 - 1) // 4 == 111
    assert frame_bits(0) == 44 + 3 + 33 // 4 == 55
    assert frame_bits(4) == 44 + 32 + 65 // 4 + 3 == 95
    assert frame_bits(8, is_remote=True) == frame_bits(0)  # a remote frame carries no data
    assert frame_bits(15) == frame_bits(8)  # classic CAN: DLC 9-15 means 8 bytes
    assert frame_bits(8, is_extended_id=True) == 64 + 64 + (54 + 64 - 1) // 4 + 3 == 160
    assert frame_bits(0, is_error=True) == 23


def test_bus_load_of_1000_eight_byte_frames_per_second() -> None:
    # 1000 frames/s x 135 bits = 135 000 bit/s of 1 Mbit/s: 13.5 % in every 100 ms window.
    metrics = Metrics(bitrate=1_000_000)
    for k in range(2000):
        metrics.frame((k + 0.5) / 1000, 0x109, 8)
    for k in range(2001):
        metrics.plant_step(k / 1000, plant_values(k / 1000), 0.5, 0.0)  # the run lasts 2 s
    bus = metrics.summary()["bus"]
    starts, loads = metrics.bus_load_series()
    assert len(loads) == 20 and starts[-1] == pytest.approx(1.9)
    assert loads == pytest.approx(np.full(20, 0.135))
    assert bus["load_worst"] == pytest.approx(0.135)
    assert bus["load_mean"] == pytest.approx(0.135)
    assert bus["per_id"]["0x109"] == {"count": 2000, "period": pytest.approx(0.001), "bits": 2000 * 135}


def test_bus_load_windows_and_worst_case() -> None:
    metrics = Metrics(bitrate=500_000)
    for k in range(10):  # window 0: 10 x 135 + 10 x 95 bits = 2300 bits of 50 000
        metrics.frame(0.001 * k, 0x109, 8)
        metrics.frame(0.001 * k, 0x12E, 4)
    metrics.frame(0.3, 0x103, 8, is_remote=True)  # window 3: 55 bits, windows 1, 2 empty
    metrics.frame(0.35, 0x000, 0, is_error=True)  # and an error frame, 23 bits
    metrics.frame(0.45, 0x109, 8)  # ends the run inside window 4, which is left out
    _, loads = metrics.bus_load_series()
    assert loads == pytest.approx([2300 / 50_000, 0.0, 0.0, (55 + 23) / 50_000])
    bus = metrics.summary()["bus"]
    assert (bus["load_worst"], bus["load_worst_at"]) == (pytest.approx(0.046), 0.0)
    assert bus["load_mean"] == pytest.approx((2300 + 55 + 23 + 135) / (500_000 * 0.45))
    assert (bus["frames"], bus["error_frames"]) == (23, 1)
    assert bus["per_id"]["0x103"]["period"] is None


# -- other metrics -----------------------------------------------------------------------------------


def test_tracking_after_settling_slips_and_fall() -> None:
    metrics = Metrics(bitrate=1_000_000, settling_time=1.0)
    for k in range(3001):
        t = k / 1000
        values = plant_values(t)
        values.update(alpha=0.5 if t < 1.0 else 0.1, theta=0.2 + 2 * math.pi, v=0.75)
        values.update(slipping=(0.5 <= t < 0.7) or (2.0 <= t < 2.1), fallen=t >= 2.5, friction_use=min(t, 1.2))
        metrics.plant_step(t, values, v_ref=0.5, theta_ref=0.0)
    s = metrics.summary()
    assert s["tilt"] == pytest.approx({"max": 0.1, "rms": 0.1})  # the 0.5 before settling is not counted
    assert s["heading_error"] == pytest.approx({"max": 0.2, "rms": 0.2})  # a full turn is no error
    assert s["velocity_error"] == pytest.approx({"max": 0.25, "rms": 0.25})
    assert s["slip"] == {"events": 2, "time": pytest.approx(0.3)}
    assert (s["fell"], s["fall_time"]) == (True, 2.5)
    assert s["friction_use_peak"] == 1.2
    assert s["torque_peak"] == {"tau_L": 1.0, "tau_R": 2.0}
    assert s["control_effort"] == pytest.approx({"tau_L": 3.0, "tau_R": 12.0})


# -- report ------------------------------------------------------------------------------------------


def test_report_is_a_png(tmp_path: Path, scenario: Scenario) -> None:
    metrics = Metrics(scenario.bus.bitrate)
    folder = tmp_path / "run"
    with RunRecord(folder, scenario, COLUMNS, metrics=metrics) as record:
        for k in range(12001):  # more rows than the envelope keeps, to exercise it
            t = k * 0.0002
            values = plant_values(t)
            metrics.plant_step(t, values, 0.5, 0.0)
            record.plant_row(t, [values[c] for c in COLUMNS])
            if k % 5 == 0:
                msg = can.Message(timestamp=t, arbitration_id=0x109, data=bytes(8), is_extended_id=False)
                record.frame(msg)
                metrics.frame(t, msg.arbitration_id, msg.dlc)
    png = folder / "report.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.stat().st_size > 10_000
    assert "report_error" not in json.loads((folder / "summary.json").read_text())


def test_reading_a_block_at_a_time_gives_the_whole_series_envelope(tmp_path: Path, scenario: Scenario) -> None:
    """The report's streamed reduction equals the envelope of the whole series read at once,
    for a column and for a rate (whose backward difference spans the blocks' seams)."""
    rng = np.random.default_rng(4)
    n = 23_457
    t = np.arange(n) * 1e-3
    cols = {"alpha": rng.standard_normal(n), "tau_L": np.cumsum(rng.standard_normal(n))}
    path = tmp_path / "plant.csv"
    with open(path, "w") as f:
        f.write("time,alpha,tau_L\n")
        f.writelines(
            f"{a!r},{b!r},{c!r}\n" for a, b, c in zip(t.tolist(), cols["alpha"].tolist(), cols["tau_L"].tolist())
        )
        f.write("23.457,0.1")  # a last line cut short by a crash is not a row
    reduced = reduce_plant(path, scenario, ["alpha", "tau_L"], ["tau_L_rate"], max_points=500, block_rows=1_000)
    whole = {"time": t, **cols}
    expected = {"alpha": cols["alpha"], "tau_L": cols["tau_L"], "tau_L_rate": DERIVED["tau_L_rate"](whole, scenario)}
    for name, y in expected.items():
        te, ye = reduced[name]
        xe, ze = envelope(t, y, max_points=500)
        assert len(te) <= 500 and np.array_equal(te, xe) and np.allclose(ye, ze, rtol=0, atol=1e-9), name
        assert ye.max() == pytest.approx(y.max()) and ye.min() == pytest.approx(y.min())


def test_report_survives_a_cut_last_line_and_no_rows(tmp_path: Path, scenario: Scenario) -> None:
    folder = tmp_path / "run"
    folder.mkdir()
    header = ",".join(["time", *COLUMNS])
    row = ",".join(["0.0"] * (1 + len(COLUMNS)))
    (folder / "plant.csv").write_text(f"{header}\n{row}\n{row}\n0.3,1.2")
    assert len(read_plant_csv(folder / "plant.csv", ["time"])["time"]) == 2
    assert write_report(folder, scenario, None).stat().st_size > 0
    (folder / "plant.csv").write_text(header + "\n")
    assert write_report(folder, scenario, Metrics(1_000_000)).read_bytes()[:4] == b"\x89PNG"


# -- MF4 ---------------------------------------------------------------------------------------------


def test_an_mf4_bus_log_decodes_with_cantools_and_agrees_with_the_plant(tmp_path: Path, plant_fmu2: Path) -> None:
    """A real run driving off at 0.2 s, its bus logged as MF4: python-can reads every frame back,
    cantools decodes them with the project's DBC files, and each drive's encoder estimate is its
    wheel angle in plant.csv, in turns, quantised to 1/8192 turn (as the BLF test in test_rig)."""
    scenario = load_scenario(
        "default",
        ["rig.duration=1.5", "rig.telemetry=false", "bus.log_format='mf4'", "reference.steps=[{ t = 0.2, v = 0.5 }]"],
    )
    result = run_scenario(scenario, out=tmp_path / "mf4", report=False)
    assert result.completed and (tmp_path / "mf4" / "bus.mf4").is_file()
    db = cantools.database.Database()
    for dbc in sorted(DBC_DIR.glob("*.dbc")):
        db.add_dbc_file(dbc)
    logged = list(can.MF4Reader(str(tmp_path / "mf4" / "bus.mf4")))
    assert len(logged) == result.summary["frames"], "every frame, to the end of the log"
    estimates: dict[str, list[tuple[float, float]]] = {"L": [], "R": []}
    for msg in logged:
        if msg.is_error_frame or msg.is_remote_frame:
            continue
        m = db.get_message_by_frame_id(msg.arbitration_id)
        if m.name.endswith("_Get_Encoder_Estimates"):
            side = {"ODrive_L": "L", "ODrive_R": "R"}[m.senders[0]]
            estimates[side].append((msg.timestamp, m.decode(msg.data)["Pos_Estimate"]))
    plant = read_plant_csv(tmp_path / "mf4" / "plant.csv", ["time", "phi_L", "phi_R", "phi_dot_L", "phi_dot_R"])
    period = db.get_message_by_name("Axis8_Get_Encoder_Estimates").cycle_time / 1000
    for side in ("L", "R"):
        assert len(estimates[side]) == pytest.approx(1.5 / period, abs=2)
        assert np.max(np.abs(plant[f"phi_{side}"])) > 0.2, "the wheels turned (some 270 encoder counts)"
        for t, turns in estimates[side]:
            phi = float(np.interp(t, plant["time"], plant[f"phi_{side}"]))
            slack = abs(float(np.interp(t, plant["time"], plant[f"phi_dot_{side}"]))) * 1e-3 / (2 * math.pi)
            assert turns == pytest.approx(phi / (2 * math.pi), abs=1 / 8192 + slack + 1e-9), (side, t)


# The command line in a process of its own, as `wiprig` starts: one command that imports python-can
# (asammdf kept out of it: can_dbc/mf4.py), then a run that logs MF4; what it saw, as JSON.
MF4_CLI = """
import contextlib, io, json, sys
from rig.cli import main

with contextlib.redirect_stdout(io.StringIO()):
    main(["scenario", "default"])
seen = {"can": "can" in sys.modules, "asammdf": "asammdf" in sys.modules}
seen["status"] = main(["run", "--duration", "0.3", "--no-telemetry", "--set", "bus.log_format='mf4'", "--out", sys.argv[1]])
from rig.record.reader import RunReader

seen["frames"] = sum(len(s) for s in RunReader(sys.argv[1]).frames.values())
print(json.dumps(seen))
"""


def test_the_command_line_starts_without_asammdf_and_still_writes_and_reads_mf4(tmp_path: Path) -> None:
    """asammdf (with pandas and sympy: a second of every start-up) is not loaded with python-can in a
    command-line process, and a run there that logs MF4 still leaves a bus log that reads back:
    every frame the summary counts, decoded by name."""
    out = tmp_path / "run"
    p = subprocess.run(
        [sys.executable, "-c", MF4_CLI, str(out)], capture_output=True, text=True, timeout=300, check=False
    )
    assert p.returncode == 0, p.stderr[-3000:]
    seen = json.loads(p.stdout.strip().splitlines()[-1])
    assert seen["can"] and not seen["asammdf"] and seen["status"] == 0, seen
    frames = json.loads((out / "summary.json").read_text())["frames"]
    assert seen["frames"] == frames > 100, (seen, frames)


# -- tracking figures of a run that ends before they are counted ---------------------------------------


def test_tracking_figures_are_null_for_a_run_no_longer_than_the_settling_time() -> None:
    """Tilt, heading and velocity error are counted after the settling time: a run that ends by
    then has none (None, null in summary.json), not a 0 that reads like a perfect run."""

    def summary(t_end: float) -> dict:
        metrics = Metrics(bitrate=1_000_000, settling_time=1.0)
        for k in range(round(t_end / 1e-3) + 1):
            values = plant_values(k * 1e-3)
            metrics.plant_step(k * 1e-3, values, v_ref=0.4, theta_ref=0.0)
        return metrics.summary()

    short, longer = summary(1.0), summary(1.01)
    assert (short["tilt"], short["heading_error"], short["velocity_error"]) == (None, None, None)
    assert short["torque_peak"] == {"tau_L": 1.0, "tau_R": 2.0}, "the whole-run figures are still there"
    assert longer["velocity_error"] == pytest.approx({"max": 0.1, "rms": 0.1}), "v = 0.5 against 0.4"


def test_a_two_second_run_has_null_tracking_figures_that_readers_cope_with(tmp_path: Path, plant_fmu2: Path) -> None:
    result = run_scenario(
        load_scenario("default", [f"rig.duration={SETTLING_TIME}", "rig.telemetry=false"]), out=tmp_path / "short"
    )
    on_disk = json.loads((tmp_path / "short" / "summary.json").read_text())
    assert on_disk["status"] == "completed"
    assert [on_disk["metrics"][k] for k in ("tilt", "heading_error", "velocity_error")] == [None, None, None]
    assert "report_error" not in on_disk and (tmp_path / "short" / "report.png").stat().st_size > 10_000
    assert "tilt and tracking errors n/a" in summary_text(result.summary)


def test_a_short_runs_junit_properties_carry_the_null_tilt(pytester: pytest.Pytester, plant_fmu2: Path) -> None:
    pytester.makepyfile(
        test_short="""
        import pytest

        @pytest.mark.rig_scenario("default", "rig.duration=1.5", "rig.telemetry=false")
        def test_short(rig_run):
            rig_run().signal("alpha").stays_within(0.01)
    """
    )
    result = pytester.runpytest_subprocess("--junitxml=report.xml")
    result.assert_outcomes(passed=1)
    xml = (pytester.path / "report.xml").read_text()
    assert '<property name="rig_run0_tilt_max" value="None"' in xml
    assert '<property name="rig_run0_status" value="completed"' in xml


# -- a full disk --------------------------------------------------------------------------------------
# RLIMIT_FSIZE, with SIGXFSZ ignored, makes every write past a file size fail with EFBIG the way a
# full disk fails it with ENOSPC, without root; it is set in a child process, after the imports.

LIMITED = """
import resource, signal, sys
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
from rig.cli import main
resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[1]), resource.RLIM_INFINITY))
sys.exit(main(sys.argv[2:]))
"""

RECORD_THEN_FULL = """
import json, resource, signal, sys
from pathlib import Path
import can
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
from rig.errors import RecordError
from rig.record.writer import RunRecord
from rig.scenario import load_scenario
folder, limit, mode = Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
record = RunRecord(folder, load_scenario("default"), ["alpha", "theta", "v"], report=False)
if mode == "at close":  # 2.5 s of a run written, then the disk fills: nothing can grow any more
    for k in range(2500):
        t = k * 1e-3
        record.plant_row(t, [0.1 * t, 0.2, 1 / 3])
        for node in (8, 9, 10):  # three frames a step: a container (128 kB of objects) in about 0.9 s
            record.frame(can.Message(timestamp=t, arbitration_id=node << 5 | 9, data=bytes(8), is_extended_id=False))
        if k % 5 == 0:
            record.controller(t, "lqr", {"u": t, "x": 2 * t})
        if k % 500 == 0:
            record.event(t, "rig", "tick", k=k)
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))
    print(json.dumps(record.close({"status": "interrupted"})))
else:  # frames only, until the bus log reaches the limit
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))
    sent = 0
    try:
        while True:
            record.frame(can.Message(timestamp=sent * 1e-4, arbitration_id=0x100 + sent % 256,
                                     data=sent.to_bytes(8, "little"), is_extended_id=False))
            sent += 1
    except RecordError as e:
        print(json.dumps({"sent": sent, **record.close({"status": "error", "error": str(e)})}))
"""


def limited(code: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=600, check=False)


def assert_whole_lines(path: Path) -> list[list[str]]:
    """Every line of a record CSV complete: ends with a newline and has the header's fields."""
    text = path.read_text()
    assert text.endswith("\n"), f"{path.name} ends mid-row"
    rows = [line.split(",") for line in text.splitlines()]
    assert all(len(row) == len(rows[0]) for row in rows), path.name
    [float(cell) for row in rows[1:] for cell in row]  # every cell a number
    return rows


TOO_LARGE = os.strerror(errno.EFBIG)  # "File too large": EFBIG's text, as ENOSPC's is "No space left on device"


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_disk_that_fills_mid_run_ends_it_with_an_error_and_readable_files(
    tmp_path: Path, plant_fmu2: Path, mode: str
) -> None:
    """plant.csv (about 140 bytes a row) reaches 250 kB first, at its second write of 1000 rows:
    the run ends there with status error, the CLI exits 4 naming the file and the reason, and
    every file is readable to its end. In real time the write fails on the record's writer thread
    and the loop raises it at its next step."""
    folder = tmp_path / "full"
    done = limited(
        LIMITED,
        "250000",
        "run",
        "default",
        "--duration",
        "5",
        "--mode",
        mode,
        "--out",
        str(folder),
        "--no-telemetry",
        "--quiet",
    )
    assert done.returncode == 4, done.stderr
    error = f"record: {folder / 'plant.csv'} could not be written: {TOO_LARGE}"
    assert f"the run could not be completed: {error}" in done.stderr
    summary = json.loads((folder / "summary.json").read_text())
    assert (summary["status"], summary["error"]) == ("error", error)
    assert 1.0 < summary["sim_time"] < 5.0, "it ended when the write failed"
    rows = assert_whole_lines(folder / "plant.csv")
    times = np.array([float(row[0]) for row in rows[1:]])
    assert len(times) >= 1000 and np.all(np.diff(times) > 0) and times[-1] <= summary["sim_time"]
    assert_whole_lines(folder / "controller.csv")
    logged = list(can.BLFReader(str(folder / "bus.blf")))
    assert len(logged) == summary["frames"], "the bus log closed: every frame reads back, to its end"
    events = [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines()]
    assert events[-1]["name"] == "run_end" and events[-1]["time"] == pytest.approx(summary["sim_time"])
    assert not list(folder.glob("*.partial")), "no half-written summary or picture left behind"


def test_a_disk_full_at_close_leaves_each_file_whole_and_says_the_summary_is_missing(tmp_path: Path) -> None:
    """Nothing can grow (a 1-byte limit) when the record closes: the buffered rows, the bus log's
    last container, summary.json cannot be written. Each file ends where its last whole write did,
    and stderr says the summary is missing and how the run ended."""
    folder = tmp_path / "full"
    done = limited(RECORD_THEN_FULL, str(folder), "1", "at close")
    assert done.returncode == 0, done.stderr
    missing = f"wiprig: {folder / 'summary.json'} could not be written: {TOO_LARGE}; the run ended interrupted"
    assert missing in done.stderr
    summary = json.loads(done.stdout)
    assert f"{folder / 'plant.csv'} could not be written: {TOO_LARGE}" in summary["close_error"]
    assert f"{folder / 'bus.blf'} could not be written: {TOO_LARGE}" in summary["close_error"]
    left = ["bus.blf", "controller.csv", "events.jsonl", "plant.csv", "scenario.toml"]
    assert sorted(p.name for p in folder.iterdir()) == left, "no summary, no half-written one"
    rows = assert_whole_lines(folder / "plant.csv")
    assert len(rows) - 1 == 2000, "the two whole writes of 1000 rows; the last 500 were still buffered"
    assert len(assert_whole_lines(folder / "controller.csv")) > 1
    logged = list(can.BLFReader(str(folder / "bus.blf")))
    assert 0 < len(logged) < 3 * 2500, "the containers written whole; the one still buffered is lost"
    assert [m.timestamp for m in logged] == pytest.approx([(k // 3) * 1e-3 for k in range(len(logged))])
    assert [json.loads(line)["details"]["k"] for line in (folder / "events.jsonl").read_text().splitlines()] == [
        0,
        500,
        1000,
        1500,
        2000,
    ]


def test_a_bus_log_that_fills_up_is_cut_back_to_its_last_whole_container(tmp_path: Path) -> None:
    folder = tmp_path / "full"
    done = limited(RECORD_THEN_FULL, str(folder), "60000", "frames")
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["error"] == f"{folder / 'bus.blf'} could not be written: {TOO_LARGE}"
    assert "close_error" not in summary, "the bus log was closed and cut when its write failed"
    logged = list(can.BLFReader(str(folder / "bus.blf")))
    assert 1000 < len(logged) < summary["sent"], "the whole containers, none of the half one"
    for k, msg in enumerate(logged):  # a prefix of what was sent, frame for frame
        assert (msg.arbitration_id, bytes(msg.data), msg.timestamp) == (
            0x100 + k % 256,
            k.to_bytes(8, "little"),
            pytest.approx(k * 1e-4),
        )
    assert json.loads((folder / "summary.json").read_text())["status"] == "error"
