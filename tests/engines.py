"""Run one FMI 2.0 Co-Simulation FMU in three independent engines, like for like.

* ``simulate_libcosim``: Open Simulation Platform's libcosim (PyPI ``libcosimpy``);
* ``simulate_ecos``: Ecos (PyPI ``ecospy``; its ``libecosc.so`` needs Debian's
  ``libtbb12``);
* ``simulate_fmpy_cs``: fmpy's low-level ``FMU2Slave``, the reference.

All three take the same arguments and do the same thing: one instance named
``plant``; the start values set in initialization mode (that is where both
engines set them); then ``n_steps`` fixed communication steps of ``step``
seconds. Before step k the inputs are set to ``inputs(k * step)`` (a zero-order
hold of the callable at the step's start time, the same float in every engine).
They return ``(result, log)``: ``result`` is a NumPy structured array with a
``time`` column (the engine's own clock) and one column per output (``f8`` for
Real, ``?`` for Boolean), ``n_steps + 1`` rows from t = 0 (after
initialization) to the end; ``log`` is every line that the engine (and the FMU)
printed meanwhile, captured at the file-descriptor level. libcosim's lines look
like ``[<date>] [<thread>] [error]   [FMI Library: FMI2XML] ...``.

If the engine fails, ``EngineError`` is raised; its ``log`` holds the captured
lines and its message repeats the ``[error]``/``[warning]`` ones.

Run ``python tests/engines.py FMU`` to compare the three on the plant scenario.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import math
import os
import shutil
import sys
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path

import numpy as np

StartValues = Mapping[str, "float | bool"]

INSTANCE = "plant"


class EngineError(RuntimeError):
    """An engine refused the FMU or failed while simulating it."""

    def __init__(self, engine: str, message: str, log: Sequence[str]):
        self.engine = engine
        self.message = message
        self.log = list(log)
        flagged = [line for line in self.log if _is_flagged(line)]
        text = f"{engine}: {message}"
        if flagged:
            text += "\n  engine log (errors and warnings):\n    " + "\n    ".join(flagged)
        super().__init__(text)


def _is_flagged(line: str) -> bool:
    low = line.lower()
    return any(tag in low for tag in ("[error]", "[warning]", "[warn]", "[err]", "[critical]", "[fatal]"))


def error_lines(log: Sequence[str]) -> list[str]:
    """The captured lines that libcosim/Ecos tag as errors (``[error]``, spdlog's ``[err]`` ...)."""
    return [line for line in log if _is_error(line)]


def _is_error(line: str) -> bool:
    return any(t in line.lower() for t in ("[error]", "[err]", "[critical]", "[fatal]"))


def error_report(log: Sequence[str]) -> str:
    """The error lines, each after the line before it (FMI Library logs ``[Line:N] Detected during parsing:`` there)."""
    out: list[str] = []
    for i, line in enumerate(log):
        if _is_error(line):
            if i > 0 and not _is_error(log[i - 1]) and "Detected during parsing" in log[i - 1]:
                out.append(log[i - 1])
            out.append(line)
    return "\n".join(out)


# --------------------------------------------------------------------------- log capture

_libc = ctypes.CDLL(None)


def _flush_all() -> None:
    for stream in (sys.stdout, sys.stderr, sys.__stdout__, sys.__stderr__):
        with contextlib.suppress(Exception):
            stream.flush()
    _libc.fflush(None)  # C stdio buffers (std::cout is synced with them)


@contextlib.contextmanager
def capture_output() -> Iterator[list[str]]:
    """Capture everything written to file descriptors 1 and 2 (C, C++ and Python).

    The list it yields is filled when the block ends (also when it raises).
    Python-level ``print`` (fmpy's FMU logger) is captured via ``sys.stdout``.
    """
    lines: list[str] = []
    _flush_all()
    tmp = tempfile.TemporaryFile()
    saved = {fd: os.dup(fd) for fd in (1, 2)}
    try:
        for fd in saved:
            os.dup2(tmp.fileno(), fd)
        text = open(tmp.fileno(), "w", closefd=False, encoding="utf-8", errors="replace")
        with contextlib.redirect_stdout(text), contextlib.redirect_stderr(text):
            try:
                yield lines
            finally:
                text.close()  # flushes; closefd=False keeps the file open
    finally:
        _flush_all()
        for fd, copy in saved.items():
            os.dup2(copy, fd)
            os.close(copy)
        tmp.seek(0)
        lines.extend(tmp.read().decode("utf-8", errors="replace").splitlines())
        tmp.close()


def _run_captured(engine: str, body: Callable[[], np.ndarray]) -> tuple[np.ndarray, list[str]]:
    failure: BaseException | None = None
    result = None
    with capture_output() as log:
        try:
            result = body()
        except Exception as exc:  # noqa: BLE001 - re-raised below with the log
            failure = exc
        finally:
            gc.collect()  # destroy the engine's C objects while still capturing
    if failure is not None:
        message = failure.message if isinstance(failure, EngineError) else f"{type(failure).__name__}: {failure}"
        raise EngineError(engine, message, log) from failure
    assert result is not None
    return result, log


# --------------------------------------------------------------------------- helpers


def _result_array(outputs: Sequence[str], is_bool: Mapping[str, bool], n_rows: int) -> np.ndarray:
    dtype = [("time", "f8")] + [(name, "?" if is_bool[name] else "f8") for name in outputs]
    result = np.zeros(n_rows, dtype=dtype)
    for name in outputs:
        if not is_bool[name]:
            result[name] = np.nan
    result["time"] = np.nan
    return result


def _input_times(step: float, n_steps: int) -> list[float]:
    return [k * step for k in range(n_steps)]


def _fmpy_variables(fmu: Path) -> dict[str, tuple[int, str]]:
    from fmpy import read_model_description

    md = read_model_description(str(fmu), validate=False)
    return {v.name: (v.valueReference, v.type) for v in md.modelVariables}


def _check_names(engine: str, names: Sequence[str], known: Mapping[str, object], what: str) -> None:
    missing = [n for n in names if n not in known]
    if missing:
        raise EngineError(engine, f"no {what} named {missing} in the FMU", [])


# --------------------------------------------------------------------------- libcosim

_LOG_LEVELS = {"trace": 0, "debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}


def simulate_libcosim(
    fmu: Path,
    start_values: StartValues,
    inputs: Callable[[float], Mapping[str, float]] | None,
    step: float,
    n_steps: int,
    outputs: list[str],
    *,
    log_level: str = "info",
) -> tuple[np.ndarray, list[str]]:
    """Simulate ``fmu`` in libcosim (fixed-step algorithm, one local slave).

    API used: ``CosimExecution.from_step_size`` (ns), ``CosimLocalSlave`` +
    ``add_local_slave``, ``real/boolean_initial_value``, an override
    ``CosimManipulator`` (``slave_real_values`` before each ``step(1)``), a
    time-series observer for the Real outputs (it also samples step 0) and a
    file observer configured for the Boolean outputs (the only observer that
    records Booleans at step 0). ``log_level``: trace, debug, info, ...
    """
    fmu = Path(fmu).resolve()

    def body() -> np.ndarray:
        from libcosimpy import CosimLogging
        from libcosimpy._internal import (
            get_last_error_message,
            libcosimc,
            wrap_function,
        )
        from libcosimpy.CosimEnums import CosimVariableType
        from libcosimpy.CosimExecution import CosimExecution
        from libcosimpy.CosimManipulator import CosimManipulator
        from libcosimpy.CosimObserver import CosimObserver
        from libcosimpy.CosimSlave import CosimLocalSlave

        def fail(what: str) -> EngineError:
            return EngineError("libcosim", f"{what}: {get_last_error_message()}", [])

        CosimLogging.log_output_level(CosimLogging.CosimLogLevel(_LOG_LEVELS[log_level]))
        step_ns = round(step * 1e9)
        if step_ns <= 0 or abs(step_ns * 1e-9 - step) > 1e-12 * step:
            raise EngineError("libcosim", f"step {step!r} s is not a whole number of nanoseconds", [])

        execution = CosimExecution.from_step_size(step_ns)
        slave = CosimLocalSlave(fmu_path=str(fmu), instance_name=INSTANCE)
        if not slave.ptr():
            raise fail("cosim_local_slave_create failed")
        index = execution.add_local_slave(slave)
        if index < 0:
            raise fail("cosim_execution_add_slave failed")

        variables = {
            v.name.decode(): (v.reference, CosimVariableType(v.type)) for v in execution.slave_variables(index)
        }
        _check_names("libcosim", list(start_values), variables, "variable")
        _check_names("libcosim", outputs, variables, "output")
        is_bool = {n: variables[n][1] == CosimVariableType.BOOLEAN for n in outputs}

        for name, value in start_values.items():
            vr, vtype = variables[name]
            if vtype == CosimVariableType.BOOLEAN:
                ok = execution.boolean_initial_value(index, vr, bool(value))
            elif vtype == CosimVariableType.REAL:
                ok = execution.real_initial_value(index, vr, float(value))
            elif vtype == CosimVariableType.INTEGER:
                ok = execution.integer_initial_value(index, vr, int(value))
            else:
                raise EngineError("libcosim", f"start value for {name}: unsupported type {vtype}", [])
            if not ok:
                raise fail(f"setting the initial value of {name}")

        series = CosimObserver.create_time_series()
        if not execution.add_observer(series):
            raise fail("adding the time-series observer")
        real_outputs = [n for n in outputs if not is_bool[n]]
        for name in real_outputs:
            if not series.start_time_series(index, variables[name][0], CosimVariableType.REAL):
                raise fail(f"observing {name}")

        bool_outputs = [n for n in outputs if is_bool[n]]
        tmpdir = Path(tempfile.mkdtemp(prefix="libcosim_obs_"))
        file_observer = None
        try:
            if bool_outputs:
                file_observer = _LibcosimFileObserver(
                    tmpdir, INSTANCE, bool_outputs, libcosimc(), wrap_function, CosimObserver
                )
                if not execution.add_observer(file_observer):
                    raise fail("adding the file observer")

            manipulator = CosimManipulator.create_override()
            if not execution.add_manipulator(manipulator):
                raise fail("adding the override manipulator")
            input_vrs: dict[str, int] = {}
            for k, t in enumerate(_input_times(step, n_steps)):
                if inputs is not None:
                    values = dict(inputs(t))
                    if k == 0:
                        _check_names("libcosim", list(values), variables, "input")
                        input_vrs = {n: variables[n][0] for n in values}
                    if values and not manipulator.slave_real_values(
                        index, [input_vrs[n] for n in values], [float(v) for v in values.values()]
                    ):
                        raise fail(f"overriding the inputs at step {k}")
                if not execution.step(1):
                    raise fail(f"step {k} (t = {t})")

            result = _result_array(outputs, is_bool, n_steps + 1)
            n_rows = n_steps + 1
            get_samples = wrap_function(
                lib=libcosimc(),
                funcname="cosim_observer_slave_get_real_samples",
                argtypes=[
                    type(series.ptr()),
                    ctypes.c_int,
                    ctypes.c_uint32,
                    ctypes.c_int64,
                    ctypes.c_size_t,
                    ctypes.POINTER(ctypes.c_double),
                    ctypes.POINTER(ctypes.c_int64),
                    ctypes.POINTER(ctypes.c_int64),
                ],
                restype=ctypes.c_int64,
            )
            times_ns = None
            for name in real_outputs:
                values = (ctypes.c_double * n_rows)()
                steps = (ctypes.c_int64 * n_rows)()
                times = (ctypes.c_int64 * n_rows)()
                count = get_samples(series.ptr(), index, variables[name][0], 0, n_rows, values, steps, times)
                if count != n_rows or list(steps) != list(range(n_rows)):
                    raise fail(f"time series of {name}: got {count} samples, expected {n_rows}")
                result[name] = np.frombuffer(values, dtype=np.float64)
                times_ns = np.frombuffer(times, dtype=np.int64).copy()
            if times_ns is None:
                times_ns = np.arange(n_rows, dtype=np.int64) * step_ns
            result["time"] = times_ns / 1e9

            del manipulator
            if file_observer is not None:
                file_observer.destroy()  # the execution still holds it
            del series, execution, slave
            gc.collect()
            if file_observer is not None:
                booleans = file_observer.read()
                for name in bool_outputs:
                    column = booleans[name]
                    if len(column) != n_rows:
                        raise EngineError(
                            "libcosim", f"file observer wrote {len(column)} rows of {name}, expected {n_rows}", []
                        )
                    result[name] = column
            return result
        finally:
            shutil.rmtree(tmpdir, ignore_errors=True)

    return _run_captured("libcosim", body)


class _LibcosimFileObserver:
    """libcosim's file observer from a LogConfig.xml (libcosimpy 0.0.6 leaves ``from_cfg`` commented out)."""

    def __init__(self, directory: Path, instance: str, names: Sequence[str], lib, wrap_function, observer_cls):
        self.directory = directory
        self.instance = instance
        self.names = list(names)
        config = directory / "LogConfig.xml"
        variables = "".join(f'<variable name="{n}"/>' for n in self.names)
        config.write_text(
            '<?xml version="1.0" encoding="utf-8"?>'
            f'<simulators timeStampedFileNames="false"><simulator name="{instance}" decimationFactor="1">'
            f"{variables}</simulator></simulators>"
        )
        pointer_type = ctypes.POINTER(observer_cls)
        create = wrap_function(
            lib=lib,
            funcname="cosim_file_observer_create_from_cfg",
            argtypes=[ctypes.c_char_p, ctypes.c_char_p],
            restype=pointer_type,
        )
        self._destroy = wrap_function(
            lib=lib, funcname="cosim_observer_destroy", argtypes=[pointer_type], restype=ctypes.c_int
        )
        self._ptr = create(str(directory / "out").encode(), str(config).encode())
        if not self._ptr:
            raise RuntimeError("cosim_file_observer_create_from_cfg failed")

    def ptr(self):
        return self._ptr

    def destroy(self) -> None:
        if self._ptr:
            self._destroy(self._ptr)
            self._ptr = None

    def read(self) -> dict[str, np.ndarray]:
        # This libcosim ignores timeStampedFileNames="false": plant_<date>_<time>.csv.
        paths = sorted((self.directory / "out").glob(f"{self.instance}*.csv"))
        if len(paths) != 1:
            raise RuntimeError(f"expected one CSV from libcosim's file observer, found {paths}")
        lines = paths[0].read_text().splitlines()
        header = [h.strip() for h in lines[0].split(",")]
        rows = [line.split(",") for line in lines[1:] if line.strip()]
        steps = [int(r[header.index("StepCount")]) for r in rows]
        if steps != list(range(len(steps))):
            raise RuntimeError(f"file observer rows are not steps 0..n: {steps[:5]} ...")
        out: dict[str, np.ndarray] = {}
        for name in self.names:
            column = next(i for i, h in enumerate(header) if h.split(" [")[0] == name)
            out[name] = np.array([r[column].strip() in ("1", "true") for r in rows], dtype=bool)
        return out


# --------------------------------------------------------------------------- Ecos


def simulate_ecos(
    fmu: Path,
    start_values: StartValues,
    inputs: Callable[[float], Mapping[str, float]] | None,
    step: float,
    n_steps: int,
    outputs: list[str],
    *,
    log_level: str = "info",
) -> tuple[np.ndarray, list[str]]:
    """Simulate ``fmu`` in Ecos (fixed-step algorithm, one model instance).

    API used: ``EcosSimulationStructure.add_model`` and ``add_parameter_set``
    (start values, applied by ``EcosSimulation.init`` in initialization
    mode), ``set_real`` before each ``step(1)`` (Ecos applies pending sets
    right before the FMU's doStep), ``get_real``/``get_bool`` after it.
    Steps by count: ``step_until`` accumulates time and stops a step short.
    ``log_level``: trace, debug, info, warn, err, off.
    """
    fmu = Path(fmu).resolve()

    def body() -> np.ndarray:
        from ecospy import EcosLib, EcosSimulation, EcosSimulationStructure

        EcosLib.set_log_level(log_level)
        variables = _fmpy_variables(fmu)
        _check_names("ecos", list(start_values), variables, "variable")
        _check_names("ecos", outputs, variables, "output")
        is_bool = {n: variables[n][1] == "Boolean" for n in outputs}

        structure = EcosSimulationStructure()
        sim = None
        try:
            structure.add_model(INSTANCE, str(fmu))
            parameter_set = None
            if start_values:
                parameter_set = "start_values"
                values = {
                    f"{INSTANCE}::{name}": (value if isinstance(value, bool) else float(value))
                    for name, value in start_values.items()
                }
                if not structure.add_parameter_set(parameter_set, values):
                    raise EngineError("ecos", f"add_parameter_set: {EcosLib.get_last_error()}", [])
            sim = EcosSimulation(structure=structure, step_size=step)
            if not sim.init(0.0, parameter_set):
                raise EngineError("ecos", f"init: {EcosLib.get_last_error()}", [])

            result = _result_array(outputs, is_bool, n_steps + 1)
            ids = {n: f"{INSTANCE}::{n}" for n in outputs}

            def record(row: int) -> None:
                result["time"][row] = sim.get_time()
                for name in outputs:
                    result[name][row] = sim.get_bool(ids[name]) if is_bool[name] else sim.get_real(ids[name])

            record(0)
            for k, t in enumerate(_input_times(step, n_steps)):
                if inputs is not None:
                    for name, value in inputs(t).items():
                        sim.set_real(f"{INSTANCE}::{name}", float(value))
                sim.step(1)
                record(k + 1)
            sim.terminate()
            return result
        finally:
            if sim is not None:
                sim.free()
            structure.free()

    return _run_captured("ecos", body)


# --------------------------------------------------------------------------- fmpy


def simulate_fmpy_cs(
    fmu: Path,
    start_values: StartValues,
    inputs: Callable[[float], Mapping[str, float]] | None,
    step: float,
    n_steps: int,
    outputs: list[str],
) -> tuple[np.ndarray, list[str]]:
    """The reference: fmpy's ``FMU2Slave`` driven exactly as the engines drive the FMU.

    instantiate, setupExperiment(0), enterInitializationMode, set the start
    values, exitInitializationMode; then per step: setReal(inputs(k*step)),
    doStep(k*step, step), getReal/getBoolean.
    """
    fmu = Path(fmu).resolve()

    def body() -> np.ndarray:
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        md = read_model_description(str(fmu), validate=False)
        if md.coSimulation is None:
            raise EngineError("fmpy", "the FMU has no Co-Simulation interface", [])
        variables = {v.name: (v.valueReference, v.type) for v in md.modelVariables}
        _check_names("fmpy", list(start_values), variables, "variable")
        _check_names("fmpy", outputs, variables, "output")
        is_bool = {n: variables[n][1] == "Boolean" for n in outputs}
        real_out = [variables[n][0] for n in outputs if not is_bool[n]]
        bool_out = [variables[n][0] for n in outputs if is_bool[n]]

        unzipdir = extract(str(fmu))
        slave = FMU2Slave(
            guid=md.guid,
            unzipDirectory=unzipdir,
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName=INSTANCE,
        )
        instantiated = False
        try:
            slave.instantiate()
            instantiated = True
            slave.setupExperiment(startTime=0.0)
            slave.enterInitializationMode()
            for name, value in start_values.items():
                vr, vtype = variables[name]
                if vtype == "Boolean":
                    slave.setBoolean([vr], [bool(value)])
                elif vtype == "Integer":
                    slave.setInteger([vr], [int(value)])
                else:
                    slave.setReal([vr], [float(value)])
            slave.exitInitializationMode()

            result = _result_array(outputs, is_bool, n_steps + 1)

            def record(row: int, t: float) -> None:
                result["time"][row] = t
                reals = iter(slave.getReal(real_out) if real_out else [])
                bools = iter(slave.getBoolean(bool_out) if bool_out else [])
                for name in outputs:
                    result[name][row] = bool(next(bools)) if is_bool[name] else next(reals)

            record(0, 0.0)
            for k, t in enumerate(_input_times(step, n_steps)):
                if inputs is not None:
                    values = inputs(t)
                    if values:
                        slave.setReal([variables[n][0] for n in values], [float(v) for v in values.values()])
                slave.doStep(currentCommunicationPoint=t, communicationStepSize=step)
                record(k + 1, (k + 1) * step)
            slave.terminate()
            return result
        finally:
            if instantiated:
                slave.freeInstance()
            else:
                slave.freeLibrary()
            shutil.rmtree(unzipdir, ignore_errors=True)

    return _run_captured("fmpy", body)


# --------------------------------------------------------------------------- comparison


def max_differences(a: np.ndarray, b: np.ndarray, names: Sequence[str] | None = None) -> dict[str, float]:
    """Largest absolute difference per column (Booleans: number of rows that differ)."""
    if a.shape != b.shape:
        raise ValueError(f"shapes differ: {a.shape} vs {b.shape}")
    names = list(names) if names is not None else [n for n in a.dtype.names]
    out: dict[str, float] = {}
    for name in names:
        if a.dtype[name] == np.bool_:
            out[name] = float(np.count_nonzero(a[name] != b[name]))
        else:
            diff = np.abs(a[name].astype(float) - b[name].astype(float))
            out[name] = math.inf if np.isnan(diff).any() else float(diff.max(initial=0.0))
    return out


PLANT_START = {"alpha_0": 0.02}
PLANT_STEP = 1e-3
PLANT_N_STEPS = 1500
PLANT_OUTPUTS = ["alpha", "v", "theta", "x", "fallen"]


def plant_inputs(t: float) -> dict[str, float]:
    """Both motors 0.3 sin(2 t) N.m."""
    tau = 0.3 * math.sin(2.0 * t)
    return {"tau_L": tau, "tau_R": tau}


def _main(argv: Sequence[str]) -> int:
    fmu = Path(argv[1] if len(argv) > 1 else "build/WheeledInvertedPendulum.fmu")
    runs = {}
    for name, fn in (("fmpy", simulate_fmpy_cs), ("libcosim", simulate_libcosim), ("ecos", simulate_ecos)):
        try:
            runs[name], log = fn(fmu, PLANT_START, plant_inputs, PLANT_STEP, PLANT_N_STEPS, PLANT_OUTPUTS)
        except EngineError as exc:
            print(f"{name}: FAILED\n{exc}")
            continue
        flagged = [line for line in log if _is_flagged(line)]
        print(f"{name}: {len(log)} log lines, {len(flagged)} flagged")
        for line in flagged:
            print("   ", line)
    if "fmpy" in runs:
        ref = runs["fmpy"]
        print("alpha range (fmpy):", float(ref["alpha"].min()), float(ref["alpha"].max()))
        for name in ("libcosim", "ecos"):
            if name in runs:
                print(f"max |{name} - fmpy|:", max_differences(runs[name], ref))
    return 0 if len(runs) == 3 else 1


if __name__ == "__main__":
    sys.exit(_main(sys.argv))
