"""Physical self-checks of the reference model, and its comparison with the design note.

The first part checks ``reference_model`` against physics it must obey
(energy conservation, power balance, mirror symmetry, Newton's law for the
whole vehicle, consistency between its modes); each of these fails on a wrong
term.  The second part states the equations of the project's plant-model design
note, transcribed as the note wrote them (the plant itself: ``docs/plant-model.md``),
and compares them with the reference at random states, inputs and parameters.  ``python tests/test_reference_model.py`` prints
the comparison table.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping

import numpy as np
import pytest
import reference_model as rm
import sympy as sp
from scipy.integrate import solve_ivp

Params = dict[str, float | bool]
State = dict[str, float]
Y_KEYS = ("x", "y", "theta", "alpha", "v", "v_lat", "omega", "alpha_dot")


def random_params(rng: np.random.Generator, **overrides: float | bool) -> Params:
    """Parameters with every inertia, mass and the bearing friction non-zero."""
    params: Params = {
        "m_body": rng.uniform(2, 20),
        "l_com": rng.uniform(0.2, 1.5),
        "I_body_pitch": rng.uniform(0.1, 2),
        "I_body_roll": rng.uniform(0.1, 2),
        "I_body_yaw": rng.uniform(0.1, 2),
        "m_chassis": rng.uniform(0, 5),
        "I_chassis_yaw": rng.uniform(0, 1),
        "m_wheel": rng.uniform(0.1, 2),
        "I_wheel": rng.uniform(0.01, 0.6),
        "I_wheel_diam": rng.uniform(0.01, 0.3),
        "r_wheel": rng.uniform(0.1, 0.6),
        "track": rng.uniform(0.3, 1.2),
        "g": 9.81,
        "mu_kinetic": rng.uniform(0.2, 0.9),
        "b_bearing": rng.uniform(0, 0.5),
        "reaction_torque": bool(rng.integers(2)),
    }
    params.update(overrides)
    return params


def random_state(rng: np.random.Generator, slip: bool = False) -> State:
    return {
        "theta": rng.uniform(-np.pi, np.pi),
        "alpha": rng.uniform(-1.2, 1.2),
        "v": rng.uniform(-2, 2),
        "v_lat": rng.uniform(-1, 1) if slip else 0.0,
        "omega": rng.uniform(-2, 2),
        "alpha_dot": rng.uniform(-2, 2),
    }


def random_inputs(rng: np.random.Generator) -> State:
    return {name: rng.uniform(-5, 5) for name in rm.INPUT_KEYS}


def ode(params: Params, inputs: State, contact: str = "stick", slip_dir: float = 0.0) -> Callable:
    def rhs(_t: float, y: np.ndarray) -> list[float]:
        s = dict(zip(Y_KEYS, y))
        a = rm.accelerations(params, s, inputs, contact, slip_dir)
        return [
            a["x_dot"],
            a["y_dot"],
            s["omega"],
            s["alpha_dot"],
            a["v_dot"],
            a["v_lat_dot"],
            a["omega_dot"],
            a["alpha_ddot"],
        ]

    return rhs


def power_in(params: Params, state: State, inputs: State, acc: Mapping[str, float], contact: str) -> float:
    """Power of all non-conservative forces: motors, bearings, disturbances, slip friction."""
    b = params["track"] / 2
    rel = {"L": acc["phi_dot_L"], "R": acc["phi_dot_R"]}
    motor_rate = {s: rel[s] + (0.0 if params["reaction_torque"] else state["alpha_dot"]) for s in "LR"}
    power = sum(inputs[f"tau_{s}"] * motor_rate[s] - params["b_bearing"] * rel[s] ** 2 for s in "LR")
    power += inputs["F_dist_L"] * (state["v"] - b * state["omega"])
    power += inputs["F_dist_R"] * (state["v"] + b * state["omega"])
    power += inputs["tau_dist_pitch"] * state["alpha_dot"] + inputs["F_dist_lat"] * state["v_lat"]
    if contact == "slip":
        power += acc["F_lat"] * state["v_lat"]
    return power


def energy_rate(params: Params, state: State, acc: Mapping[str, float], eps: float = 1e-6) -> float:
    """dE/dt as a central difference of the energy along the exact state derivative."""
    rate = {
        "theta": state["omega"],
        "alpha": state["alpha_dot"],
        "v": acc["v_dot"],
        "v_lat": acc["v_lat_dot"],
        "omega": acc["omega_dot"],
        "alpha_dot": acc["alpha_ddot"],
    }
    ahead = {key: state[key] + eps * rate[key] for key in rate}
    behind = {key: state[key] - eps * rate[key] for key in rate}
    return (rm.energy(params, ahead) - rm.energy(params, behind)) / (2 * eps)


# --- physical self-checks ---------------------------------------------------


@pytest.mark.parametrize("which", ["default", "random"])
def test_energy_conserved_hanging_stick(which: str) -> None:
    rng = np.random.default_rng(1)
    params = rm.PARAMS_DEFAULT if which == "default" else random_params(rng, b_bearing=0.0)
    y0 = [0.0, 0.0, 0.3, np.pi - 0.8, 0.7, 0.0, 0.9, 0.6]
    sol = solve_ivp(ode(params, {}), (0, 4), y0, method="DOP853", rtol=1e-12, atol=1e-12)
    energies = [rm.energy(params, dict(zip(Y_KEYS, y))) for y in sol.y.T]
    assert sol.success
    assert np.ptp(sol.y[3]) > 0.5 and np.ptp(sol.y[2]) > 0.5  # it really swings and turns
    assert np.max(np.abs(np.array(energies) - energies[0])) < 1e-9 * max(1.0, abs(energies[0]))


def test_energy_conserved_upright_short_horizon() -> None:
    params = random_params(np.random.default_rng(2), b_bearing=0.0)
    y0 = [0.0, 0.0, 0.0, 0.1, 0.3, 0.0, -0.5, 0.2]
    sol = solve_ivp(ode(params, {}), (0, 0.8), y0, method="DOP853", rtol=1e-12, atol=1e-12)
    energies = [rm.energy(params, dict(zip(Y_KEYS, y))) for y in sol.y.T]
    assert sol.success and abs(sol.y[3, -1]) > 0.3
    assert np.max(np.abs(np.array(energies) - energies[0])) < 1e-9 * max(1.0, abs(energies[0]))


def test_energy_conserved_frictionless_slip() -> None:
    params = random_params(np.random.default_rng(3), b_bearing=0.0)
    y0 = [0.0, 0.0, 0.2, np.pi - 0.5, 0.4, 0.8, 0.7, -0.4]
    sol = solve_ivp(ode(params, {}, "slip", 0.0), (0, 3), y0, method="DOP853", rtol=1e-12, atol=1e-12)
    energies = [rm.energy(params, dict(zip(Y_KEYS, y))) for y in sol.y.T]
    assert sol.success and np.ptp(sol.y[5]) > 0.1
    assert np.max(np.abs(np.array(energies) - energies[0])) < 1e-9 * max(1.0, abs(energies[0]))


@pytest.mark.parametrize("contact", ["stick", "slip"])
@pytest.mark.parametrize("reaction", [True, False])
def test_power_balance(contact: str, reaction: bool) -> None:
    rng = np.random.default_rng(4)
    for _ in range(20):
        params = random_params(rng, reaction_torque=reaction)
        state = random_state(rng, slip=contact == "slip")
        inputs = random_inputs(rng)
        slip_dir = float(np.sign(state["v_lat"]))
        acc = rm.accelerations(params, state, inputs, contact, slip_dir)
        expected = power_in(params, state, inputs, acc, contact)
        assert energy_rate(params, state, acc) == pytest.approx(expected, abs=1e-6, rel=1e-7)


def test_power_balance_integrated() -> None:
    """E(T) - E(0) equals the integrated motor power minus bearing losses."""
    params = random_params(np.random.default_rng(5), reaction_torque=True, b_bearing=0.3)
    inputs = {"tau_L": 0.4, "tau_R": -0.3}
    full_inputs = {name: inputs.get(name, 0.0) for name in rm.INPUT_KEYS}
    base = ode(params, inputs)

    def rhs(t: float, y: np.ndarray) -> list[float]:
        s = dict(zip(Y_KEYS, y[:-1]))
        acc = rm.accelerations(params, s, inputs)
        return [*base(t, y[:-1]), power_in(params, s, full_inputs, acc, "stick")]

    y0 = [0.0, 0.0, 0.0, np.pi - 0.6, 0.5, 0.0, 0.4, 0.0, 0.0]
    sol = solve_ivp(rhs, (0, 3), y0, method="DOP853", rtol=1e-12, atol=1e-12)
    e0 = rm.energy(params, dict(zip(Y_KEYS, y0[:-1])))
    e1 = rm.energy(params, dict(zip(Y_KEYS, sol.y[:-1, -1])))
    assert abs(sol.y[-1, -1]) > 0.1
    assert e1 - e0 == pytest.approx(sol.y[-1, -1], abs=1e-9)


@pytest.mark.parametrize("contact", ["stick", "slip"])
def test_mirror_symmetry(contact: str) -> None:
    rng = np.random.default_rng(6)
    for _ in range(10):
        params = random_params(rng)
        state = random_state(rng, slip=contact == "slip")
        inputs = random_inputs(rng)
        slip_dir = float(np.sign(state["v_lat"]))
        mirrored_state = {**state, "theta": -state["theta"], "omega": -state["omega"], "v_lat": -state["v_lat"]}
        mirrored_inputs = {
            "tau_L": inputs["tau_R"],
            "tau_R": inputs["tau_L"],
            "F_dist_L": inputs["F_dist_R"],
            "F_dist_R": inputs["F_dist_L"],
            "tau_dist_pitch": inputs["tau_dist_pitch"],
            "F_dist_lat": -inputs["F_dist_lat"],
        }
        a = rm.accelerations(params, state, inputs, contact, slip_dir)
        b = rm.accelerations(params, mirrored_state, mirrored_inputs, contact, -slip_dir)
        expected = {
            **{key: a[key] for key in ("v_dot", "alpha_ddot", "x_dot", "F_normal")},
            **{key: -a[key] for key in ("v_lat_dot", "omega_dot", "y_dot", "F_lat")},
            "phi_dot_L": a["phi_dot_R"],
            "phi_dot_R": a["phi_dot_L"],
            "F_long_L": a["F_long_R"],
            "F_long_R": a["F_long_L"],
        }
        for key, value in expected.items():
            assert b[key] == pytest.approx(value, abs=1e-9), key
        assert abs(a["omega_dot"]) > 1e-3  # the check is not trivially about zeros


def test_slip_with_matched_friction_equals_stick() -> None:
    """Slip mode with the friction force set to the stick force reproduces stick."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        params = random_params(rng)
        state, inputs = random_state(rng), random_inputs(rng)
        stick = rm.accelerations(params, state, inputs)
        matched = {**params, "mu_kinetic": abs(stick["F_lat"]) / stick["F_normal"]}
        slip = rm.accelerations(matched, state, inputs, "slip", -float(np.sign(stick["F_lat"])))
        for key, value in stick.items():
            assert slip[key] == pytest.approx(value, abs=1e-9), key


