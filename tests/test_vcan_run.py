"""scripts/vcan-run: a command gets a real SocketCAN vcan0, its exit status comes back.

On a kernel without CAN (CI) the script boots a qemu guest, which is slow, so
all checks share ONE run: a small Python program inside checks vcan0, a
python-can round trip between two buses, a kernel receive filter and the
environment, prints the results as JSON on stdout and exits with status 3 on
purpose. Each test below asserts one part of that run.

Marker: `vcan_guest` (deselect with `-m "not vcan_guest"`). When the script
reports that this machine cannot provide vcan at all (exit 125, "cannot
provide vcan0 here"), the tests are skipped with its reason; set
VCAN_RUN_REQUIRE=1 to make that a failure instead. Any other infrastructure
failure (a guest that does not boot, no vcan0 in it) fails the tests.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
from vcan_guest import guest_env

pytestmark = pytest.mark.vcan_guest

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "vcan-run"
EXIT_STATUS = 3  # what the program inside exits with, on purpose
PROBE = "vcan-probe: value with spaces and 'quotes'"
BURST = 100

# Runs inside (the guest, or the host where it has vcan). Only stdout is JSON.
INSIDE = r"""
import json, os, shutil, socket, struct, subprocess, sys
import can

out = {"vcan_run": os.environ.get("VCAN_RUN"), "cwd": os.getcwd(),
       "virtual_env": os.environ.get("VIRTUAL_ENV"),
       "probe": os.environ.get("WIPRIG_VCAN_PROBE"),
       "unlisted": os.environ.get("WIPRIG_VCAN_UNLISTED")}

ip = shutil.which("ip") or next((p for p in ("/usr/sbin/ip", "/sbin/ip") if os.path.exists(p)), "ip")
r = subprocess.run([ip, "link", "show", "vcan0"], capture_output=True, text=True)
out["ip_link_show_vcan0"] = {"rc": r.returncode, "out": r.stdout + r.stderr}
out["vcan1"] = os.path.exists("/sys/class/net/vcan1")

def bus(**kw):
    return can.Bus(interface="socketcan", channel="vcan0", receive_own_messages=False, **kw)

tx, rx = bus(), bus()
flt = bus(can_filters=[{"can_id": 0x200, "can_mask": 0x7FF, "extended": False}])
try:
    # The filter the kernel holds for flt's socket (struct can_filter: id, mask).
    raw = flt.socket.getsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, 64)
    out["kernel_filters"] = [list(struct.unpack_from("=II", raw, i)) for i in range(0, len(raw), 8)]

    tx.send(can.Message(arbitration_id=0x123, data=bytes(range(8)), is_extended_id=False))
    m = rx.recv(timeout=10)
    out["roundtrip"] = None if m is None else {
        "id": m.arbitration_id, "data": list(m.data), "extended": m.is_extended_id}
    out["own_echo"] = tx.recv(timeout=0.5) is not None

    for i in range(BURST):
        tx.send(can.Message(arbitration_id=0x300 + i % 16, data=i.to_bytes(2, "little"), is_extended_id=False))
    got = []
    while len(got) < BURST:
        m = rx.recv(timeout=5)
        if m is None:
            break
        got.append(int.from_bytes(m.data, "little"))
    out["burst"] = got

    for can_id in (0x100, 0x200, 0x201):
        tx.send(can.Message(arbitration_id=can_id, data=b"\x01", is_extended_id=False))
    seen = []
    m = flt.recv(timeout=10)
    while m is not None:
        seen.append(m.arbitration_id)
        m = flt.recv(timeout=0.5)
    out["filtered_ids"] = seen
finally:
    for b in (tx, rx, flt):
        b.shutdown()

