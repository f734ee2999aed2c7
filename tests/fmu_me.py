"""The plant FMU's Model Exchange interface, for evaluating its right-hand side at any state.

Physics tests set a state and inputs, then read the derivatives and outputs
the FMU computes; an external solver (fmpy's CVODE) integrates it here too.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable, Mapping
from ctypes import POINTER, c_double
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Model
from fmpy.sundials import CVodeSolver

STATES = ("x", "y", "theta", "alpha", "phi_L", "phi_R", "v", "v_lat", "omega", "alpha_dot")


class ModelExchange:
    """One initialised FMI 2 ME instance of the plant."""

    def __init__(self, fmu: Path, parameters: Mapping[str, float | bool] | None = None) -> None:
        self.md = read_model_description(str(fmu))
        self.vars = {v.name: v for v in self.md.modelVariables}
        self._dir = extract(str(fmu))
        self.fmu = FMU2Model(
            guid=self.md.guid,
            unzipDirectory=self._dir,
            modelIdentifier=self.md.modelExchange.modelIdentifier,
            instanceName="me",
        )
        self.fmu.instantiate()
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.set(parameters or {})
        self.fmu.exitInitializationMode()
        self.event_update()
        self.fmu.enterContinuousTimeMode()
        self.nx = self.md.numberOfContinuousStates
        assert [v.name for v in self.md.modelVariables if v.derivative is not None] == [f"der({s})" for s in STATES]

    def set(self, values: Mapping[str, float | bool]) -> None:
        for name, value in values.items():
            v = self.vars[name]
            if v.type == "Boolean":
                self.fmu.setBoolean([v.valueReference], [bool(value)])
            else:
                self.fmu.setReal([v.valueReference], [float(value)])

    def get(self, *names: str) -> np.ndarray:
        return np.array([self.fmu.getReal([self.vars[n].valueReference])[0] for n in names])

    def flag(self, name: str) -> bool:
        return bool(self.fmu.getBoolean([self.vars[name].valueReference])[0])

    def set_state(self, state: Mapping[str, float]) -> None:
        x = dict(zip(STATES, self.states()))
        x.update(state)
        self.set_states(np.array([x[s] for s in STATES]))

    def set_states(self, x: np.ndarray) -> None:
        x = np.ascontiguousarray(x, dtype=float)
        self.fmu.setContinuousStates(x.ctypes.data_as(POINTER(c_double)), self.nx)

    def states(self) -> np.ndarray:
        return self._vector(self.fmu.getContinuousStates)

    def derivatives(self) -> np.ndarray:
        return self._vector(self.fmu.getDerivatives)

    def _vector(self, getter: Callable) -> np.ndarray:
        x = np.zeros(self.nx)
        getter(x.ctypes.data_as(POINTER(c_double)), self.nx)
        return x

    def event_update(self) -> None:
        """Let the FMU switch its contact mode (stick/slip) or register a fall."""
        while True:
            r = self.fmu.newDiscreteStates()
            if not r[0]:  # newDiscreteStatesNeeded
                break

    def enter_event_mode_and_update(self) -> None:
        self.fmu.enterEventMode()
        self.event_update()
        self.fmu.enterContinuousTimeMode()

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()
        shutil.rmtree(self._dir, ignore_errors=True)


class _HeldInputs:
    """Inputs are held constant over each communication interval (set by the loop)."""

    def apply(self, time: float, continuous: bool = True, discrete: bool = True, after_event: bool = False) -> None:
        pass


def simulate_me_sampled(
    me: ModelExchange,
    controller: Callable[[float, ModelExchange], Mapping[str, float]],
    dt: float,
    n_steps: int,
    outputs: tuple[str, ...],
    rtol: float = 1e-10,
) -> np.ndarray:
    """A sampled-data loop under CVODE: inputs from `controller` at each dt, zero-order hold.

    The solver is re-initialised at each input change, where the right-hand side
    is discontinuous, and after every event.
    """
    fmu = me.fmu
    solver = CVodeSolver(
        nx=me.nx,
        nz=me.md.numberOfEventIndicators,
        get_x=fmu.getContinuousStates,
        set_x=fmu.setContinuousStates,
        get_dx=fmu.getDerivatives,
        get_z=fmu.getEventIndicators,
        get_nominals=fmu.getNominalsOfContinuousStates,
        set_time=fmu.setTime,
        input=_HeldInputs(),
        startTime=0.0,
        maxStep=dt,
        relativeTolerance=rtol,
        maxNumSteps=100000,
    )
    rows = [me.get(*outputs)]
    t = 0.0
    for i in range(n_steps):
        me.set(controller(t, me))
        solver.reset(t)
        t_next = (i + 1) * dt
        while True:
            state_event, _, t = solver.step(t, t_next)
            fmu.setTime(t)
            if state_event:
                me.enter_event_mode_and_update()
                solver.reset(t)
            if t >= t_next - 1e-12:
                break
        step_event, _ = fmu.completedIntegratorStep()
        if step_event:
            me.enter_event_mode_and_update()
        rows.append(me.get(*outputs))
    return np.array(rows)
