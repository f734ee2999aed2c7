"""The plant FMU as an FMU: accuracy of its Co-Simulation, FMI 2 against FMI 3, compliance,
lifecycle, and bad input."""

from __future__ import annotations

import math
import shutil
import zipfile

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu

from controllers.laws.on_truth import FEEDBACK_OUTPUTS, lqr_feedback
from controllers.reference import Reference
from rig.plant.fmu import Plant, PlantError
from tests.fmu_me import STATES, ModelExchange, simulate_me_sampled


def _v_ref(t: float) -> float:
    return 0.0 if t < 0.5 else 0.8


def _s_ref(t: float) -> float:
    return max(0.0, t - 0.5) * 0.8


def busy_reference(t: float) -> Reference:
    """Drive off at 0.5 s, turn at 0.4 rad/s between 4 s and 8 s."""
    omega = 0.4 if 4.0 <= t < 8.0 else 0.0
    theta = 0.4 * (min(max(t, 4.0), 8.0) - 4.0)
    return Reference(s=_s_ref(t), v=_v_ref(t), theta=theta, omega=omega)


def busy_feedforward(t: float) -> tuple[float, float]:
    """Torque steps and sines on top of the feedback."""
    step = 0.5 if 1.0 <= t < 3.0 else (-0.3 if 6.0 <= t < 7.0 else 0.0)
    sine = 0.3 * math.sin(2 * math.pi * 0.7 * t)
    return step + sine, step - 0.5 * sine


def test_cosimulation_at_1ms_matches_model_exchange_under_cvode(plant_fmu2):
    """Default CS settings against CVODE at rtol 1e-12, same sampled controller, 10 s."""
    dt, n = 1e-3, 10_000
    ctrl = lqr_feedback(period=dt, reference=busy_reference, feedforward=busy_feedforward)

    with Plant(plant_fmu2) as plant:
        plant.setup({})
        cs = [plant.get(STATES)]
        for i in range(n):
            plant.set(ctrl(i * dt, cs[-1]))
            plant.step(dt)
            cs.append(plant.get(STATES))
    cs_arr = np.array([[row[s] for s in STATES] for row in cs])

    me = ModelExchange(plant_fmu2)
    try:
        me_arr = simulate_me_sampled(
            me, lambda t, m: ctrl(t, dict(zip(FEEDBACK_OUTPUTS, m.get(*FEEDBACK_OUTPUTS)))), dt, n, STATES, rtol=1e-12
        )
    finally:
        me.close()

    assert np.ptp(cs_arr[:, STATES.index("x")]) > 3.0 and np.ptp(cs_arr[:, STATES.index("theta")]) > 1.0
    err = np.max(np.abs(cs_arr - me_arr), axis=0)
    assert np.all(err < 1e-6), dict(zip(STATES, err))


def open_loop_input(t_end: float = 1.5, dt: float = 1e-3) -> np.ndarray:
    t = np.arange(0.0, t_end + dt / 2, dt)
    sig = np.zeros(len(t), dtype=[("time", float), ("tau_L", float), ("tau_R", float)])
    sig["time"] = t
    sig["tau_L"] = 0.4 * np.sin(3 * t) + 0.2
    sig["tau_R"] = 0.4 * np.sin(3 * t) - 0.2
    return sig


@pytest.mark.parametrize("fmi_type", ["CoSimulation", "ModelExchange"])
def test_fmi2_and_fmi3_give_the_same_trajectories(plant_fmu2, plant_fmu3, fmi_type):
    out = ["x", "y", "theta", "alpha", "v", "omega", "alpha_dot", "F_lat", "energy"]
    kw = dict(
        fmi_type=fmi_type,
        stop_time=1.5,
        output_interval=1e-3,
        input=open_loop_input(),
        start_values={"alpha_0": 0.01},
        output=out,
        relative_tolerance=1e-10,
    )
    r2, r3 = simulate_fmu(str(plant_fmu2), **kw), simulate_fmu(str(plant_fmu3), **kw)
    assert np.ptp(r2["alpha"]) > 0.01 and np.ptp(r2["theta"]) > 0.01
    for name in out:
        if fmi_type == "CoSimulation":  # same C model, same steps: bit-identical
            np.testing.assert_array_equal(r3[name], r2[name], err_msg=name)
        else:
            np.testing.assert_allclose(r3[name], r2[name], atol=1e-7, err_msg=name)


@pytest.mark.parametrize("which", [2, 3])
def test_fmpy_validate_reports_nothing(plant_fmu2, plant_fmu3, which):
    fmu = plant_fmu2 if which == 2 else plant_fmu3
    assert validate_fmu(str(fmu)) == []
    md = read_model_description(str(fmu), validate=True)
    assert md.modelExchange is not None and md.coSimulation is not None
    for v in md.modelVariables:
        assert v.description, f"{v.name} has no description"
        if v.type in ("Real", "Float64"):
            assert v.unit or v.declaredType, f"{v.name} has no unit"


@pytest.mark.parametrize("which", [2, 3])
def test_fmu_carries_binaries_sources_and_documentation(plant_fmu2, plant_fmu3, which):
    fmu = plant_fmu2 if which == 2 else plant_fmu3
    names = zipfile.ZipFile(fmu).namelist()
    platform = "linux64" if which == 2 else "x86_64-linux"
    assert f"binaries/{platform}/WheeledInvertedPendulum.so" in names
    assert "sources/model.c" in names and "documentation/index.html" in names
    if which == 3:
        assert "sources/buildDescription.xml" in names