@pytest.mark.parametrize("contact", ["stick", "slip"])
def test_newton_whole_vehicle(contact: str) -> None:
    """Sum of mass x specific force (from the IMU at the axle and at the CoM) = ground + disturbance forces."""
    rng = np.random.default_rng(8)
    for _ in range(20):
        params = random_params(rng)
        state, inputs = random_state(rng, slip=contact == "slip"), random_inputs(rng)
        acc = rm.accelerations(params, state, inputs, contact, float(np.sign(state["v_lat"])))
        c, s = np.cos(state["alpha"]), np.sin(state["alpha"])
        to_heading = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
        f_com = to_heading @ rm.imu(params, state, acc, params["l_com"])[1]
        f_axle = to_heading @ rm.imu(params, state, acc, 0.0)[1]
        total = params["m_body"] * f_com + (params["m_chassis"] + 2 * params["m_wheel"]) * f_axle
        forces = [
            acc["F_long_L"] + acc["F_long_R"] + inputs["F_dist_L"] + inputs["F_dist_R"],
            acc["F_lat"] + inputs["F_dist_lat"],
            acc["F_normal"],
        ]
        np.testing.assert_allclose(total, forces, atol=1e-9)


def test_imu_at_rest() -> None:
    rest = {"theta": 0.7, "alpha": 0.0, "v": 0.0, "omega": 0.0, "alpha_dot": 0.0}
    acc = rm.accelerations(rm.PARAMS_DEFAULT, rest, {})
    gyro, spec = rm.imu(rm.PARAMS_DEFAULT, rest, acc, 0.3)
    np.testing.assert_allclose(gyro, 0.0, atol=1e-15)
    np.testing.assert_allclose(spec, [0.0, 0.0, 9.81], atol=1e-12)
    hanging = {**rest, "alpha": np.pi}
    acc = rm.accelerations(rm.PARAMS_DEFAULT, hanging, {})
    np.testing.assert_allclose(rm.imu(rm.PARAMS_DEFAULT, hanging, acc, 0.3)[1], [0.0, 0.0, -9.81], atol=1e-12)


