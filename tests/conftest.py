"""Shared fixtures: the real plant FMUs, built once per test session."""

from __future__ import annotations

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
