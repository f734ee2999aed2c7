"""The CiA 402 profile: the EDS, the power state machine against canopen's own tables, the
emulated drive's SDO, NMT, PDO and watchdog behaviour frame by frame, and canopen's master
side, written as a user would, driving the drive in a real-time rig run."""

from __future__ import annotations

import json
import logging
import struct
import threading
import time
import warnings
from pathlib import Path

import can
import canopen
import numpy as np
import pytest
from canopen.profiles.p402 import State402
from canopen.sdo import SdoAbortedError
from profile_runs import balanced_default_run

from can_dbc.codec import Frame
from rig.devices.cia402 import EDS, Cia402Drive
from rig.devices.cia402_states import State, statusword, transition
from rig.errors import ScenarioError, WiprigError
from rig.loop.run import run_scenario
from rig.record.reader import read_csv
from rig.scenario import load_scenario, with_faults

NAMES = {s: s.name.replace("_", " ") for s in State}  # canopen's names of the states


def test_eds_loads_in_canopens_import_without_warnings(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.DEBUG - 1, logger="canopen"), warnings.catch_warnings():
        warnings.simplefilter("error")
        od = canopen.import_od(str(EDS), 5)
    assert [r for r in caplog.records if r.levelno >= logging.WARNING] == []
    for index in (0x1000, 0x1001, 0x1017, 0x1018, 0x1400, 0x1600, 0x1800, 0x1A00, 0x6040, 0x6041, 0x6060, 0x6061):
        assert index in od
    for index in (0x6064, 0x606C, 0x6071, 0x6072, 0x6076, 0x6077, 0x6502):
        assert index in od
    assert od[0x1800][1].default == 0x185 and od[0x1400][1].default == 0x205  # $NODEID resolved
    assert od[0x6502].default == 1 << 9  # cyclic synchronous torque only


def test_statuswords_are_what_canopens_master_reads_as_each_state() -> None:
    for state in State:
        word = statusword(state)
        (name,) = [n for n, (mask, bits) in State402.SW_MASK.items() if word & mask == bits]
        assert name == NAMES[state]


def test_every_controlword_transition_of_canopens_table_is_the_standards() -> None:
    states = {v: k for k, v in NAMES.items()}
    for (start, target), controlword in State402.TRANSITIONTABLE.items():
        if start in ("START", "NOT READY TO SWITCH ON", "FAULT REACTION ACTIVE"):
            continue  # the drive's own transitions (0, 1, 14), not commands
        new, taken = transition(states[start], controlword, previous=0)
        assert new == states[target] and taken, (start, target)
    # torque only in OPERATION ENABLED: a command with no transition changes nothing
    assert transition(State.SWITCH_ON_DISABLED, 0x0F, 0) == (State.SWITCH_ON_DISABLED, ())
    assert transition(State.FAULT, 0x80, 0x80) == (State.FAULT, ())  # fault reset acts on the rising edge only
    assert transition(State.READY_TO_SWITCH_ON, 0x0F, 0) == (State.OPERATION_ENABLED, (3, 4))


# -- the drive, frame by frame -------------------------------------------------------------------

SDO_RX = 0x601


def _sdo(d: Cia402Drive, t: float, cs: int, index: int, sub: int, value: bytes = b"") -> bytes:
    """An expedited SDO request to node 1; the server's answer."""
    (answer,) = d.on_frame(Frame.of(t, SDO_RX, bytes([cs, index & 0xFF, index >> 8, sub]) + value.ljust(4, b"\0")), t)
    assert answer.arbitration_id == 0x581
    return bytes(answer.data)


def _abort(answer: bytes) -> int | None:
    return struct.unpack_from("<I", answer, 4)[0] if answer[0] == 0x80 else None


