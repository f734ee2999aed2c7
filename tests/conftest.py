"""Shared fixtures (the real plant FMUs, built once per test session) and the parallel run's grouping."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from rig.plant.build import build_fmus
from rig.plant.resources import fmu_path


@pytest.fixture(scope="session")
def built_fmus() -> None:
    build_fmus()  # quick when the sources have not changed


@pytest.fixture(scope="session")
def plant_fmu2(built_fmus: None) -> Path:
    return fmu_path(2)


@pytest.fixture(scope="session")
def plant_fmu3(built_fmus: None) -> Path:
    return fmu_path(3)


# The xdist groups that take longest (each runs on one worker, minutes for the first ones), started
# first: a long group that starts last is a tail during which the other worker has nothing to do.
LONG_GROUPS = ("dashboard", "campaign", "bench", "rig-default-run", "report-runs", "zenoh")


def _group(item: pytest.Item) -> str | None:
    marker = item.get_closest_marker("xdist_group")
    return (marker.args[0] if marker.args else marker.kwargs.get("name")) if marker else None


# The marks of the tests that `make test` runs in parts of their own. Those parts collect only the
# files that name the mark (Makefile: SERIAL_TESTS, GUEST_TESTS), so a file must name it.
ALONE_MARKS = ("serial", "vcan_guest")


def _alone(item: pytest.Item) -> bool:
    """Whether `item` runs in a part of its own; an error if its file does not name its mark
    (`make test` would never run it: the parallel part leaves it out, and its own part skips the file)."""
    marks = [m for m in ALONE_MARKS if item.get_closest_marker(m)]
    for mark in marks:
        if not re.search(rf"mark\.{mark}\b", item.path.read_text()):
            raise pytest.UsageError(f"{item.nodeid}: marked {mark}, but its file does not say `mark.{mark}`")
    return bool(marks)


@pytest.hookimpl(tryfirst=True)  # before xdist reads the xdist_group markers, and before -m deselects
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """`make test` runs the `serial` and `vcan_guest` tests in parts of their own; a plain
    `pytest -n N` does not, so there they at least never run beside each other (one worker).
    In a parallel run the long groups come first (LONG_GROUPS), the rest in collection order."""
    alone = [item for item in items if _alone(item)]
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return
    for item in alone:
        item.add_marker(pytest.mark.xdist_group("alone"), append=False)
    rank = {group: i for i, group in enumerate(LONG_GROUPS)}
    items.sort(key=lambda item: rank.get(_group(item) or "", len(rank)))
