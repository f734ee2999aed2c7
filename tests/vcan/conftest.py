"""These tests need a real kernel's vcan0: on a host without CAN, tests/test_vcan_hil.py runs
them inside scripts/vcan-run's guest; here they are skipped with that reason.

In the guest they run in lanes (tests/vcan_guest.py: LANES), one pytest process per lane, each
in a network namespace of its own with its own vcan0, side by side on the guest's two CPUs:
`--vcan-lane NAME` keeps the tests of lane NAME (a test's `vcan_lane` mark; "main" without one).
Each test's start is printed as a whole line, so that the lanes' interleaved output still says
which test was running when a time limit struck.
"""

from __future__ import annotations

import signal
from pathlib import Path

import pytest
from vcan_guest import LANES, MAIN_LANE


def vcan_up() -> bool:
    return Path("/sys/class/net/vcan0").exists()


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--vcan-lane", choices=sorted(LANES), help="run only the vcan tests of this lane")


class LaneStarts:
    """Prints `started NODEID` as a whole line when a test starts (pytest's -v line for it is
    only complete when the test ends)."""

    def __init__(self, reporter: pytest.TerminalReporter) -> None:
        self.reporter = reporter

    @pytest.hookimpl(tryfirst=True)
    def pytest_runtest_logstart(self, nodeid: str) -> None:
        self.reporter.write_line(f"started {nodeid}")


def pytest_configure(config: pytest.Config) -> None:
    if not config.getoption("--vcan-lane"):
        return
    # A lane is a background job of a non-interactive shell, which POSIX starts with SIGINT
    # ignored, and an ignored signal stays ignored across exec: the processes a test stops with
    # SIGINT (python-can's logger, as a user's Ctrl-C would) would not stop. Catching it here
    # gives every process started from here SIGINT's default again.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    reporter = config.pluginmanager.get_plugin("terminalreporter")
    if reporter is not None:
        config.pluginmanager.register(LaneStarts(reporter), "vcan-lane-starts")


def lane_of(item: pytest.Item) -> str:
    mark = item.get_closest_marker("vcan_lane")
    return mark.args[0] if mark else MAIN_LANE


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    lane = config.getoption("--vcan-lane")
    if lane:
        config.hook.pytest_deselected(items=[i for i in items if lane_of(i) != lane])
        items[:] = [i for i in items if lane_of(i) == lane]
    if vcan_up():
        return
    skip = pytest.mark.skip(reason="needs vcan0: tests/test_vcan_hil.py runs these through scripts/vcan-run")
    for item in items:
        if "vcan" in item.keywords:
            item.add_marker(skip)