@pytest.mark.parametrize("reaction", [True, False])
def test_linearisation_matches_finite_differences(reaction: bool) -> None:
    params = random_params(np.random.default_rng(9), reaction_torque=reaction)
    a_mat, b_mat = rm.linearisation_full(params, theta0=0.4)
    rest = {"theta": 0.4, "alpha": 0.0, "v": 0.0, "v_lat": 0.0, "omega": 0.0, "alpha_dot": 0.0}

    def deriv(state: State, inputs: State) -> np.ndarray:
        a = rm.accelerations(params, state, inputs)
        return np.array(
            [a["x_dot"], a["y_dot"], state["omega"], state["alpha_dot"], a["v_dot"], a["omega_dot"], a["alpha_ddot"]]
        )

    eps = 1e-6
    for j, key in enumerate(rm.LIN_STATE_FULL):
        if key in ("x", "y"):
            np.testing.assert_array_equal(a_mat[:, j], 0.0)
            continue
        up, down = ({**rest, key: rest[key] + d} for d in (eps, -eps))
        np.testing.assert_allclose(a_mat[:, j], (deriv(up, {}) - deriv(down, {})) / (2 * eps), atol=1e-7)
    for j, key in enumerate(rm.INPUT_KEYS):
        fd = (deriv(rest, {key: eps}) - deriv(rest, {key: -eps})) / (2 * eps)
        np.testing.assert_allclose(b_mat[:, j], fd, atol=1e-7)
    a4, b4 = rm.linearisation(params)
    np.testing.assert_array_equal(a4, a_mat[3:, 3:])
    np.testing.assert_array_equal(b4, b_mat[3:, :2])


