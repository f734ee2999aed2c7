"""The plant FMU as the rig steps it: FMI 2 Co-Simulation through fmpy's low-level API.

fmpy's `simulate_fmu` is built for whole runs; the rig needs one step at a
time with inputs in between, so it drives `FMU2Slave` directly and keeps the
value-reference arrays ready, which keeps each step to two C calls.
"""

from __future__ import annotations

import atexit
import ctypes
import functools
import re
import shutil
from collections.abc import Iterable, Mapping
from pathlib import Path

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2Boolean,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2Real,
    fmi2ValueReference,
)
from fmpy.fmi2 import defaultCallbacks as _fmpy_callbacks  # noqa: N813 - fmpy's name, kept private here

from rig.errors import PlantError
from rig.plant.resources import fmu_path

INPUTS = ("tau_L", "tau_R", "F_dist_L", "F_dist_R", "tau_dist_pitch", "F_dist_lat")


class Plant:
    """One instance of the plant FMU (FMI 2 CS), with access by variable name."""

    def __init__(self, fmu: Path | None = None, instance_name: str = "plant") -> None:
        self.fmu = Path(fmu) if fmu else fmu_path(2)
        try:
            self.md = read_model_description(str(self.fmu))
        except Exception as e:  # noqa: BLE001 - fmpy raises whatever its zip and XML readers raise
            raise PlantError(f"plant FMU {self.fmu} cannot be read: {e}") from None
        self.variables = {v.name: v for v in self.md.modelVariables}
        self.parameters = tuple(v.name for v in self.md.modelVariables if v.causality == "parameter")
        self.outputs = tuple(v.name for v in self.md.modelVariables if v.causality == "output")
        try:
            self._unzipdir = extract(str(self.fmu))
        except Exception as e:  # noqa: BLE001
            raise PlantError(f"plant FMU {self.fmu} cannot be extracted: {e}") from None
        self.log: list[str] = []
        self._callbacks = _logging_callbacks(self.log)
        try:
            self._fmu = FMU2Slave(
                guid=self.md.guid,
                unzipDirectory=self._unzipdir,
                modelIdentifier=self.md.coSimulation.modelIdentifier,
                instanceName=instance_name,
            )
            self._fmu.instantiate(loggingOn=False, callbacks=self._callbacks)
        except Exception as e:  # noqa: BLE001 - a missing or foreign binary, a refused instantiation
            shutil.rmtree(self._unzipdir, ignore_errors=True)
            raise PlantError(f"plant FMU {self.fmu} cannot be instantiated: {e}") from None
        self._init_done = False
        self.time = 0.0
        real_out = [v for v in self.outputs if self.variables[v].type == "Real"]
        bool_out = [v for v in self.outputs if self.variables[v].type == "Boolean"]
        self.real_outputs = tuple(real_out)
        self.bool_outputs = tuple(bool_out)
        self.output_names = (*real_out, *bool_out)  # the order of `read_outputs()`
        self._out_vr = (fmi2ValueReference * len(real_out))(*[self.variables[n].valueReference for n in real_out])
        self._out_buf = (fmi2Real * len(real_out))()
        self._bool_vr = (fmi2ValueReference * len(bool_out))(*[self.variables[n].valueReference for n in bool_out])
        self._bool_buf = (fmi2Boolean * len(bool_out))()
        self._in_vr = (fmi2ValueReference * len(INPUTS))(*[self.variables[n].valueReference for n in INPUTS])
        self._in_buf = (fmi2Real * len(INPUTS))()
        # The hot path calls the binary's functions directly: fmpy's checked wrappers cost more
        # than the step itself. Their argument types are the ones fmpy declared. Through PyDLL the
        # calls keep the GIL: they take microseconds, and releasing it would hand it to another
        # thread (a real-time run's controller) for up to a switch interval at every call.
        dll = self._fmu.dll
        lib = ctypes.PyDLL(dll._name, handle=dll._handle)
        self._c = self._fmu.component
        self._do_step, self._set_real, self._get_real, self._get_boolean = (
            _same_signature(getattr(lib, name), getattr(dll, name))
            for name in ("fmi2DoStep", "fmi2SetReal", "fmi2GetReal", "fmi2GetBoolean")
        )

    # -- set-up -------------------------------------------------------------------------------

    def setup(self, parameters: Mapping[str, float | bool] | None = None, start_time: float = 0.0) -> None:
        """Set parameters and initialise; unknown names are errors that name them."""
        parameters = dict(parameters or {})
        unknown = sorted(set(parameters) - set(self.parameters))
        if unknown:
            raise KeyError(f"unknown plant parameter(s) {unknown}; the FMU has {list(self.parameters)}")
        self._fmu.setupExperiment(startTime=start_time)
        self._fmu.enterInitializationMode()
        self.set(parameters)
        self._call(self._fmu.exitInitializationMode)
        self._init_done = True
        self.time = start_time

    def set(self, values: Mapping[str, float | bool]) -> None:
        """Set by name; the reals go in one call, so related values (mu_static with
        mu_kinetic) are checked together."""
        unknown = sorted(set(values) - set(self.variables))
        if unknown:
            raise KeyError(f"unknown plant variable(s) {unknown}")
        reals = {
            self.variables[n].valueReference: float(x) for n, x in values.items() if self.variables[n].type == "Real"
        }
        bools = {
            self.variables[n].valueReference: bool(x) for n, x in values.items() if self.variables[n].type == "Boolean"
        }
        if bools:
            self._call(self._fmu.setBoolean, list(bools), list(bools.values()))
        if reals:
            self._call(self._fmu.setReal, list(reals), list(reals.values()))

    # -- the hot path ---------------------------------------------------------------------------

    def set_inputs(self, values: Iterable[float]) -> None:
        """Inputs in the order of INPUTS."""
        self._in_buf[:] = values
        if self._set_real(self._c, self._in_vr, len(INPUTS), self._in_buf):
            raise PlantError(f"the FMU refused the inputs {list(values)}: {self._last_log()}")

    def step(self, h: float) -> None:
        if self._do_step(self._c, self.time, h, 1):
            raise PlantError(f"fmi2DoStep({self.time}, {h}) failed: {self._last_log()}")
        self.time += h

    def real_values(self) -> list[float]:
        """Real outputs in the order of `real_outputs`."""
        self._get_real(self._c, self._out_vr, len(self._out_vr), self._out_buf)
        return self._out_buf[:]

    def bool_values(self) -> list[bool]:
        self._get_boolean(self._c, self._bool_vr, len(self._bool_vr), self._bool_buf)
        return [b != 0 for b in self._bool_buf]

    def read_outputs(self) -> list[float | bool]:
        """Every output in the order of `output_names`: the reals in one fmi2GetReal call and the
        Booleans in one fmi2GetBoolean call, each into its preallocated buffer."""
        values: list[float | bool] = self.real_values()
        values += self.bool_values()
        return values

    def get(self, names: Iterable[str]) -> dict[str, float | bool]:
        out: dict[str, float | bool] = {}
        for name in names:
            var = self.variables[name]
            if var.type == "Boolean":
                out[name] = bool(self._fmu.getBoolean([var.valueReference])[0])
            else:
                out[name] = self._fmu.getReal([var.valueReference])[0]
        return out

    def reset(self) -> None:
        """Back to the instantiated state (FMI's way out of an error), ready for `setup`."""
        self._fmu.reset()
        self._init_done = False
        self.time = 0.0

    # -- tear-down --------------------------------------------------------------------------------

    def close(self) -> None:
        if self._fmu is None:
            return
        if self._init_done:
            try:
                self._fmu.terminate()
            except FMICallException:  # after an error only free is allowed; it releases everything
                pass
        self._fmu.freeInstance()
        self._fmu = None
        shutil.rmtree(self._unzipdir, ignore_errors=True)

    def __enter__(self) -> Plant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _call(self, fn, *args):  # noqa: ANN001, ANN202 - thin wrapper over fmpy's checked calls
        try:
            return fn(*args)
        except FMICallException as e:  # it carries the status only; the message is in the log
            raise PlantError(f"{e}: {self._last_log()}") from None

    def _last_log(self) -> str:
        return self.log[-1] if self.log else "(no message)"