@pytest.mark.parametrize("which", [2, 3])
def test_sources_compile_into_a_working_binary(plant_fmu2, plant_fmu3, which, tmp_path):
    """A user on another platform (an aarch64 rig computer) builds the binary from sources/."""
    from fmpy.build import build_platform_binary

    unzipped = tmp_path / "plant"
    zipfile.ZipFile(plant_fmu2 if which == 2 else plant_fmu3).extractall(unzipped)
    shutil.rmtree(unzipped / "binaries")  # the test proves the sources alone build
    build_platform_binary(unzipped)
    r = simulate_fmu(str(unzipped), stop_time=0.5, start_values={"alpha_0": 0.05}, output=["alpha"])
    assert r["alpha"][-1] > 0.05


@pytest.mark.parametrize("which", [2, 3])
@pytest.mark.parametrize("fmi_type", ["ModelExchange", "CoSimulation"])
def test_fmpy_simulates_a_fall_and_keeps_stepping(plant_fmu2, plant_fmu3, which, fmi_type):
    fmu = plant_fmu2 if which == 2 else plant_fmu3
    r = simulate_fmu(
        str(fmu),
        fmi_type=fmi_type,
        stop_time=4.0,
        output_interval=1e-3,
        start_values={"alpha_0": 0.05},
        output=["alpha", "fallen", "v", "energy"],
    )
    assert r["fallen"][-1] and not r["fallen"][0]
    fall = np.argmax(r["fallen"])
    assert r["alpha"][fall] == pytest.approx(1.4, abs=1e-9)
    assert np.all(r["alpha"][fall:] == r["alpha"][-1]) and np.all(r["v"][fall:] == 0)
    assert r["time"][-1] == pytest.approx(4.0)


def test_many_lifecycles_two_instances_and_bit_identical_repeats(plant_fmu2):
    md = read_model_description(str(plant_fmu2))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    d = extract(str(plant_fmu2))
    try:

        def run(fmu: FMU2Slave, alpha0: float, n: int = 200) -> list[float]:
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
            fmu.setReal([vr["alpha_0"]], [alpha0])
            fmu.exitInitializationMode()
            out = []
            for i in range(n):
                fmu.setReal([vr["tau_L"], vr["tau_R"]], [0.3 * math.sin(i * 1e-2), 0.1])
                fmu.doStep(i * 1e-3, 1e-3)
                out.append(fmu.getReal([vr["alpha"]])[0])
            return out

        def make(name: str) -> FMU2Slave:
            f = FMU2Slave(
                guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name
            )
            f.instantiate()
            return f

        a, b = make("a"), make("b")
        first_a, first_b = run(a, 0.02), run(b, -0.03)  # interleaved instances, no shared state
        assert first_a != first_b
        for _ in range(30):  # reset and re-initialise
            a.reset()
            assert run(a, 0.02) == first_a
        a.terminate(), b.terminate()
        a.freeInstance(), b.freeInstance()
        for i in range(100):  # instantiate and free many times
            f = make(f"c{i}")
            assert run(f, 0.02, n=20) == first_a[:20]
            f.terminate()
            f.freeInstance()
    finally:
        shutil.rmtree(d, ignore_errors=True)


@pytest.mark.parametrize(
    "parameters, message",
    [
        ({"m_body": -1.0}, "m_body"),
        ({"r_wheel": 0.0}, "r_wheel"),
        ({"I_wheel": float("inf")}, "I_wheel"),
        ({"l_com": float("nan")}, "l_com"),
        ({"mu_static": 0.3, "mu_kinetic": 0.5}, "mu_kinetic"),
    ],
)
def test_non_physical_parameters_are_refused_with_a_message(plant_fmu2, parameters, message):
    with Plant(plant_fmu2) as plant:
        with pytest.raises(PlantError, match=message):
            plant.setup(parameters)


def test_nan_and_infinite_inputs_are_refused_and_reset_recovers(plant_fmu2):
    """FMI semantics: a refused value is an error; after it only reset (or free) is accepted."""
    with Plant(plant_fmu2) as plant:
        for bad in (float("nan"), float("inf"), -float("inf")):
            plant.setup({})
            with pytest.raises(PlantError, match="tau_L"):
                plant.set({"tau_L": bad})
            with pytest.raises(PlantError):
                plant.step(1e-3)
            plant.reset()
        plant.setup({})
        plant.set({"tau_L": 0.1})
        plant.step(1e-3)
        assert plant.get(["v"])["v"] > 0


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda p: p.step(1e-3), "fmi2DoStep"),
        (lambda p: (p.setup({}), p.set({"m_body": 12.0})), "m_body"),
        (lambda p: (p.setup({}), p.set({"x": 1.0})), "x"),
        (lambda p: (p.setup({}), p.step(-1e-3)), "fmi2DoStep"),
    ],
    ids=["doStep-before-init", "fixed-parameter-after-init", "set-an-output", "negative-step"],
)
def test_calls_in_the_wrong_state_return_errors_with_messages(plant_fmu2, call, message):
    with Plant(plant_fmu2) as plant:
        with pytest.raises(PlantError, match=message):
            call(plant)
        assert any(message in line for line in plant.log), plant.log