def test_linearisation_default_numbers() -> None:
    """Li & Zhang parameters, reaction torque on: the note's numbers, except the yaw gain.

    The note's ``omega' = 0.4545 (tau_R - tau_L)`` with ``Ith = 4.4`` uses
    ``b = track = 1``; with ``b = track/2`` (its own convention, and the
    paper's ``d^2/(4 r^2)``) ``Ith = 1.1`` and the gain is ``(b/r)/Ith = 0.909``.
    """
    a_mat, b_mat = rm.linearisation(rm.PARAMS_DEFAULT)
    assert a_mat[3, 0] == pytest.approx(24.19, abs=5e-3)  # alpha'' per alpha
    assert a_mat[1, 0] == pytest.approx(-16.80, abs=5e-3)  # v' per alpha
    assert b_mat[3, 0] == b_mat[3, 1] == pytest.approx(-0.589, abs=5e-4)
    assert b_mat[1, 0] == b_mat[1, 1] == pytest.approx(0.548, abs=5e-4)
    assert b_mat[2, 1] == -b_mat[2, 0] == pytest.approx(1 / 1.1, rel=1e-12)
    assert np.max(np.linalg.eigvals(a_mat).real) == pytest.approx(np.sqrt(24.1890411), rel=1e-6)


# --- the design note's equations, transcribed here as the note stated them (the plant as the FMU
# implements it is in docs/plant-model.md; this checks the note, including where it was wrong) ---


def _note_terms(p: Mapping[str, float | bool], s: Mapping[str, float]) -> dict[str, float]:
    m, l, r, b = p["m_body"], p["l_com"], p["r_wheel"], p["track"] / 2
    sa, ca = np.sin(s["alpha"]), np.cos(s["alpha"])
    di = p["I_body_roll"] + m * l**2 - p["I_body_yaw"]
    return {
        "m11": m + p["m_chassis"] + 2 * p["m_wheel"] + 2 * p["I_wheel"] / r**2,
        "mt": m + p["m_chassis"] + 2 * p["m_wheel"],
        "dI": di,
        "Ith": p["I_body_yaw"]
        + p["I_chassis_yaw"]
        + 2 * p["I_wheel_diam"]
        + 2 * (p["m_wheel"] + p["I_wheel"] / r**2) * b**2
        + di * sa**2,
        "J": p["I_body_pitch"] + m * l**2,
        "ml": m * l,
        "s": sa,
        "c": ca,
        "b": b,
        "r": r,
        "k": 1.0 if p["reaction_torque"] else 0.0,
    }