print(json.dumps(out))
print("vcan-run test: checks done", file=sys.stderr)
sys.exit(EXIT_STATUS)
""".replace("EXIT_STATUS", str(EXIT_STATUS)).replace("BURST", str(BURST))


@dataclass
class Run:
    rc: int
    stdout: str
    stderr: str
    seconds: float

    def explain(self) -> str:
        return f"exit {self.rc} after {self.seconds:.0f} s\n--- stdout\n{self.stdout}\n--- stderr\n{self.stderr}"


def infrastructure_reason(stderr: str) -> str:
    lines = [line for line in stderr.splitlines() if line.startswith("vcan-run:")]
    return " | ".join(lines[-3:]) or stderr.strip()[-500:]


@pytest.fixture(scope="module")
def inside() -> Run:
    """The one run of INSIDE under scripts/vcan-run."""
    env = guest_env(
        {**os.environ, "WIPRIG_VCAN_PROBE": PROBE, "WIPRIG_VCAN_UNLISTED": "must not be passed"}, "WIPRIG_VCAN_PROBE"
    )
    env.setdefault("VCAN_RUN_TIMEOUT", "600")
    t0 = time.monotonic()
    try:
        p = subprocess.run(
            [str(SCRIPT), sys.executable, "-c", INSIDE],
            cwd=ROOT,
            env=env,
            stdin=subprocess.DEVNULL,
            capture_output=True,
            text=True,
            timeout=1800,
        )
    except subprocess.TimeoutExpired as e:
        pytest.fail(f"scripts/vcan-run did not finish in {e.timeout} s")
    run = Run(p.returncode, p.stdout, p.stderr, time.monotonic() - t0)
    if run.rc == 125:
        reason = infrastructure_reason(run.stderr)
        if "cannot provide vcan0 here" in run.stderr and not os.environ.get("VCAN_RUN_REQUIRE"):
            pytest.skip(reason)
        pytest.fail(f"scripts/vcan-run infrastructure failure: {reason}\n{run.explain()}")
    return run


@pytest.fixture(scope="module")
def results(inside: Run) -> dict:
    """INSIDE's JSON: stdout must be exactly that (no kernel console, no stray output)."""
    try:
        return json.loads(inside.stdout)
    except ValueError:
        pytest.fail(f"stdout is not the JSON line the program printed\n{inside.explain()}")


def test_exit_status_comes_back(inside: Run) -> None:
    assert inside.rc == EXIT_STATUS, inside.explain()


def test_output_streams_to_stdout_and_stderr(inside: Run, results: dict) -> None:
    assert inside.stdout.count("\n") == 1, inside.explain()
    assert "vcan-run test: checks done" in inside.stderr, inside.explain()
    assert "checks done" not in inside.stdout


def test_vcan0_exists_inside(results: dict) -> None:
    ip = results["ip_link_show_vcan0"]
    assert ip["rc"] == 0, ip
    assert "vcan0" in ip["out"] and "link/can" in ip["out"], ip
    assert "UP" in ip["out"].split(">")[0], ip


def test_second_interface_vcan1(results: dict) -> None:
    if results["vcan_run"] == "native" and not results["vcan1"]:
        pytest.skip("the host has vcan0 but no vcan1")
    assert results["vcan1"]


def test_python_can_round_trip_between_two_buses(results: dict) -> None:
    assert results["roundtrip"] == {"id": 0x123, "data": list(range(8)), "extended": False}
    assert results["own_echo"] is False  # receive_own_messages=False: the sender does not get its frame
    assert results["burst"] == list(range(BURST))  # all of them, in order


def test_kernel_receive_filter_drops_non_matching_ids(results: dict) -> None:
    # the filter is in the kernel (the socket's CAN_RAW_FILTER), not python-can's software check
    assert results["kernel_filters"] == [[0x200, 0x7FF | 0x80000000]], results["kernel_filters"]
    # 0x123, the burst (0x300...), 0x100 and 0x201 were sent too: only 0x200 came through
    assert results["filtered_ids"] == [0x200]


def test_environment_and_working_directory(results: dict) -> None:
    assert results["vcan_run"] in ("guest", "native")
    assert results["cwd"] == str(ROOT)
    assert results["virtual_env"] == os.environ.get("VIRTUAL_ENV")
    assert results["probe"] == PROBE  # listed in VCAN_RUN_ENV: passed, quoting intact
    if results["vcan_run"] == "guest":
        assert results["unlisted"] is None  # the guest gets only the variables that matter
