"""A compatibility folder in the FMI community's cross-check layout, so other tools can check their import.

Layout: `fmus/2.0/{cs,me}/linux64/wiprig/<version>/WheeledInvertedPendulum/`
with the FMU, `_in.csv` (the input), `_ref.csv` (fmpy's result for it),
`_ref.opt` (start, stop, step, tolerance) and a README. The input rocks and
turns the robot open loop until it falls (at about 1.7 s) and then lies still:
a smooth part, a state event and a discrete state change, which is what an
importer has to get right.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
from fmpy import read_model_description, simulate_fmu
from fmpy.util import write_csv

from rig.plant.resources import fmu_path

STOP_TIME = 3.0
STEP = 1e-3
REL_TOL = 1e-6
OUTPUTS = ("x", "y", "theta", "alpha", "v", "omega", "F_lat", "fallen")
TOOLS = {
    "fmpy": "Model Exchange (CVODE) and Co-Simulation",
    "libcosim (libcosimpy)": "Co-Simulation",
    "Ecos (ecospy)": "Co-Simulation",
}  # Booleans are written as 0/1, as the cross-check CSV rules ask


def torque_input() -> np.ndarray:
    """Wheel torques: a rocking sine on both wheels plus a differential part that turns."""
    t = np.arange(0.0, STOP_TIME + STEP / 2, 10 * STEP)
    rows = np.zeros(len(t), dtype=[("time", float), ("tau_L", float), ("tau_R", float)])
    rows["time"] = t
    rows["tau_L"] = 0.4 * np.sin(3 * t) + 0.2
    rows["tau_R"] = 0.4 * np.sin(3 * t) - 0.2
    return rows


def write_cross_check(out: Path, version: str | None = None) -> list[Path]:
    """Write the folder for the FMI 2 FMU, CS and ME; returns the model folders."""
    fmu = fmu_path(2)
    md = read_model_description(str(fmu))
    version = version or md.version or "0.1.0"
    signal = torque_input()
    folders = []
    for kind, fmi_type in (("cs", "CoSimulation"), ("me", "ModelExchange")):
        folder = Path(out) / "fmus" / "2.0" / kind / "linux64" / "wiprig" / version / md.modelName
        folder.mkdir(parents=True, exist_ok=True)
        name = md.modelName
        shutil.copy(fmu, folder / f"{name}.fmu")
        write_csv(folder / f"{name}_in.csv", signal)
        result = simulate_fmu(
            str(fmu),
            fmi_type=fmi_type,
            stop_time=STOP_TIME,
            output_interval=STEP,
            relative_tolerance=REL_TOL,
            input=signal,
            output=list(OUTPUTS),
        )
        write_csv(folder / f"{name}_ref.csv", result.astype([(n, float) for n in result.dtype.names]))
        (folder / f"{name}_ref.opt").write_text(
            f"StartTime, 0.0\nStopTime, {STOP_TIME}\nStepSize, {STEP}\nRelTol, {REL_TOL}\n"
        )
        tools = "\n".join(f"- {tool}: {how}" for tool, how in TOOLS.items())
        (folder / "README.md").write_text(
            f"# {name} ({fmi_type})\n\n{md.description}\n\n"
            "Input: wheel torques 0.4 sin(3t) +/- 0.2 N.m, open loop: the robot rocks, turns and falls "
            f"(the `fallen` state event), then lies still until {STOP_TIME} s. Reference: fmpy {fmi_type}, "
            f"output every {STEP} s.\n\nImported and simulated, with matching results, in:\n\n{tools}\n\n"
            "The project's test suite (tests/test_fmi_engines.py, tests/test_cross_check.py) repeats these imports.\n"
        )
        folders.append(folder)
    return folders