def note_stick(p: Params, s: State, u: State, bearing_fix: bool = False) -> dict[str, float]:
    """E1-E3, then F_lat and F_normal.  ``bearing_fix``: tau_i -> tau_i - b_bearing phi_rel_i, reaction always."""
    t = _note_terms(p, s)
    ml, sa, ca, b, r, k = t["ml"], t["s"], t["c"], t["b"], t["r"], t["k"]
    v, om, ad = s["v"], s["omega"], s["alpha_dot"]
    tl, tr = u["tau_L"], u["tau_R"]
    extra_pitch = 0.0
    if bearing_fix:
        rel_l, rel_r = (v - b * om) / r - ad, (v + b * om) / r - ad
        tl, tr = tl - p["b_bearing"] * rel_l, tr - p["b_bearing"] * rel_r
        extra_pitch = (1 - k) * p["b_bearing"] * (rel_l + rel_r)  # bearing reaction acts even when k = 0
    ts = tl + tr
    mat = np.array([[t["m11"], 0, ml * ca], [0, t["Ith"], 0], [ml * ca, 0, t["J"]]])
    rhs = np.array(
        [
            ts / r + u["F_dist_L"] + u["F_dist_R"] + ml * sa * (ad**2 + om**2),
            (b / r) * (tr - tl)
            + b * (u["F_dist_R"] - u["F_dist_L"])
            - ml * sa * v * om
            - 2 * t["dI"] * sa * ca * ad * om,
            -k * ts + u["tau_dist_pitch"] + t["dI"] * sa * ca * om**2 + ml * p["g"] * sa + extra_pitch,
        ]
    )
    vd, omd, add = np.linalg.solve(mat, rhs)
    return {
        "v_dot": vd,
        "omega_dot": omd,
        "alpha_ddot": add,
        "F_lat": t["mt"] * v * om + ml * (sa * omd + 2 * ca * ad * om) - u["F_dist_lat"],
        "F_normal": t["mt"] * p["g"] - ml * (sa * add + ca * ad**2),
    }


def note_slip(p: Params, s: State, u: State, slip_dir: float) -> dict[str, float]:
    """The note's 4x4 slip system, F_normal coupled into row 2."""
    t = _note_terms(p, s)
    ml, sa, ca, b, r, k, mt = t["ml"], t["s"], t["c"], t["b"], t["r"], t["k"], t["mt"]
    v, vl, om, ad = s["v"], s["v_lat"], s["omega"], s["alpha_dot"]
    ts, mu = u["tau_L"] + u["tau_R"], p["mu_kinetic"] * slip_dir
    mat = np.array(
        [
            [t["m11"], 0, 0, ml * ca],
            [0, mt, ml * sa, -mu * ml * sa],
            [0, ml * sa, t["Ith"], 0],
            [ml * ca, 0, 0, t["J"]],
        ]
    )
    rhs = np.array(
        [
            ts / r + u["F_dist_L"] + u["F_dist_R"] + mt * vl * om + ml * sa * (ad**2 + om**2),
            -mu * (mt * p["g"] - ml * ca * ad**2) + u["F_dist_lat"] - mt * v * om - 2 * ml * ca * ad * om,
            (b / r) * (u["tau_R"] - u["tau_L"])
            + b * (u["F_dist_R"] - u["F_dist_L"])
            - ml * sa * v * om
            - 2 * t["dI"] * sa * ca * ad * om,
            -k * ts + u["tau_dist_pitch"] + ml * p["g"] * sa + t["dI"] * sa * ca * om**2 + ml * ca * vl * om,
        ]
    )
    vd, vld, omd, add = np.linalg.solve(mat, rhs)
    f_normal = mt * p["g"] - ml * (sa * add + ca * ad**2)
    return {
        "v_dot": vd,
        "v_lat_dot": vld,
        "omega_dot": omd,
        "alpha_ddot": add,
        "F_lat": -mu * f_normal,
        "F_normal": f_normal,
    }


