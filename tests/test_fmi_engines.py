"""The plant FMU (FMI 2.0 Co-Simulation) in two independent engines: libcosim and Ecos.

Both must load it without complaint and reproduce fmpy's Co-Simulation
trajectory for the same start values, inputs and communication steps. The
engines' own step sizes differ from fmpy's in the last bits (libcosim passes
``t(k+1) - t(k)`` from its nanosecond clock, Ecos accumulates its time), so
the comparison is to 1e-9, not bit for bit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from engines import (
    PLANT_N_STEPS,
    PLANT_OUTPUTS,
    PLANT_START,
    PLANT_STEP,
    EngineError,
    error_lines,
    error_report,
    plant_inputs,
    simulate_ecos,
    simulate_fmpy_cs,
    simulate_libcosim,
)

TOLERANCE = 1e-9
ENGINES = {"libcosim": simulate_libcosim, "ecos": simulate_ecos}


@pytest.fixture(scope="module")
def runs(plant_fmu2: Path) -> dict[str, tuple[np.ndarray, list[str]] | EngineError]:
    """Each engine's (result, log) for the plant scenario, or the EngineError it raised."""
    out: dict[str, tuple[np.ndarray, list[str]] | EngineError] = {}
    for name, simulate in {"fmpy": simulate_fmpy_cs, **ENGINES}.items():
        try:
            out[name] = simulate(plant_fmu2, PLANT_START, plant_inputs, PLANT_STEP, PLANT_N_STEPS, PLANT_OUTPUTS)
        except EngineError as exc:
            out[name] = exc
    return out


def _result(runs, name: str) -> tuple[np.ndarray, list[str]]:
    run = runs[name]
    if isinstance(run, EngineError):
        pytest.fail(f"{name} could not simulate the plant FMU:\n{run}\n  full log:\n    " + "\n    ".join(run.log))
    return run


@pytest.mark.parametrize("engine", list(ENGINES))
def test_engine_loads_the_fmu_without_error(runs, engine: str) -> None:
    """libcosim's FMI Library is stricter than `fmpy validate`: no `[error]` line in its log."""
    _, log = _result(runs, engine)
    errors = error_lines(log)
    assert not errors, f"{engine} logged errors while loading/simulating the FMU:\n{error_report(log)}"


@pytest.mark.parametrize("engine", list(ENGINES))
def test_engine_matches_fmpy(runs, engine: str) -> None:
    reference, _ = _result(runs, "fmpy")
    result, _ = _result(runs, engine)
    assert result.shape == reference.shape == (PLANT_N_STEPS + 1,)
    np.testing.assert_allclose(result["time"], reference["time"], rtol=0, atol=TOLERANCE, err_msg="time")
    for name in PLANT_OUTPUTS:
        if reference.dtype[name] == np.bool_:
            bad = np.flatnonzero(result[name] != reference[name])
            assert bad.size == 0, f"{engine}: Boolean {name} differs from fmpy at t = {reference['time'][bad[:5]]}"
        else:
            np.testing.assert_allclose(
                result[name], reference[name], rtol=0, atol=TOLERANCE, err_msg=f"{engine}: {name} vs fmpy"
            )


def test_comparison_is_not_vacuous(runs, plant_fmu2: Path) -> None:
    """The start value and the inputs reach the FMU in every engine, and the state really moves."""
    _reference, _ = _result(runs, "fmpy")
    unforced, _ = simulate_fmpy_cs(plant_fmu2, PLANT_START, None, PLANT_STEP, PLANT_N_STEPS, PLANT_OUTPUTS)
    for name in ("fmpy", *ENGINES):
        result, _ = _result(runs, name)
        assert result["alpha"][0] == pytest.approx(PLANT_START["alpha_0"], abs=1e-15), f"{name}: alpha_0 not applied"
        assert np.ptp(result["alpha"]) > 1e-3, f"{name}: alpha hardly moves"
        assert np.all(np.isfinite(result["alpha"])), f"{name}: alpha is not finite"
        forcing = np.max(np.abs(result["v"] - unforced["v"]))
        assert forcing > 1e-3, f"{name}: the torque inputs change v by only {forcing:.3g} m/s"
