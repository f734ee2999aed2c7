"""The vcan-marked tests (tests/vcan: the cross-process runs, SocketCAN's specifics and the
README's vcan blocks, its HIL file among them) run where a real kernel has vcan0: directly if
this host has it, otherwise in one throwaway qemu guest through scripts/vcan-run.
A machine that can provide neither skips them, saying why.

The guest emulates its CPU, so it is slow, and how slow differs between machines: the inner
suite is kept to what only a real kernel shows (tests/vcan), and its time
limit is INNER_BUDGET_S scaled by the guest's measured slowdown (scripts/vcan-run times a small
benchmark at boot). Inside the guest python-can's optional MF4 support is kept out (a stub
`asammdf` on PYTHONPATH, tests/vcan/guest_path): importing asammdf, which brings pandas and
sympy, costs about 40 s in every process there, and these tests log BLF (tests/vcan_guest.py). The
inner pytest runs with -v, so a time-out names the test that was running.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from vcan_guest import guest_env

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


def inner_progress(output: str) -> tuple[list[str], str | None]:
    """From the inner pytest's -v lines: (the tests that finished, with outcome and time; the
    test that had started and not finished, if any)."""
    done, running = [], None
    for line in output.splitlines():
        m = re.match(r"(tests/\S+::\S+)(.*)", line)
        if not m:
            continue
        if OUTCOME.search(m.group(2)):
            done.append(" ".join(line.split()))
            running = None
        else:
            running = m.group(1)
    return done, running


@pytest.mark.vcan_guest
def test_vcan_suite_passes_on_a_real_kernel(tmp_path):
    junit = tmp_path / "vcan.xml"
    inner = (
        # no plugins the inner run does not use (hypothesis, xdist): a third of pytest's start-up there
        f"{sys.executable} -m pytest -p no:cacheprovider -p no:hypothesispytest -p no:xdist -p no:xdist.looponfail "
        "-v -o console_output_style=times "
        f"-m vcan tests/vcan --junitxml={junit}"
    )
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
        pytest.fail(f"scripts/vcan-run did not end within {net:.0f} s; running: {running}; finished: {done}")
    output = proc.stdout + proc.stderr
    if proc.returncode == 125 and "cannot provide vcan0 here" in output:
        pytest.skip(output.strip().splitlines()[-1])
    done, running = inner_progress(proc.stdout)
    limit = [line for line in proc.stderr.splitlines() if "time limit" in line or "slowdown" in line][-1:]
    if proc.returncode == TIMED_OUT:
        finished = "\n  ".join(done or ["(none)"])
        pytest.fail(
            f"the guest suite timed out while running {running or '(no test: start-up or teardown)'}\n"
            f"{' '.join(limit)}\nfinished before it:\n  {finished}\n--- output (tail)\n{output[-4000:]}"
        )
    assert proc.returncode == 0, f"running: {running}\n{output[-6000:]}"
    suite = ET.parse(junit).getroot().find("testsuite")
    counts = {k: int(suite.get(k)) for k in ("tests", "failures", "errors", "skipped")}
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