def note_imu(p: Params, s: State, a: Mapping[str, float], h: float) -> tuple[np.ndarray, np.ndarray]:
    sa, ca = np.sin(s["alpha"]), np.cos(s["alpha"])
    v, vl, om, ad = s["v"], s["v_lat"], s["omega"], s["alpha_dot"]
    ax = a["v_dot"] - vl * om + h * a["alpha_ddot"] * ca - h * ad**2 * sa - h * om**2 * sa
    ay = a["v_lat_dot"] + v * om + 2 * h * om * ad * ca + h * a["omega_dot"] * sa
    az = -h * a["alpha_ddot"] * sa - h * ad**2 * ca
    fx, fy, fz = ax, ay, az + p["g"]
    return (np.array([-om * sa, ad, om * ca]), np.array([ca * fx - sa * fz, fy, sa * fx + ca * fz]))


def note_energy(p: Params, s: State, cross_term: bool) -> float:
    """1/2 z^T M1 z + m g l cos a + 1/2 mt v_lat^2 (+ m l sin(a) v_lat omega if ``cross_term``)."""
    t = _note_terms(p, s)
    z = np.array([s["v"], s["omega"], s["alpha_dot"]])
    m1 = np.array([[t["m11"], 0, t["ml"] * t["c"]], [0, t["Ith"], 0], [t["ml"] * t["c"], 0, t["J"]]])
    e = 0.5 * z @ m1 @ z + t["ml"] * p["g"] * t["c"] + 0.5 * t["mt"] * s["v_lat"] ** 2
    return e + (t["ml"] * t["s"] * s["v_lat"] * s["omega"] if cross_term else 0.0)


def note_skew_residual(p: Params, s: State) -> float:
    """max |(M1' - 2 V1) + (M1' - 2 V1)^T| with the note's V1, and |V1 z - Coriolis of E1-E3|."""
    t = _note_terms(p, s)
    ml, sa, ca, di = t["ml"], t["s"], t["c"], t["dI"]
    om, ad = s["omega"], s["alpha_dot"]
    m1_dot = np.array([[0, 0, -ml * sa * ad], [0, 2 * di * sa * ca * ad, 0], [-ml * sa * ad, 0, 0]])
    v1 = np.array(
        [
            [0, -ml * sa * om, -ml * sa * ad],
            [ml * sa * om, di * sa * ca * ad, di * sa * ca * om],
            [0, -di * sa * ca * om, 0],
        ]
    )
    n = m1_dot - 2 * v1
    z = np.array([s["v"], om, ad])
    coriolis = np.array(
        [-ml * sa * (ad**2 + om**2), ml * sa * s["v"] * om + 2 * di * sa * ca * ad * om, -di * sa * ca * om**2]
    )
    return max(np.max(np.abs(n + n.T)), np.max(np.abs(v1 @ z - coriolis)))


