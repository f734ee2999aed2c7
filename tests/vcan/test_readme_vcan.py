"""The README's vcan blocks, run as written on a real kernel's vcan0: on a host without CAN,
inside scripts/vcan-run's guest (tests/test_vcan_hil.py), like the rest of tests/vcan.

Each block runs as one bash script in a scratch folder holding the checkout's .venv and the
README's own pytest file (tests/readme_blocks.py), so a line that starts a process in the
background and a later `kill $!` work as a user typing them would see. A block passes when
the script exits 0 and what it ran did what the README says: every test of a pytest file
passed, and every `wiprig run` completed with the robot up.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest
from readme_blocks import Block, blocks, scratch
from vcan_guest import HIL_FILE_LANE

pytestmark = pytest.mark.vcan

BLOCKS = blocks()
SLOWDOWN = max(1.0, float(os.environ.get("VCAN_RUN_SLOWDOWN") or 1))


def runs_a_pytest_file(block: Block) -> bool:
    return any(c.split()[0].endswith("pytest") for c in block.commands())


# The README's HIL file (three rig runs, one after another) is the longest of the guest's tests:
# it has a lane to itself, beside the rest (tests/vcan_guest.py: LANES).
VCAN_BLOCKS = [
    pytest.param(b, id=b.id, marks=[pytest.mark.vcan_lane(HIL_FILE_LANE)] if runs_a_pytest_file(b) else [])
    for b in BLOCKS
    if b.mode == "vcan"
]


@pytest.mark.parametrize("block", VCAN_BLOCKS)
def test_vcan_block_runs_as_written(block: Block, tmp_path: Path) -> None:
    folder = scratch(tmp_path, BLOCKS)
    script = "set -e\n" + "\n".join(block.commands())
    env = {**os.environ, "RUST_LOG": os.environ.get("RUST_LOG", "error")}
    p = subprocess.run(
        ["bash", "-c", script], cwd=folder, env=env, capture_output=True, text=True, timeout=900 * SLOWDOWN
    )
    assert p.returncode == 0, f"{block.id}: exited {p.returncode}\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}"
    for command in block.commands():
        words = command.split()
        if words[0].endswith("pytest"):
            pytest_file = next(b for b in BLOCKS if b.mode == "pytest" and b.argument == words[1])
            tests = pytest_file.body.count("\ndef test_")
            assert f"{tests} passed" in p.stdout, f"{block.id}: every test of {words[1]} passes\n{p.stdout[-3000:]}"
        elif words[0].endswith("wiprig") and words[1] == "run":
            summaries = [json.loads(s.read_text()) for s in folder.glob("runs/*/summary.json")]
            assert summaries, f"{block.id}: `{command}` left a record\n{p.stdout[-3000:]}"
            for s in summaries:
                assert s["status"] == "completed" and not s["metrics"]["fell"], (block.id, s["status"], s["error"])