def test_boot_up_heartbeat_and_sdo_aborts() -> None:
    d = Cia402Drive("CiA402_L", node_id=1, heartbeat_period=0.1)
    boot = d.update(0.0, 0.0, 0.0)
    assert [(f.arbitration_id, bytes(f.data)) for f in boot] == [(0x701, b"\x00")]
    beats = d.update(0.35, 0.0, 0.0)
    assert [(f.timestamp, bytes(f.data)) for f in beats] == [
        (0.1, b"\x7f"),
        (0.2, b"\x7f"),
        (0.30000000000000004, b"\x7f"),
    ]
    assert _sdo(d, 0.4, 0x40, 0x1018, 2)[4:] == struct.pack("<I", 0x402)
    assert _abort(_sdo(d, 0.4, 0x2B, 0x6041, 0, b"\x0f\x00")) == 0x06010002  # read-only
    assert _abort(_sdo(d, 0.4, 0x2F, 0x6060, 0, b"\x01")) == 0x06090030  # a mode 0x6502 does not list
    assert _abort(_sdo(d, 0.4, 0x40, 0x2000, 0)) == 0x06020000  # no such object
    # TPDO 1 maps statusword, torque actual and mode display (40 bits): 32 more is 72 > 64
    assert _abort(_sdo(d, 0.4, 0x23, 0x1A00, 4, struct.pack("<I", 0x60640020))) is None
    assert _abort(_sdo(d, 0.4, 0x2F, 0x1A00, 0, b"\x04")) == 0x06040042
    assert _abort(_sdo(d, 0.4, 0x2F, 0x1A00, 0, b"\x09")) == 0x06090030  # it has 4 entries
    assert _abort(_sdo(d, 0.4, 0x23, 0x1600, 3, struct.pack("<I", 0x60410010))) == 0x06040041  # statusword into an RPDO


def _operational(d: Cia402Drive, t: float) -> None:
    d.on_frame(Frame.of(t, 0x000, b"\x01\x01"), t)


def _rpdo(d: Cia402Drive, t: float, controlword: int, torque: int, mode: int = 10) -> list[can.Message]:
    return d.on_frame(Frame.of(t, 0x201, struct.pack("<Hhb", controlword, torque, mode)), t)


def _sync(d: Cia402Drive, t: float) -> list[can.Message]:
    return d.on_frame(Frame.of(t, 0x080, b""), t)


def test_torque_only_in_operation_enabled_and_a_lost_rpdo_faults_on_time() -> None:
    d = Cia402Drive("CiA402_L", node_id=1, rated_torque=10.0, watchdog_timeout=0.05)
    d.update(0.0, 0.0, 0.0)
    _operational(d, 0.0)
    t, tpdo = 0.0, {}
    for k, cw in enumerate([0x06, 0x07, 0x07, 0x0F, 0x0F]):  # shutdown, switch on (stays), enable operation
        t = 0.005 * (k + 1)
        _rpdo(d, t, cw, 250)
        tpdo = {f.arbitration_id: bytes(f.data) for f in _sync(d, t)}
        d.update(t, 0.0, 0.0)
        if cw != 0x0F:
            assert d.torque == 0.0 and struct.unpack("<Hhb", tpdo[0x181])[1] == 0
    assert struct.unpack("<Hhb", tpdo[0x181]) == (statusword(State.OPERATION_ENABLED), 250, 10)
    assert d.torque == pytest.approx(2.5)  # 250 per mille of 10 N m
    last_rpdo, frames = t, []
    for k in range(1, 10):  # SYNC goes on, the RPDOs stop: the RPDO deadline (50 ms)
        t = last_rpdo + 0.001 * k
        frames += d.update(t, 0.0, 0.0)
        assert d.armed
    for k in range(10, 60):
        t = last_rpdo + 0.001 * k
        frames += (_sync(d, t) if k % 5 == 0 else []) + d.update(t, 0.0, 0.0)
        if not d.armed:
            break
    emcy = [(f.timestamp, bytes(f.data[:3])) for f in frames if f.arbitration_id == 0x081]
    assert emcy == [(pytest.approx(last_rpdo + 0.05), struct.pack("<HB", 0x8250, 0x11))]
    assert d.state == State.FAULT_REACTION_ACTIVE and d.torque == 0.0
    d.update(t + 0.001, 0.0, 0.0)
    assert d.state == State.FAULT
    _rpdo(d, t + 0.002, 0x80, 0)  # fault reset, taken at the next SYNC
    (reset,) = [f for f in _sync(d, t + 0.003) if f.arbitration_id == 0x081]
    assert bytes(reset.data[:3]) == b"\0\0\0" and d.state == State.SWITCH_ON_DISABLED


def test_nmt_stop_in_operation_enabled_is_a_fault_and_stops_pdos() -> None:
    d = Cia402Drive("CiA402_R", node_id=2)
    d.update(0.0, 0.0, 0.0)
    d.on_frame(Frame.of(0.0, 0x000, b"\x01\x00"), 0.0)  # start all nodes
    for k, cw in enumerate([0x06, 0x0F]):
        d.on_frame(Frame.of(0.01 * k, 0x202, struct.pack("<Hhb", cw, 0, 10)), 0.01 * k)
        d.on_frame(Frame.of(0.01 * k, 0x080, b""), 0.01 * k)
    assert d.armed
    d.on_frame(Frame.of(0.03, 0x000, b"\x02\x02"), 0.03)
    assert d.state == State.FAULT_REACTION_ACTIVE and d.nmt_state == "STOPPED"
    assert d.on_frame(Frame.of(0.04, 0x080, b""), 0.04) == []  # no TPDO in STOPPED
    assert d.on_frame(Frame.of(0.04, 0x602, bytes([0x40, 0x41, 0x60, 0, 0, 0, 0, 0])), 0.04) == []  # nor SDO