@functools.cache
def _four_coordinate_model(spin_as: str) -> Callable:
    """Li & Zhang's 4-coordinate model q = [x, y, theta, alpha] with one lateral multiplier.

    The wheels' spin energy is written without spin coordinates, either
    ``Iw/r^2 (x'^2 + y'^2 + b^2 theta'^2)`` (``spin_as="isotropic"``: counted as
    translation) or ``Iw/r^2 ((x' cos th + y' sin th)^2 + b^2 theta'^2)``
    (``"heading"``).  Both give the note's reduced M1.  No bearing friction.  Returns
    ``f(params list, q, qd, u) -> lambda``.
    """
    names = list(rm.PARAMS_DEFAULT)
    par = sp.symbols(names, real=True)
    p = dict(zip(names, par))
    q = sp.Matrix(sp.symbols("x y th al", real=True))
    qd = sp.Matrix(sp.symbols("xd yd thd ald", real=True))
    u = sp.symbols(" ".join(rm.INPUT_KEYS), real=True)
    th, al = q[2], q[3]
    m, l, r, b = p["m_body"], p["l_com"], p["r_wheel"], p["track"] / 2
    c, s = sp.cos(th), sp.sin(th)
    com_vel = sp.Matrix(
        [
            qd[0] + l * (sp.cos(al) * c * qd[3] - sp.sin(al) * s * qd[2]),
            qd[1] + l * (sp.cos(al) * s * qd[3] + sp.sin(al) * c * qd[2]),
            -l * sp.sin(al) * qd[3],
        ]
    )
    w = [-qd[2] * sp.sin(al), qd[3], qd[2] * sp.cos(al)]
    fwd = qd[0] * c + qd[1] * s
    spin_speed2 = qd[0] ** 2 + qd[1] ** 2 if spin_as == "isotropic" else fwd**2
    kin = (
        m * com_vel.dot(com_vel) / 2
        + (p["I_body_roll"] * w[0] ** 2 + p["I_body_pitch"] * w[1] ** 2 + p["I_body_yaw"] * w[2] ** 2) / 2
        + (p["m_chassis"] + 2 * p["m_wheel"]) * (qd[0] ** 2 + qd[1] ** 2) / 2
        + (p["m_wheel"] * b**2 + p["I_wheel_diam"] + p["I_chassis_yaw"] / 2) * qd[2] ** 2
        + p["I_wheel"] / r**2 * (spin_speed2 + b**2 * qd[2] ** 2)
    )
    pot = m * p["g"] * l * sp.cos(al)
    mom = sp.Matrix([kin]).jacobian(qd).T
    mass = mom.jacobian(qd)
    bias = mom.jacobian(q) * qd - sp.Matrix([kin]).jacobian(q).T + sp.Matrix([pot]).jacobian(q).T
    k = p["reaction_torque"]
    cols = [
        sp.Matrix([c / r, s / r, -b / r, -k]),
        sp.Matrix([c / r, s / r, b / r, -k]),
        sp.Matrix([c, s, -b, 0]),
        sp.Matrix([c, s, b, 0]),
        sp.Matrix([0, 0, 0, 1]),
        sp.Matrix([-s, c, 0, 0]),
    ]
    forces = sum((col * ui for col, ui in zip(cols, u)), sp.zeros(4, 1))
    jrow = sp.Matrix([[-s, c, 0, 0]])
    jdot_qd = (jrow * qd).jacobian(q) * qd
    kkt = sp.zeros(5, 5)
    kkt[:4, :4], kkt[:4, 4], kkt[4, :4] = mass, -jrow.T, jrow
    f = sp.lambdify([par, q, qd, u], [kkt, forces - bias, jdot_qd], "numpy")

    def multiplier(pv: list[float], qv: list[float], qdv: list[float], uv: list[float]) -> float:
        kkt_v, rhs_v, jd = f(pv, qv, qdv, uv)
        rhs_full = np.concatenate([np.ravel(rhs_v).astype(float), -np.ravel(jd).astype(float)])
        return float(np.linalg.solve(np.asarray(kkt_v, dtype=float), rhs_full)[4])

    return multiplier


def li_zhang_multiplier(p: Params, s: State, u: State, spin_as: str) -> float:
    pv = [float({**rm.PARAMS_DEFAULT, **p}[name]) for name in rm.PARAMS_DEFAULT]
    th = s["theta"]
    qd = [s["v"] * np.cos(th), s["v"] * np.sin(th), s["omega"], s["alpha_dot"]]
    return _four_coordinate_model(spin_as)(pv, [0.0, 0.0, th, s["alpha"]], qd, [u[k] for k in rm.INPUT_KEYS])


