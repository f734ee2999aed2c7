"""Where the plant's files live: inside an installed package, or in a source checkout.

A wheel carries the FMUs and the variable table in this package (setup.py
builds them into `rig/plant/fmus/`); an editable install or a plain checkout
uses `build/` and `fmu/variables.toml` at the repository root, where
`wiprig build-fmu` and the Makefile put them.
"""

from __future__ import annotations

from pathlib import Path

from rig.errors import PlantError

PACKAGE = Path(__file__).resolve().parent
REPO = PACKAGE.parent.parent

FMU_NAMES = {2: "WheeledInvertedPendulum.fmu", 3: "WheeledInvertedPendulum-fmi3.fmu"}


def fmu_path(fmi_version: int = 2) -> Path:
    """The plant FMU for FMI 2 or 3; a clear error says how to build it."""
    if fmi_version not in FMU_NAMES:
        raise ValueError(f"fmi_version must be 2 or 3, not {fmi_version!r}")
    name = FMU_NAMES[fmi_version]
    for candidate in (PACKAGE / "fmus" / name, REPO / "build" / name):
        if candidate.is_file():
            return candidate
    raise PlantError(f"plant FMU {name} not found: run `wiprig build-fmu` (or `make`) in {REPO}")


def variables_path() -> Path:
    """The plant's variable table (fmu/variables.toml; a wheel carries a copy)."""
    for candidate in (PACKAGE / "variables.toml", REPO / "fmu" / "variables.toml"):
        if candidate.is_file():
            return candidate
    raise PlantError("the plant's variable table (variables.toml) is missing from this installation")
