"""The vcan-marked tests (tests/vcan: the cross-process runs, SocketCAN's specifics and the
README's vcan blocks, its HIL file among them) run where a real kernel has vcan0: directly if
this host has it, otherwise in one throwaway qemu guest through scripts/vcan-run.
A machine that can provide neither skips them, saying why.

The guest emulates its CPU, so it is slow, and how slow differs between machines: the inner
suite is kept to what only a real kernel shows (tests/vcan), and its time
limit is INNER_BUDGET_S scaled by the guest's measured slowdown (scripts/vcan-run times a small
benchmark at boot). Inside the guest python-can's optional MF4 support is kept out (a stub
`asammdf` on PYTHONPATH, tests/vcan/guest_path): importing asammdf, which brings pandas and
sympy, costs about 40 s in every process there, and these tests log BLF (tests/vcan_guest.py).
In the guest the inner suite runs in two lanes side by side (the README's HIL file, and the rest),
each in a network namespace with its own vcan0 (tests/vcan_guest.py: LANES); each
lane prints a line when a test starts and pytest's -v line when it ends, so a time-out names the
tests that were running.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from vcan_guest import HIL_FILE_LANE, LANES, guest_env, lanes_command

REPO = Path(__file__).resolve().parent.parent
# s from boot to the inner suite's end at the reference guest speed: about twice what it takes
# on a quiet 2-core machine (715 s at a measured slowdown of 1.19, 600 s at the reference speed:
# the README's HIL file takes 7.5 min of it); scripts/vcan-run multiplies it by the guest's
# measured slowdown (a machine 4x slower gets 4x as long), at most SCALE_MAX times.
INNER_BUDGET_S = 1200
SCALE_MAX = 8
TIMED_OUT = 124  # scripts/vcan-run: the command ran past its time limit
OUTCOME = re.compile(r"\b(PASSED|FAILED|ERROR|SKIPPED|XFAIL|XPASS)\b")
# Each law's node as a process, on the scenario it is built for (the papers' laws carry their own tuning there).
CASES = {"lqr": "default", "pid": "default", "li-zhang": "li-zhang-2010", "dao": "dao-2019"}


def inner_progress(output: str) -> tuple[list[str], list[str]]:
    """From the lanes' output (`[LANE] started TEST`, then pytest's -v line `[LANE] TEST OUTCOME
    TIME`): (the tests that finished, with lane, outcome and time; the tests that had started and
    not finished)."""
    done, running = [], {}
    for line in output.splitlines():
        m = re.match(r"(\[[\w-]+\] )?(started )?(tests/\S+::\S+)(.*)", line)
        if not m:
            continue
        lane, started, test, rest = m.groups()
        if started:
            running[test] = f"{lane or ''}{test}"
        elif OUTCOME.search(rest):
            done.append(" ".join(line.split()))
            running.pop(test, None)
    return done, list(running.values())


@pytest.mark.vcan_guest
def test_vcan_suite_passes_on_a_real_kernel(tmp_path):
    pytest_command = (
        # no plugins the inner run does not use (hypothesis, xdist, the rig's own: the README's pytest
        # file loads that itself): a third of pytest's start-up there; each lane adds its path
        f"{sys.executable} -m pytest -p no:cacheprovider -p no:hypothesispytest -p no:xdist -p no:xdist.looponfail "
        "-p no:wiprig -v -o console_output_style=times -m vcan"
    )
    inner = lanes_command(pytest_command, tmp_path)
    env = {
        **guest_env(os.environ),
        "VCAN_RUN_TIMEOUT": os.environ.get("VCAN_RUN_TIMEOUT", str(INNER_BUDGET_S)),
        "VCAN_RUN_SCALE_MAX": os.environ.get("VCAN_RUN_SCALE_MAX", str(SCALE_MAX)),
        "VCAN_RUN_VERBOSE": "1",  # the guest's stages, its benchmark and time limit, on stderr
    }
    # vcan-run enforces the scaled limit and kills the guest; this is only a net under it.
    net = float(env["VCAN_RUN_TIMEOUT"]) * float(env["VCAN_RUN_SCALE_MAX"]) + 600
    try:
        proc = subprocess.run(
            [str(REPO / "scripts" / "vcan-run"), "sh", "-c", inner],
            cwd=REPO,
            env=env,
            capture_output=True,
            text=True,
            timeout=net,
            check=False,
        )
    except subprocess.TimeoutExpired as e:
        out = (e.stdout or b"").decode(errors="replace") if isinstance(e.stdout, bytes) else (e.stdout or "")
        done, running = inner_progress(out)
        pytest.fail(
            f"scripts/vcan-run did not end within {net:.0f} s; running: {running or '(none)'}; finished: {done}"
        )
    output = proc.stdout + proc.stderr
    if proc.returncode == 125 and "cannot provide vcan0 here" in output:
        pytest.skip(output.strip().splitlines()[-1])
    done, running = inner_progress(proc.stdout)
    limit = [line for line in proc.stderr.splitlines() if "time limit" in line or "slowdown" in line][-1:]
    if proc.returncode == TIMED_OUT:
        finished = "\n  ".join(done or ["(none)"])
        pytest.fail(
            f"the guest suite timed out while running {', '.join(running) or '(no test: start-up or teardown)'}\n"
            f"{' '.join(limit)}\nfinished before it:\n  {finished}\n--- output (tail)\n{output[-4000:]}"
        )
    assert proc.returncode == 0, f"running: {running}\n{output[-6000:]}"
    counts = dict.fromkeys(("tests", "failures", "errors", "skipped"), 0)
    for lane in LANES:
        rc, junit = tmp_path / f"{lane}.rc", tmp_path / f"{lane}.xml"
        assert rc.exists() and junit.exists(), f"lane {lane} left no exit status or JUnit XML\n{output[-6000:]}"
        assert rc.read_text().strip() == "0", f"lane {lane} exited {rc.read_text().strip()}\n{output[-6000:]}"
        suite = ET.parse(junit).getroot().find("testsuite")
        for k in counts:
            counts[k] += int(suite.get(k))
    passed = counts["tests"] - counts["failures"] - counts["errors"] - counts["skipped"]
    assert counts["skipped"] == 0, output[-3000:]
    assert passed >= 4, output[-3000:]  # two cross-process tests, the README's two vcan blocks
    print("\n".join([*limit, *done]))  # shown with -rA or -s: each inner test's time


@pytest.mark.parametrize("law", sorted(CASES))
def test_each_law_starts_as_a_node_process(law):
    """The guest runs one law across processes; that every law's node comes up as a process
    (its scenario resolved through the rig's CLI, the law built, the bus opened) is checked here."""
    cmd = [
        sys.executable,
        "-m",
        "controllers",
        "--controller",
        law,
        "--scenario",
        CASES[law],
        "--interface",
        "virtual",
        "--duration",
        "0",
    ]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    ready = re.match(r"controller (\S+) on virtual:", proc.stdout)  # the law's own name: li_zhang for li-zhang
    assert ready and ready.group(1).replace("_", "-") == law, proc.stdout + proc.stderr


def lane_tests(path: str, *args: str) -> set[str]:
    """The vcan tests pytest collects in PATH with ARGS (here, without vcan0, they are collected and skipped)."""
    cmd = [sys.executable, "-m", "pytest", "-p", "no:xdist", "-q", "--collect-only", "-m", "vcan", path, *args]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return {line for line in proc.stdout.splitlines() if line.startswith("tests/vcan/")}


def test_the_lanes_split_the_guest_suite_between_them():
    """Every vcan test runs in exactly one lane (each on its own path), and the README's HIL file
    has its lane to itself."""
    every = lane_tests("tests/vcan")
    lanes = {lane: lane_tests(path, "--vcan-lane", lane) for lane, path in LANES.items()}
    assert len(every) >= 4 and set().union(*lanes.values()) == every
    assert sum(map(len, lanes.values())) == len(every), lanes
    assert len(lanes[HIL_FILE_LANE]) == 1 and "test_readme_vcan" in next(iter(lanes[HIL_FILE_LANE]))


def test_a_time_out_names_the_test_running_in_each_lane():
    """The lanes' lines interleave; what finished and what was still running is read from them."""
    output = (
        "[hil-file] started tests/vcan/test_readme_vcan.py::test_vcan_block_runs_as_written[README.md:176]\n"
        "[main] started tests/vcan/test_cross_process.py::test_rig_and_controller\n"
        "[main] tests/vcan/test_cross_process.py::test_rig_and_controller PASSED 31.6s\n"
        "[main] started tests/vcan/test_readme_vcan.py::test_vcan_block_runs_as_written[README.md:215]\n"
    )
    done, running = inner_progress(output)
    assert done == ["[main] tests/vcan/test_cross_process.py::test_rig_and_controller PASSED 31.6s"]
    assert running == [
        "[hil-file] tests/vcan/test_readme_vcan.py::test_vcan_block_runs_as_written[README.md:176]",
        "[main] tests/vcan/test_readme_vcan.py::test_vcan_block_runs_as_written[README.md:215]",
    ]