def compare_with_design_note(n: int = 200, seed: int = 0) -> dict[str, float]:
    """Max abs difference (reference - note) over random parameters, states and inputs."""
    rng = np.random.default_rng(seed)
    diff: dict[str, float] = {}

    def record(name: str, value: float) -> None:
        diff[name] = max(diff.get(name, 0.0), float(np.max(np.abs(value))))

    for i in range(n):
        params = random_params(rng)
        no_bearing = {**params, "b_bearing": 0.0}
        state, slip_state, inputs = random_state(rng), random_state(rng, slip=True), random_inputs(rng)
        h = rng.uniform(-0.5, 1.5)

        ref = rm.accelerations(no_bearing, state, inputs)
        note = note_stick(no_bearing, state, inputs)
        for key in ("v_dot", "omega_dot", "alpha_ddot"):
            record(f"stick E1-E3 {key}", ref[key] - note[key])
        record("stick F_lat", ref["F_lat"] - note["F_lat"])
        record("stick F_normal", ref["F_normal"] - note["F_normal"])
        ref_b = rm.accelerations(params, state, inputs)
        note_b = note_stick(params, state, inputs, bearing_fix=True)
        record(
            "stick with bearing (tau_i - b_bearing phi_rel_i)",
            max(abs(ref_b[key] - note_b[key]) for key in ("v_dot", "omega_dot", "alpha_ddot")),
        )

        slip_dir = float(rng.choice([-1.0, 0.0, 1.0]))
        ref_s = rm.accelerations(no_bearing, slip_state, inputs, "slip", slip_dir)
        note_s = note_slip(no_bearing, slip_state, inputs, slip_dir)
        for key in ("v_dot", "v_lat_dot", "omega_dot", "alpha_ddot", "F_lat", "F_normal"):
            record(f"slip 4x4 {key}", ref_s[key] - note_s[key])

        for label, st, acc in (("stick", state, ref_b), ("slip", slip_state, ref_s)):
            gyro, spec = rm.imu(params, st, acc, h)
            gyro_n, spec_n = note_imu(params, st, acc, h)
            record(f"IMU gyro ({label})", gyro - gyro_n)
            record(f"IMU accelerometer ({label})", spec - spec_n)

        record("energy, stick", rm.energy(params, state) - note_energy(params, state, cross_term=False))
        record(
            "energy, slip, note as written (+1/2 mt v_lat^2)",
            rm.energy(params, slip_state) - note_energy(params, slip_state, cross_term=False),
        )
        record(
            "energy, slip, with + m l sin(a) v_lat omega",
            rm.energy(params, slip_state) - note_energy(params, slip_state, cross_term=True),
        )
        record("M1' - 2 V1 skew, V1 z = Coriolis", note_skew_residual(params, state))

        if i < 50:  # the 4-coordinate model is slower: 50 samples
            extra = 2 * params["I_wheel"] / params["r_wheel"] ** 2 * state["v"] * state["omega"]
            for spin_as in ("isotropic", "heading"):
                lam = li_zhang_multiplier(no_bearing, state, inputs, spin_as)
                record(f"4-coord multiplier ({spin_as} spin) - (F_lat + 2Iw/r^2 v omega)", lam - ref["F_lat"] - extra)
    return diff


@functools.cache
def _comparison() -> dict[str, float]:
    return compare_with_design_note()


AGREEING = [
    "stick E1-E3 v_dot",
    "stick E1-E3 omega_dot",
    "stick E1-E3 alpha_ddot",
    "stick F_lat",
    "stick F_normal",
    "stick with bearing (tau_i - b_bearing phi_rel_i)",
    "slip 4x4 v_dot",
    "slip 4x4 v_lat_dot",
    "slip 4x4 omega_dot",
    "slip 4x4 alpha_ddot",
    "slip 4x4 F_lat",
    "slip 4x4 F_normal",
    "IMU gyro (stick)",
    "IMU accelerometer (stick)",
    "IMU gyro (slip)",
    "IMU accelerometer (slip)",
    "energy, stick",
    "energy, slip, with + m l sin(a) v_lat omega",
    "M1' - 2 V1 skew, V1 z = Coriolis",
    "4-coord multiplier (isotropic spin) - (F_lat + 2Iw/r^2 v omega)",
    "4-coord multiplier (heading spin) - (F_lat + 2Iw/r^2 v omega)",
]


@pytest.mark.parametrize("name", AGREEING)
def test_design_note_agrees(name: str) -> None:
    assert _comparison()[name] < 1e-9


def test_design_note_slip_energy_misses_cross_term() -> None:
    """The note's slip energy '+ 1/2 mt v_lat^2' lacks the body's m l sin(a) v_lat omega."""
    assert _comparison()["energy, slip, note as written (+1/2 mt v_lat^2)"] > 1e-2


def test_li_zhang_scenario_lateral_force() -> None:
    """v = 0.1 m/s, omega = 0.05 rad/s, upright, no torque: F_lat = mt v omega = 0.052 N (note: about 0.05)."""
    state = {"theta": 0.0, "alpha": 0.0, "v": 0.1, "omega": 0.05, "alpha_dot": 0.0}
    acc = rm.accelerations(rm.PARAMS_DEFAULT, state, {})
    assert acc["F_lat"] == pytest.approx(10.4 * 0.1 * 0.05, rel=1e-12)


if __name__ == "__main__":
    width = max(map(len, _comparison()))
    for key, value in _comparison().items():
        print(f"{key:<{width}}  {value:.3e}")
    a_mat, b_mat = rm.linearisation(rm.PARAMS_DEFAULT)
    print("linearisation, defaults, state [alpha, v, omega, alpha_dot], inputs [tau_L, tau_R]:")
    print(np.array2string(a_mat, precision=6, suppress_small=True))
    print(np.array2string(b_mat, precision=6, suppress_small=True))