def test_an_rpdo_shorter_than_its_mapping_is_not_processed() -> None:
    d = Cia402Drive("CiA402_L", node_id=1)
    d.update(0.0, 0.0, 0.0)
    _operational(d, 0.0)
    (emcy,) = d.on_frame(Frame.of(0.001, 0x201, struct.pack("<Hh", 0x06, 0)), 0.001)  # no mode byte
    assert emcy.arbitration_id == 0x081 and bytes(emcy.data[:2]) == struct.pack("<H", 0x8210)
    _sync(d, 0.002)
    assert d.state == State.SWITCH_ON_DISABLED and d.counters["rpdo_length_error"] == 1


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["drives.profile=cia402", "drives.cia402.node_R=1"], "drives.cia402.node_R: node id 1 is also node_L"),
        (["drives.profile=cia402", "drives.cia402.node_L=128"], "drives.cia402.node_L"),
        (["drives.cia402.rated_torque=2"], "drives.cia402: only for profile 'cia402', not 'odrive'"),
    ],
)
def test_bad_cia402_fields_are_one_line_errors_naming_the_field(overrides: list[str], message: str) -> None:
    with pytest.raises(ScenarioError, match=message):
        load_scenario("default", overrides)


# -- canopen's master, as a user writes it, on a real-time rig ----------------------------------------


@pytest.mark.serial
def test_canopens_master_finds_configures_enables_and_commands_the_drive(built_fmus: None, tmp_path: Path) -> None:
    channel = "wiprig-cia402-user"  # no trailing digits: the BLF log takes them for a channel number
    scenario = load_scenario(
        "default",
        [
            "drives.profile=cia402",
            "drives.cia402.sync_loss_periods=40",  # a loaded machine may stall the real-time loop
            "rig.mode=realtime",
            "rig.duration=6",
            "rig.telemetry=false",
            f'bus.channel="{channel}"',
        ],
    )
    results: list = []
    rig = threading.Thread(
        target=lambda: results.append(run_scenario(scenario, controller="external", out=tmp_path / "run", report=False))
    )
    rig.start()
    network = canopen.Network()
    try:
        time.sleep(0.5)
        network.connect(interface=scenario.bus.interface, channel=channel)  # the rig's in-process bus
        network.scanner.search()
        time.sleep(0.3)
        assert {1, 2} <= set(network.scanner.nodes)

        node = canopen.BaseNode402(1, str(EDS))
        network.add_node(node)
        assert node.sdo[0x1018][2].raw == 0x402 and node.sdo[0x1000].raw == 0x00020192
        node.nmt.wait_for_heartbeat(timeout=1.0)
        node.setup_402_state_machine()  # reads the PDO configuration over SDO
        assert [v.index for v in node.tpdo[1]] == [0x6041, 0x6077, 0x6061]
        assert [v.index for v in node.tpdo[2]] == [0x6064, 0x606C]
        assert [v.index for v in node.rpdo[1]] == [0x6040, 0x6071, 0x6060]
        with pytest.raises(SdoAbortedError) as refused:
            node.sdo[0x6041].raw = 0x0F
        assert refused.value.code == 0x06010002

        network.sync.start(0.005)
        node.nmt.state = "OPERATIONAL"
        node.rpdo[1]["Controlword"].raw = 0
        node.rpdo[1]["Target torque"].raw = 0
        node.rpdo[1].start(0.005)
        node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
        node.state = "SWITCHED ON"
        node.rpdo[1]["Target torque"].raw = 500  # 5 N m: refused until OPERATION ENABLED
        time.sleep(0.1)
        assert node.tpdo_values[0x6077] == 0
        node.state = "OPERATION ENABLED"
        time.sleep(0.3)
        assert node.tpdo_values[0x6077] == 500
        node.rpdo[1].stop()  # the controller stops sending: the drive's RPDO deadline
        emcy = node.emcy.wait(0x8250, timeout=1.0)
        assert emcy is not None and emcy.register & 0x11 == 0x11
        node.check_statusword(timeout=0.5)
        assert node.state == "FAULT"
    finally:
        network.sync.stop()
        network.disconnect()
        rig.join()
    (result,) = results
    assert result.summary["status"] == "completed"

    folder = tmp_path / "run"
    events = [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines()]
    enabled = [
        e["time"] for e in events if e["source"] == "CiA402_L" and e["details"].get("state") == "OPERATION_ENABLED"
    ]
    (fault,) = [e["time"] for e in events if e["source"] == "CiA402_L" and e["name"] == "watchdog"]
    plant = read_csv(folder / "plant.csv", ["time", "tau_L", "tau_R"])
    t = plant["time"]
    assert np.all(plant["tau_L"][t < enabled[0]] == 0.0) and np.all(plant["tau_R"] == 0.0)
    on = (t > enabled[0] + 0.01) & (t < fault)
    assert on.sum() > 200 and np.all(plant["tau_L"][on] == pytest.approx(5.0))
    assert np.all(plant["tau_L"][t > fault + 0.002] == 0.0)

    od = canopen.import_od(str(EDS), 1)
    rpdos, emcys, tpdos = [], [], []
    with can.BLFReader(folder / "bus.blf") as log:
        for msg in log:
            if msg.arbitration_id == 0x201:
                rpdos.append(msg.timestamp)
            elif msg.arbitration_id == 0x081 and msg.data[:2] == b"\x50\x82":
                emcys.append(msg.timestamp)
            elif msg.arbitration_id == od[0x1800][1].default:
                tpdos.append((msg.timestamp, *struct.unpack("<Hhb", msg.data)))
    last_rpdo = max(r for r in rpdos if r < emcys[0])
    assert 0.1 <= emcys[0] - last_rpdo <= 0.1 + 0.02  # the configured deadline (drives.watchdog_timeout)
    # The log, decoded with the EDS's mapping, agrees with the plant: a TPDO samples the torque its
    # SYNC set, which the plant's next row records as its input. In real time a frame leaves a step
    # after the drive saw it, so TPDOs within a few steps of a state change are left out.
    step = scenario.rig.step
    changes = np.array([*enabled, fault])
    compared = 0
    for stamp, word, torque, _ in tpdos:
        k = int(np.searchsorted(t, stamp + step - 1e-9))
        if k < len(t) and abs(t[k] - stamp - step) < 1e-6 and np.abs(changes - stamp).min() > 3 * step:
            assert torque / 1000 * 10.0 == pytest.approx(plant["tau_L"][k]), (stamp, word)
            compared += 1
    assert compared > 100


