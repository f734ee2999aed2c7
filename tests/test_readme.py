"""Every command and code block of the README runs here, as written, so the README cannot drift.

How each block runs is said in the README itself (tests/readme_blocks.py); the vcan
blocks run inside the qemu guest (tests/vcan/test_readme_vcan.py).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from readme_blocks import ROOT, Block, blocks, scratch

BLOCKS = blocks()
HOST_MODES = ("sh", "repo", "with-rig", "pytest")
# s each telemetry line watches the rig before it is ended (the live view) or the rig is (a recording)
WATCH_S = 8
ENV = {**os.environ, "RUST_LOG": os.environ.get("RUST_LOG", "error")}


def _by_mode(*modes: str) -> list[Block]:
    return [b for b in BLOCKS if b.mode in modes]


def _run(command: str, cwd: Path, timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", "-c", command], cwd=cwd, env=ENV, capture_output=True, text=True, timeout=timeout)


def _completed_runs(folder: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted(folder.glob("runs/*/summary.json"))]


def test_every_block_says_how_it_runs() -> None:
    modes = {b.mode for b in BLOCKS}
    assert modes <= {*HOST_MODES, "vcan", "skip"}, modes
    for b in BLOCKS:
        if b.mode == "skip":
            assert b.argument, f"{b.id}: a skipped block says why"
    assert _by_mode("pytest") and _by_mode("vcan") and _by_mode("sh"), "the README's kinds of block are all here"


@pytest.mark.parametrize("block", _by_mode("sh"), ids=lambda b: b.id)
def test_shell_block_runs_as_written(block: Block, tmp_path: Path) -> None:
    folder = scratch(tmp_path, BLOCKS)
    for command in block.commands():
        p = _run(command, folder)
        assert p.returncode == 0, f"{block.id}: `{command}` exited {p.returncode}\n{p.stderr[-2000:]}"
        assert "Traceback" not in p.stderr, f"{block.id}: `{command}`\n{p.stderr[-2000:]}"
    for summary in _completed_runs(folder):
        assert summary["status"] == "completed", f"{block.id}: {summary['folder']}: {summary.get('error')}"


@pytest.mark.parametrize("block", _by_mode("repo"), ids=lambda b: b.id)
def test_repo_block_runs_as_written(block: Block) -> None:
    assert "make test" in block.body, "the set-up block names the suite; it is this run, so it is left out"
    for command in block.commands():
        p = _run(command, ROOT)
        assert p.returncode == 0, f"{block.id}: `{command}` exited {p.returncode}\n{p.stderr[-2000:]}"
        assert "stayed up" in p.stdout, f"{block.id}: `{command}`: the default robot balances\n{p.stdout[-2000:]}"


@pytest.mark.parametrize("block", _by_mode("pytest"), ids=lambda b: b.id)
def test_pytest_block_passes_as_written(block: Block, tmp_path: Path) -> None:
    folder = scratch(tmp_path, BLOCKS)
    p = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", block.argument],
        cwd=folder,
        env=ENV,
        capture_output=True,
        text=True,
        timeout=900,
    )
    tests = block.body.count("\ndef test_")
    assert p.returncode == 0 and f"{tests} passed" in p.stdout, f"{block.id}:\n{p.stdout[-3000:]}"


def communicate_or_dump(proc: subprocess.Popen, timeout: float) -> tuple[str, str]:
    """The output of a wiprig process that is ending; one that does not end within timeout
    fails the test with its threads' stacks (SIGUSR1: rig.cli's faulthandler) and its output."""
    try:
        return proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGUSR1)
        time.sleep(2)
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"{proc.args} did not end within {timeout} s; its stacks and output:\n{err[-6000:]}\n{out[-2000:]}")


@pytest.mark.serial  # `wiprig telemetry` as written connects to 7447: no other rig may be running
@pytest.mark.parametrize("block", _by_mode("with-rig"), ids=lambda b: b.id)
def test_telemetry_block_runs_beside_a_rig(block: Block, tmp_path: Path) -> None:
    """Each line while a real-time rig runs; a line still running after a while (the live view)
    is ended with Ctrl-C, as its user would, and must end cleanly; a line that ends with the rig
    (`--exit-on-end`) is given a few seconds of it, then the rig is ended with Ctrl-C."""
    folder = scratch(tmp_path, BLOCKS)
    rig = subprocess.Popen(
        [
            str(ROOT / ".venv/bin/wiprig"),
            "run",
            "--mode",
            "realtime",
            "--duration",
            "60",
            "--quiet",
            "--out",
            str(folder / "rig"),
        ],
        cwd=folder,
        env=ENV,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert "telemetry: Zenoh on" in rig.stdout.readline()
        for command in block.commands():
            proc = subprocess.Popen(
                ["bash", "-c", f"exec {command}"],
                cwd=folder,
                env=ENV,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            if "--exit-on-end" in command:
                try:
                    out, err = proc.communicate(timeout=WATCH_S)
                except subprocess.TimeoutExpired:
                    rig.send_signal(signal.SIGINT)  # the run ends: so must the line
                    out, err = communicate_or_dump(proc, 60)
            else:
                try:
                    out, err = proc.communicate(timeout=WATCH_S)  # the live view runs until Ctrl-C
                except subprocess.TimeoutExpired:
                    proc.send_signal(signal.SIGINT)
                    out, err = communicate_or_dump(proc, 30)
            assert proc.returncode in (0, 130), f"{block.id}: `{command}` exited {proc.returncode}\n{err[-2000:]}"
            # the live view draws on stderr when there is no terminal; the other lines print on stdout
            assert "Traceback" not in err and (out + err).strip(), f"{block.id}: `{command}` printed nothing"
    finally:
        rig.send_signal(signal.SIGINT)
        rig.wait(timeout=60)
    assert (folder / "run.parquet").stat().st_size > 0, "the recording was written"
