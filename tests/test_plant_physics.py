"""The plant FMU against physics: equilibrium, energy, power, linearisation, symmetry, slip.

Every check here reads the real FMU (Model Exchange for the right-hand side at
chosen states, Co-Simulation for trajectories); nothing compares the FMU with
its own earlier output.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.laws.linear_model import STATE as LIN_STATE
from controllers.laws.linear_model import linearise
from controllers.laws.on_truth import lqr_feedback
from controllers.reference import Reference
from rig.plant.fmu import Plant
from tests.fmu_me import STATES, ModelExchange

INPUTS = ("tau_L", "tau_R", "F_dist_L", "F_dist_R", "tau_dist_pitch", "F_dist_lat")

# A robot with every inertia non-zero, so that no term of the equations hides behind a zero.
RICH = {
    "m_body": 12.0,
    "l_com": 0.6,
    "I_body_pitch": 0.8,
    "I_body_roll": 0.5,
    "I_body_yaw": 0.3,
    "m_chassis": 3.0,
    "I_chassis_yaw": 0.2,
    "m_wheel": 1.1,
    "I_wheel": 0.04,
    "I_wheel_diam": 0.02,
    "r_wheel": 0.2,
    "track": 0.6,
    "b_bearing": 0.0,
}

# Hanging below the axle, with ground contact out of reach: a stable swing that never
# falls, for conservation laws over long horizons.
HANGING = {"alpha_0": math.pi - 0.6, "alpha_fall": 4.0, "v_0": 0.5, "omega_0": 0.8, "alpha_dot_0": 0.3}


def run_cs(fmu, params, t_end, inputs=lambda t, y: {}, outputs=("energy",), step=1e-3):
    """Co-Simulation run with inputs(t, outputs-so-far) held over each step; returns an array per output."""
    with Plant(fmu) as plant:
        plant.setup(params)
        names = tuple(dict.fromkeys(outputs + ("phi_L", "phi_R", "alpha", "v", "alpha_dot", "theta", "omega")))
        y = plant.get(names)
        rows = [[y[n] for n in outputs]]
        for i in range(round(t_end / step)):
            plant.set(inputs(i * step, y))
            plant.step(step)
            y = plant.get(names)
            rows.append([y[n] for n in outputs])
    return np.array(rows, dtype=float)


@pytest.mark.parametrize("reaction", [True, False])
def test_upright_is_an_equilibrium_even_when_moving(plant_fmu2, reaction):
    me = ModelExchange(plant_fmu2, {**RICH, "reaction_torque": reaction})
    try:
        for v, omega in [(0.0, 0.0), (1.3, 0.0), (0.7, -0.9)]:
            me.set_state({"alpha": 0.0, "alpha_dot": 0.0, "v": v, "omega": omega})
            d = dict(zip(STATES, me.derivatives()))
            assert d["v"] == 0.0 and d["omega"] == 0.0 and d["alpha_dot"] == 0.0 and d["alpha"] == 0.0
    finally:
        me.close()
    traj = run_cs(plant_fmu2, {}, 10.0, outputs=("alpha", "x", "theta", "v"))
    assert np.all(traj == 0.0), "a robot at rest upright with no input must stay exactly there"


@pytest.mark.parametrize(
    "extra, slides",
    [({"mu_static": 3.0, "mu_kinetic": 3.0}, False), ({"mu_static": 0.0, "mu_kinetic": 0.0}, True)],
    ids=["sticking", "sliding-frictionless"],
)
def test_energy_is_conserved_without_torque_friction_or_disturbance(plant_fmu2, extra, slides):
    params = {**RICH, **HANGING, **extra}
    traj = run_cs(plant_fmu2, params, 10.0, outputs=("energy", "alpha", "v_lat", "slipping"))
    energy = traj[:, 0]
    drift = np.max(np.abs(energy - energy[0])) / abs(energy[0])
    assert drift < 1e-8, f"relative energy drift {drift:.2e} over 10 s"
    assert np.ptp(traj[:, 1]) > 0.5, "the body must actually swing"
    assert bool(traj[-1, 3]) == slides
    if slides:
        assert np.max(np.abs(traj[:, 2])) > 1e-3, "the frictionless robot must slide sideways"


def energy_gradient(me: ModelExchange, x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    grad = np.zeros(len(x))
    for i in range(len(x)):
        e = []
        for sgn in (1, -1):
            xi = x.copy()
            xi[i] += sgn * eps
            me.set_states(xi)
            e.append(me.get("energy")[0])
        grad[i] = (e[0] - e[1]) / (2 * eps)
    me.set_states(x)
    return grad


@pytest.mark.parametrize("reaction", [True, False])
def test_power_balance(plant_fmu2, reaction):
    """dE/dt = motor power on the wheel speed (relative to the body if the reaction acts on it)
    minus bearing losses plus the disturbances' power."""
    rng = np.random.default_rng(7)
    params = {**RICH, "b_bearing": 0.35, "reaction_torque": reaction}
    b = params["track"] / 2
    me = ModelExchange(plant_fmu2, params)
    try:
        for _ in range(20):
            u = dict(zip(INPUTS, rng.uniform(-3, 3, len(INPUTS))))
            me.set(u)
            state = dict(zip(STATES, rng.uniform(-1, 1, len(STATES))))
            state["v_lat"] = 0.0
            me.set_state(state)
            x = me.states()
            dE = energy_gradient(me, x) @ me.derivatives()
            dL, dR, v, w, da = me.get("phi_dot_L", "phi_dot_R", "v", "omega", "alpha_dot")
            k = 1.0 if reaction else 0.0
            motor = u["tau_L"] * (dL + (1 - k) * da) + u["tau_R"] * (dR + (1 - k) * da)
            bearing = params["b_bearing"] * (dL**2 + dR**2)
            disturbance = u["F_dist_L"] * (v - b * w) + u["F_dist_R"] * (v + b * w) + u["tau_dist_pitch"] * da
            expected = motor - bearing + disturbance
            assert dE == pytest.approx(expected, abs=1e-6 * max(1.0, abs(expected)))
    finally:
        me.close()