def _same_signature(function, declared):  # noqa: ANN001, ANN202 - ctypes function objects
    function.argtypes, function.restype = declared.argtypes, declared.restype
    return function


def _logging_callbacks(log: list[str]) -> fmi2CallbackFunctions:
    """FMI callbacks whose logger appends the FMU's messages to `log` (kept for error reports)."""

    def logger(env, instance, status, category, message):  # noqa: ANN001, ANN202 - C callback
        log.append(f"[{category.decode(errors='replace')}] {message.decode(errors='replace')}")

    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(logger)
    callbacks.allocateMemory = _fmpy_callbacks.allocateMemory
    callbacks.freeMemory = _fmpy_callbacks.freeMemory
    return callbacks


@functools.cache
def _checker() -> Plant:
    """One instance kept for `refusal`: instantiating costs milliseconds, a reset microseconds."""
    plant = Plant(instance_name="parameter-check")
    atexit.register(plant.close)
    return plant


def refusal(parameters: Mapping[str, float | bool]) -> str | None:
    """What the FMU says when it refuses these parameter values, or None when it takes them.

    The FMU's own check (model.c: signs, ranges, mu_kinetic <= mu_static, a mass matrix
    that can be inverted) is the rule: a scenario asks it here, before any run, rather than
    restating it in Python."""
    plant = _checker()
    plant.reset()
    plant.log.clear()
    try:
        plant.setup(parameters)
    except PlantError:
        message = plant.log[-1] if plant.log else "refused (no message)"
        return re.sub(r"^\[\w+\] \w+: ", "", message)  # "[logStatusError] fmi2ExitInitializationMode: "
    return None
