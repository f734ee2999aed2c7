"""Shared fixtures (the real plant FMUs, built once per test session) and the parallel run's grouping."""

from __future__ import annotations

import os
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


@pytest.hookimpl(tryfirst=True)  # before xdist reads the xdist_group markers
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """`make test` runs the `serial` and `vcan_guest` tests in parts of their own; a plain
    `pytest -n N` does not, so there they at least never run beside each other (one worker)."""
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return
    for item in items:
        if item.get_closest_marker("serial") or item.get_closest_marker("vcan_guest"):
            item.add_marker(pytest.mark.xdist_group("alone"), append=False)