def fmu_jacobian(me: ModelExchange, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Central finite differences of the FMU's derivatives at upright rest, in the linear model's coordinates."""
    fmu_index = {"s": "x", "v": "v", "alpha": "alpha", "alpha_dot": "alpha_dot", "theta": "theta", "omega": "omega"}
    x0 = me.states()

    def f() -> np.ndarray:
        d = dict(zip(STATES, me.derivatives()))
        return np.array([d[fmu_index[n]] for n in LIN_STATE])

    A = np.zeros((6, 6))
    for j, name in enumerate(LIN_STATE):
        cols = []
        for sgn in (1, -1):
            x = x0.copy()
            x[STATES.index(fmu_index[name])] += sgn * eps
            me.set_states(x)
            cols.append(f())
        A[:, j] = (cols[0] - cols[1]) / (2 * eps)
    me.set_states(x0)
    B = np.zeros((6, 2))
    for j, name in enumerate(("tau_L", "tau_R")):
        cols = []
        for sgn in (1, -1):
            me.set({name: sgn * eps})
            cols.append(f())
        me.set({name: 0.0})
        B[:, j] = (cols[0] - cols[1]) / (2 * eps)
    return A, B


@pytest.mark.parametrize("reaction", [True, False])
@pytest.mark.parametrize("robot", ["li-zhang", "rich"])
def test_jacobian_at_upright_equals_the_analytic_linearisation(plant_fmu2, reaction, robot):
    params = {**({} if robot == "li-zhang" else {**RICH, "b_bearing": 0.2}), "reaction_torque": reaction}
    me = ModelExchange(plant_fmu2, params)
    try:
        A_fd, B_fd = fmu_jacobian(me)
    finally:
        me.close()
    A, B = linearise(params)
    np.testing.assert_allclose(A_fd, A, atol=1e-6)
    np.testing.assert_allclose(B_fd, B, atol=1e-6)


def test_li_zhang_linearisation_numbers():
    """The design note's numbers for the Li & Zhang robot, k = 1 (see the note on the yaw gain)."""
    A, B = linearise({"reaction_torque": True})
    i = {n: j for j, n in enumerate(LIN_STATE)}
    assert A[i["alpha_dot"], i["alpha"]] == pytest.approx(24.19, abs=5e-3)
    assert B[i["alpha_dot"], 0] == pytest.approx(-0.589, abs=5e-4)
    assert A[i["v"], i["alpha"]] == pytest.approx(-16.80, abs=5e-3)
    assert B[i["v"], 0] == pytest.approx(0.548, abs=5e-4)
    assert np.max(np.linalg.eigvals(A).real) == pytest.approx(4.92, abs=5e-3)
    # yaw: (b / r) / Ith with b = track / 2 = 0.5 and Ith = 2 (Mw + Iw / r^2) b^2 = 1.1
    assert B[i["omega"], 1] == pytest.approx(0.5 / 0.5 / 1.1, rel=1e-12)


def mirror_state(s: dict) -> dict:
    m = dict(s)
    for k in ("y", "theta", "v_lat", "omega"):
        m[k] = -s[k]
    m["phi_L"], m["phi_R"] = s["phi_R"], s["phi_L"]
    return m


def mirror_inputs(u: dict) -> dict:
    return {
        "tau_L": u["tau_R"],
        "tau_R": u["tau_L"],
        "F_dist_L": u["F_dist_R"],
        "F_dist_R": u["F_dist_L"],
        "tau_dist_pitch": u["tau_dist_pitch"],
        "F_dist_lat": -u["F_dist_lat"],
    }


@pytest.mark.parametrize("contact", ["stick", "slip"])
def test_left_right_mirror_symmetry(plant_fmu2, contact):
    rng = np.random.default_rng(3)
    params = {**RICH, "b_bearing": 0.1}
    if contact == "slip":
        params.update(mu_static=0.05, mu_kinetic=0.04)
    for _ in range(10):
        state = dict(zip(STATES, rng.uniform(-0.8, 0.8, len(STATES))))
        if contact == "slip":  # fast enough in a tight enough turn to leave the friction cone
            state.update(v=rng.choice([-1, 1]) * 1.5, omega=rng.choice([-1, 1]) * 1.5)
        u = dict(zip(INPUTS, rng.uniform(-2, 2, len(INPUTS))))
        results = []
        for s, inp in ((state, u), (mirror_state(state), mirror_inputs(u))):
            me = ModelExchange(plant_fmu2, params)
            try:
                me.set(inp)
                me.set_state({**s, "v_lat": 0.0})
                if contact == "slip":
                    me.enter_event_mode_and_update()
                    assert me.flag("slipping")
                results.append(dict(zip(STATES, me.derivatives())) | {"F_lat": me.get("F_lat")[0]})
            finally:
                me.close()
        d, dm = results
        expected = mirror_state(d) | {"F_lat": -d["F_lat"]}
        for k in expected:
            assert dm[k] == pytest.approx(expected[k], abs=1e-12), k


def test_mirrored_turn_gives_mirrored_trajectory(plant_fmu2):
    ff = lambda t: (0.4 * math.sin(3 * t), -0.4 * math.sin(3 * t))  # noqa: E731
    ref = lambda t: Reference(s=0.3 * t, v=0.3, theta=0.2 * t, omega=0.2)  # noqa: E731
    ref_m = lambda t: Reference(s=0.3 * t, v=0.3, theta=-0.2 * t, omega=-0.2)  # noqa: E731
    out = ("x", "y", "theta", "alpha")
    a = run_cs(plant_fmu2, {}, 5.0, lqr_feedback(reference=ref, feedforward=ff), out)
    b = run_cs(plant_fmu2, {}, 5.0, lqr_feedback(reference=ref_m, feedforward=lambda t: ff(t)[::-1]), out)
    assert np.ptp(a[:, 1]) > 0.1, "the robot must actually turn"
    np.testing.assert_allclose(b, a * [1, -1, -1, 1], atol=1e-12)


def random_robot(rng: np.random.Generator, reaction: bool) -> dict:
    return {
        "m_body": rng.uniform(2, 30),
        "l_com": rng.uniform(0.1, 1.5),
        "I_body_pitch": rng.uniform(0.05, 2),
        "I_body_roll": rng.uniform(0, 1),
        "I_body_yaw": rng.uniform(0, 1),
        "m_chassis": rng.uniform(0, 5),
        "I_chassis_yaw": rng.uniform(0, 0.5),
        "m_wheel": rng.uniform(0.1, 2),
        "I_wheel": rng.uniform(0.01, 0.6),
        "I_wheel_diam": rng.uniform(0, 0.3),
        "r_wheel": rng.uniform(0.05, 0.6),
        "track": rng.uniform(0.2, 1.2),
        "b_bearing": rng.uniform(0, 0.5),
        "imu_height": rng.uniform(-0.2, 1.0),
        "mu_kinetic": 0.3,
        "mu_static": 0.4,
        "reaction_torque": reaction,
    }


@pytest.mark.parametrize("contact", ["stick", "slip"])
def test_independent_lagrangian_derivation_agrees(plant_fmu2, contact):
    """The FMU's right-hand side, ground forces and IMU against tests/reference_model.py
    (a constrained Lagrangian in seven coordinates), on random robots, states and inputs."""
    from tests import reference_model as ref

    rng = np.random.default_rng(11 if contact == "stick" else 12)
    for trial in range(12):
        params = random_robot(rng, reaction=bool(trial % 2))
        if contact == "slip":
            params.update(mu_static=0.03, mu_kinetic=0.02)
        state = {
            "theta": rng.uniform(-3, 3),
            "alpha": rng.uniform(-1.2, 1.2),
            "v": rng.uniform(-2, 2),
            "v_lat": 0.0,
            "omega": rng.uniform(-2, 2),
            "alpha_dot": rng.uniform(-2, 2),
            "x": rng.uniform(-5, 5),
            "y": rng.uniform(-5, 5),
            "phi_L": 0.3,
            "phi_R": -0.2,
        }
        u = dict(zip(INPUTS, rng.uniform(-5, 5, len(INPUTS))))
        h = params.pop("imu_height")
        me = ModelExchange(plant_fmu2, params | {"imu_height": h})
        try:
            me.set(u)
            slip_dir = 0
            if contact == "slip":
                # out of the cone (a fast turn on a slippery floor), then sliding at some speed
                state.update(v=2.5, omega=2.0 * rng.choice([-1, 1]))
                me.set_state(state)
                me.enter_event_mode_and_update()
                assert me.flag("slipping")
                slip_dir = -int(np.sign(ref.accelerations(params, state, u)["F_lat"]))
                state["v_lat"] = 0.4 * slip_dir
            me.set_state(state)
            d = dict(zip(STATES, me.derivatives()))
            expect = ref.accelerations(params, state, u, contact=contact, slip_dir=slip_dir)
            pairs = {
                "v": "v_dot",
                "v_lat": "v_lat_dot",
                "omega": "omega_dot",
                "alpha_dot": "alpha_ddot",
                "x": "x_dot",
                "y": "y_dot",
                "phi_L": "phi_dot_L",
                "phi_R": "phi_dot_R",
            }
            for fmu_name, ref_name in pairs.items():
                assert d[fmu_name] == pytest.approx(expect[ref_name], abs=1e-8), (trial, fmu_name)
            F_lat, F_normal, energy = me.get("F_lat", "F_normal", "energy")
            assert F_lat == pytest.approx(expect["F_lat"], abs=1e-8)
            assert F_normal == pytest.approx(expect["F_normal"], abs=1e-8)
            assert energy == pytest.approx(ref.energy(params, state), abs=1e-8)
            gyro, acc = ref.imu(params, state, expect, h)
            np.testing.assert_allclose(me.get("gyro_x", "gyro_y", "gyro_z"), gyro, atol=1e-8)
            np.testing.assert_allclose(me.get("acc_x", "acc_y", "acc_z"), acc, atol=1e-8)
        finally:
            me.close()


def test_F_lat_is_the_lateral_constraint_multiplier_and_li_zhang_counts_wheel_spin(plant_fmu2):
    """F_lat is the multiplier of the no-slip constraint in the 7-coordinate Lagrangian; Li & Zhang's
    4-coordinate multiplier exceeds it by (2 Iw / r^2) v omega (wheel spin counted as translation)."""
    from tests import reference_model as ref

    state = {"theta": 0.0, "alpha": 0.0, "v": 0.1, "v_lat": 0.0, "omega": 0.05, "alpha_dot": 0.0}
    me = ModelExchange(plant_fmu2)
    try:
        me.set_state(state)
        F_lat = me.get("F_lat")[0]
    finally:
        me.close()
    expect = ref.accelerations({}, state, {})
    assert F_lat == pytest.approx(expect["F_lat"], abs=1e-12)
    assert F_lat == pytest.approx(10.4 * 0.1 * 0.05, rel=1e-12)  # mt v omega, the Li & Zhang scenario: ~0.05 N
    assert F_lat + 2 * 0.5 / 0.25 * 0.1 * 0.05 == pytest.approx(0.072, abs=1e-12)


@pytest.mark.parametrize("reaction", [True, False])
def test_fmu_jacobian_equals_the_symbolic_linearisation(plant_fmu2, reaction):
    from tests import reference_model as ref

    params = {**RICH, "b_bearing": 0.2, "reaction_torque": reaction}
    me = ModelExchange(plant_fmu2, params)
    try:
        A_fd, B_fd = fmu_jacobian(me)
    finally:
        me.close()
    A, B = ref.linearisation(params)  # state [alpha, v, omega, alpha_dot]
    rows = [LIN_STATE.index(n) for n in ref.LIN_STATE]
    np.testing.assert_allclose(A_fd[np.ix_(rows, rows)], A, atol=1e-6)
    np.testing.assert_allclose(B_fd[rows], B, atol=1e-6)


def test_slip_starts_outside_the_friction_cone_and_stops_again(plant_fmu2):
    """A tight turn at speed on a slippery floor (mu_static 0.05), balanced by an LQR: the wheels
    slide while the turn lasts, with F_lat on the kinetic cone, and grip again after it."""
    params = {"mu_static": 0.05, "mu_kinetic": 0.04}
    v_ref = lambda t: min(t, 2.0) * 0.75  # noqa: E731 - up to 1.5 m/s by 2 s
    s_ref = lambda t: 0.375 * min(t, 2.0) ** 2 + 1.5 * max(t - 2.0, 0.0)  # noqa: E731
    omega_ref = lambda t: 1.2 if 2.5 <= t < 3.0 else 0.0  # noqa: E731 - a half-second tight turn
    theta_ref = lambda t: 1.2 * (min(max(t, 2.5), 3.0) - 2.5)  # noqa: E731
    ctrl_reference = lambda t: Reference(s_ref(t), v_ref(t), theta_ref(t), omega_ref(t))  # noqa: E731
    ctrl = lqr_feedback(params, reference=ctrl_reference)
    out = ("slipping", "friction_use", "F_lat", "F_normal", "v_lat", "alpha", "fallen")
    traj = run_cs(plant_fmu2, params, 8.0, ctrl, out)
    slipping, use, F_lat, F_n, v_lat, _alpha, fallen = traj.T
    assert not fallen.any()
    starts, stops = np.flatnonzero(np.diff(slipping) > 0), np.flatnonzero(np.diff(slipping) < 0)
    assert len(starts) >= 1 and len(stops) >= 1 and stops[-1] > starts[0]
    assert slipping[0] == 0 and slipping[-1] == 0
    assert 2.5 <= starts[0] * 1e-3 < 3.0
    # the same manoeuvre on a grippy floor: no slip, and its lateral force leaves the 0.05 cone
    grip = run_cs(plant_fmu2, {}, 8.0, lqr_feedback({}, reference=ctrl_reference), ("slipping", "F_lat", "F_normal"))
    assert not grip[:, 0].any()
    assert np.max(np.abs(grip[:, 1]) / (0.05 * grip[:, 2])) > 1.0, "the turn asks for more than mu_static = 0.05 gives"
    sliding = slipping == 1
    np.testing.assert_allclose(np.abs(F_lat[sliding]), 0.04 * F_n[sliding], rtol=1e-9)
    assert np.max(np.abs(v_lat)) > 0.01
    assert np.all(v_lat[~sliding] == 0.0) and np.all(use[~sliding] <= 1.0 + 1e-9)


def test_a_straight_fall_lifts_no_wheel_sideways(plant_fmu2):
    """Falling fast, the normal force goes negative (the wheels would lift): with no lateral
    force that is no reason to slide, and friction use stays finite."""
    traj = run_cs(plant_fmu2, {"alpha_0": 0.05}, 2.0, outputs=("slipping", "fallen", "F_normal", "friction_use"))
    slipping, fallen, F_normal, use = traj.T
    assert F_normal.min() < 0 and fallen[-1]
    assert not slipping.any() and np.all(np.isfinite(use)) and use.max() == 0.0