# -- the rig's own controller node on CiA 402 -----------------------------------------------------------


def test_default_scenario_balances_and_tracks_on_cia402_and_the_bus_log_agrees_with_the_plant(
    built_fmus: None, tmp_path: Path
) -> None:
    scenario, s = balanced_default_run("cia402", tmp_path / "run")
    assert s["drives"]["L"]["state"] == State.OPERATION_ENABLED and s["drives"]["L"]["counters"]["arms"] == 1

    od = canopen.import_od(str(EDS), scenario.drives.cia402.node_L)
    cpr = scenario.drives.encoder_cpr
    plant = read_csv(tmp_path / "run" / "plant.csv", ["time", "phi_L", "phi_dot_L"])
    compared = 0
    with can.BLFReader(tmp_path / "run" / "bus.blf") as log:
        for msg in log:
            if msg.arbitration_id != od[0x1801][1].default:  # TPDO 2: position and velocity actual
                continue
            position, velocity = struct.unpack("<ii", msg.data)
            k = int(np.searchsorted(plant["time"], msg.timestamp - 1e-9))
            assert position / cpr * 2 * np.pi == pytest.approx(plant["phi_L"][k], abs=2 * 2 * np.pi / cpr)
            assert velocity / cpr * 2 * np.pi == pytest.approx(plant["phi_dot_L"][k], abs=0.05)
            compared += 1
    assert compared >= 0.99 * 200 * 60


def test_a_lost_controller_faults_the_drives_with_emcy_and_the_node_brings_them_back(
    built_fmus: None, tmp_path: Path
) -> None:
    scenario = load_scenario("default", ["drives.profile=cia402", "rig.telemetry=false", "rig.duration=8"])
    scenario = with_faults(scenario, ["drop:*:direction=rx:t=4-4.05"])  # no RPDO, no SYNC for 50 ms
    result = run_scenario(scenario, out=tmp_path / "run", report=False)
    assert result.summary["status"] == "completed" and not result.summary["metrics"]["fell"]
    events = [json.loads(line) for line in (tmp_path / "run" / "events.jsonl").read_text().splitlines()]
    left = [(e["time"], e["name"], e["details"]) for e in events if e["source"] == "CiA402_L" and e["time"] > 4]
    (lost,) = [(t, d) for t, name, d in left if name == "sync_lost"]
    assert lost[1]["emcy"] == 0x8700 and lost[0] == pytest.approx(4.0 + 3 * 0.005, abs=0.0051)
    states = [d["state"] for _, name, d in left if name == "state"]
    assert states[:6] == [
        "FAULT_REACTION_ACTIVE",
        "FAULT",
        "SWITCH_ON_DISABLED",
        "READY_TO_SWITCH_ON",
        "SWITCHED_ON",
        "OPERATION_ENABLED",
    ]
    emcys = [e for e in events if e["source"] == "controller" and e["name"] == "emcy"]
    assert {(e["details"]["node"], e["details"]["code"]) for e in emcys} >= {(1, 0x8700), (1, 0)}


def _left_events(folder: Path, after: float) -> list[tuple[float, str, dict]]:
    events = [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines()]
    return [(e["time"], e["name"], e["details"]) for e in events if e["source"] == "CiA402_L" and e["time"] > after]


def _emcy_frames(folder: Path, cob_id: int) -> list[tuple[float, int, int]]:
    with can.BLFReader(folder / "bus.blf") as log:
        return [(m.timestamp, *struct.unpack_from("<HB", m.data)) for m in log if m.arbitration_id == cob_id]


@pytest.mark.parametrize(
    "fault, emcy, event",
    [
        ("drive_error:L:t=3", 0x2310, "drive_error"),  # an internal error: EMCY, fault reaction, FAULT
        ("sync_lost:t=3-3.03", 0x8700, "sync_lost"),  # no SYNC for 30 ms: each drive faults after 15 ms
        ("nmt_stop:L:t=3", None, "nmt_left_operational"),  # STOPPED: no EMCY; the node restarts it
    ],
)
def test_cia402_faults_act_as_the_drive_would_and_the_node_brings_it_back(
    built_fmus: None, tmp_path: Path, fault: str, emcy: int | None, event: str
) -> None:
    scenario = load_scenario("default", ["drives.profile=cia402", "rig.telemetry=false", "rig.duration=6"])
    result = run_scenario(with_faults(scenario, [fault]), out=tmp_path / "run", report=False)
    assert result.summary["status"] == "completed" and not result.summary["metrics"]["fell"]
    left = _left_events(tmp_path / "run", after=2.999)
    (faulted,) = [t for t, name, _ in left if name == event]
    states = [d["state"] for _, name, d in left if name == "state"]
    assert states[:2] == ["FAULT_REACTION_ACTIVE", "FAULT"] and states[-1] == "OPERATION_ENABLED"
    frames = [(t, code) for t, code, _ in _emcy_frames(tmp_path / "run", 0x081) if t >= 3.0]
    if emcy is None:
        assert frames[0][1] == 0  # only the error reset, once the node restarted it and reset the fault
    else:
        assert frames[0] == (pytest.approx(faulted), emcy) and frames[1][1] == 0
    if fault.startswith("sync_lost"):
        assert faulted == pytest.approx(3.0 + 3 * 0.005, abs=0.0051)


@pytest.mark.parametrize(
    "overrides, message",
    [
        (
            ["drives.profile=cia402", 'fault=[{kind="estop"}]'],
            "fault.0.kind: estop faults need drives.profile 'odrive'",
        ),
        (["drives.profile=cia402", 'fault=[{kind="under_voltage", voltage=5.0}]'], "'odrive' or 'mit', not 'cia402'"),
        (['fault=[{kind="nmt_stop"}]'], "fault.0.kind: nmt_stop faults need drives.profile 'cia402', not 'odrive'"),
    ],
)
def test_faults_of_another_profile_say_so(overrides: list[str], message: str) -> None:
    with pytest.raises(ScenarioError, match=message):
        load_scenario("default", overrides)


def test_a_lost_sync_is_a_broadcast_and_names_both_drives(built_fmus: None, tmp_path: Path) -> None:
    scenario = load_scenario("default", ["drives.profile=cia402", "rig.telemetry=false", "rig.duration=1"])
    with pytest.raises(WiprigError, match=r"sync_lost.*drive: SYNC is a broadcast"):
        run_scenario(with_faults(scenario, ["sync_lost:L:t=0.5-0.6"]), out=tmp_path / "run", report=False)
