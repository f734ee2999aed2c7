"""Li & Zhang 2010's robust adaptive motion/force law (controllers/li_zhang.py).

Unit tests check the law against values computed here by hand from the paper's
formulas; the force-loop tests show that its output tau_b never reaches the
wheels and that its constraint-force model matches the plant FMU; the closed
loops run the law on the real plant FMU with no bus in between.

Reading of the paper's section 6 scenario (the extraction is damaged):

- Initial conditions: "z(0) = [0, 0.2, pi/180], z'(0) = [0.1, 0, 0]" with z = [v, omega,
  alpha_dot] would start at v = 0, against "initial velocity is 0.1 m/s". Read as the
  position-level vector [s, theta, alpha] and its rate: s(0) = 0, theta(0) = 0.2 rad,
  alpha(0) = pi/180 rad (centre of mass ahead, the plant's sign; the sign flip of R1 is
  internal to the law), v(0) = 0.1 m/s, omega(0) = alpha_dot(0) = 0. With theta_d(0) = 0
  the heading starts 0.2 rad off.
- Disturbances: (56) has F1 = [z1 sin t, z2 cos t, z3 sin t] with z1 = z2 = z3 = 1.0 ("the
  external disturbances are set as 1.0 sin(t) and 1.0 cos(t)"), one per row of z = [v,
  omega, alpha_dot], on the left-hand side of (8), so the plant receives -F1: a forward
  force -sin t [N] split over the two hubs (F_dist_L + F_dist_R), a yaw torque -cos t [N m]
  as a differential hub force (b (F_dist_R - F_dist_L), b = track/2), and a pitch torque
  -sin t [N m] on tau_dist_pitch. F1 = R^T F has no lateral row: F_dist_lat = 0.
- Noise: "zero-mean Gaussian, variances corresponding to a 5 % noise to signal ratio" on
  the state information, read as the rig's IMU model does (rig/xsens.py, noise_ratio): std =
  0.05 |truth| per sample, on tilt, tilt rate, yaw rate and heading. Encoders (s, v) are exact.
- Torque limit: the drives clip at current_limit x torque_constant of the rig's default
  drives (40 A x 0.5 N m/A = 20 N m), per wheel, as the emulated ODrives do; the tests
  also check what the law demands before that clip.
- The paper's Fig. 7 "constraint force error" is the law's lambda_e: the model's natural
  constraint force over 1 + Kf (a model quantity; J B = 0, so no wheel torque sets it).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import pytest

from controllers.laws.li_zhang import (
    AT_200HZ,
    FrictionGovernor,
    LiZhang,
    WipModel,
    inverse_square,
    ln_cosh,
)
from controllers.reference import Reference
from rig.plant.fmu import Plant
from rig.scenario.tables import DrivesTable
from tests.fmu_me import ModelExchange

TORQUE_LIMIT = DrivesTable().current_limit * DrivesTable().torque_constant  # the rig's drives: 20 N m
PAPER_START = {"theta_0": 0.2, "alpha_0": math.pi / 180, "v_0": 0.1}
C0 = np.array([1.0, 1.0, 10.0, 20.0, 10.0, 10.0])
NOISY = (2, 3, 4, 5)  # alpha, alpha_dot, theta, omega in x
OUTPUTS = (
    "phi_L",
    "phi_R",
    "alpha",
    "v",
    "alpha_dot",
    "theta",
    "omega",
    "F_lat",
    "friction_use",
    "slipping",
    "fallen",
)


def paper_heading(t: float) -> Reference:
    return Reference(theta=0.05 * t, omega=0.05)


def paper_disturbance(t: float, track: float = 1.0) -> dict[str, float]:
    """-F1 of (56) on the FMU's disturbance inputs (see the module docstring)."""
    forward, yaw = -math.sin(t), -math.cos(t)
    return {
        "F_dist_L": 0.5 * forward - yaw / track,
        "F_dist_R": 0.5 * forward + yaw / track,
        "tau_dist_pitch": -math.sin(t),
    }


def run_loop(
    fmu: Path,
    plant_params: Mapping[str, float | bool],
    law: LiZhang,
    t_end: float,
    reference: Callable[[float], Reference] = paper_heading,
    disturbance: Callable[[float], dict[str, float]] | None = paper_disturbance,
    noise: float = 0.05,
    seed: int = 0,
    h_plant: float = 1e-3,
) -> dict[str, np.ndarray]:
    """The law at its period on the FMU's true outputs (plus noise), the FMU at h_plant, drives clipping."""
    rng = np.random.default_rng(seed)
    r = float(plant_params.get("r_wheel", 0.5))
    substeps = round(law.period / h_plant)
    rows: dict[str, list] = {}
    fallen = False
    with Plant(fmu) as plant:
        plant.setup(plant_params)
        for k in range(round(t_end / law.period)):
            t = k * law.period
            y = plant.get(OUTPUTS)
            if y["fallen"]:
                fallen = True
                break
            s = 0.5 * r * (y["phi_L"] + y["phi_R"]) + r * y["alpha"]  # as controllers/on_truth.py
            x = np.array([s, y["v"], y["alpha"], y["alpha_dot"], y["theta"], y["omega"]])
            x[list(NOISY)] += noise * np.abs(x[list(NOISY)]) * rng.standard_normal(len(NOISY))
            ref = reference(t)
            demand = law.control(x, ref)
            tau = np.clip(demand, -TORQUE_LIMIT, TORQUE_LIMIT)
            it = law.internals()
            record = {
                "t": t,
                "e_theta": math.remainder(y["theta"] - ref.theta, 2 * math.pi),
                "alpha": y["alpha"],
                "demand": demand,
                "c": [it[f"c{i}"] for i in range(1, 7)],
                "lambda_e": it["lambda_e"],
                "F_lat": y["F_lat"],
                "friction_use": y["friction_use"],
                "slipping": y["slipping"],
            }
            for key, value in record.items():
                rows.setdefault(key, []).append(value)
            for j in range(substeps):
                inputs = {"tau_L": tau[0], "tau_R": tau[1]}
                if disturbance is not None:
                    inputs |= disturbance(t + j * h_plant)
                plant.set(inputs)
                plant.step(h_plant)
    out = {k: np.array(v, dtype=float) for k, v in rows.items()}
    out["fallen"] = np.array(fallen)
    return out


def after(run: dict[str, np.ndarray], key: str, t0: float) -> np.ndarray:
    return run[key][run["t"] >= t0]


# -- the law against hand-computed values ------------------------------------------------------

STATE = {"v": 0.5, "alpha": 0.1, "alpha_dot": 0.2, "theta": 0.3, "omega": 0.4}
REF = Reference(theta=0.25, omega=0.05)


def x_of(state: Mapping[str, float]) -> np.ndarray:
    return np.array([0.0, state["v"], state["alpha"], state["alpha_dot"], state["theta"], state["omega"]])


def nominal_by_hand(st: Mapping[str, float], ref: Reference) -> dict[str, np.ndarray]:
    """(19) and (22) for the default robot and the paper's gains, written out in scalars.

    m = 10, l = 1, I2 = 1, Mw = 0.2, Iw = 0.5, r = 0.5, b = track/2 = 0.5, g = 9.81, and
    m12 = m21 = m23 = m32 = 0, so (17) has M = diag(j, a). Tilt row first, sign-flipped (R1).
    """
    m, l, g = 10.0, 1.0, 9.81
    v, a, ad, th, om = st["v"], st["alpha"], st["alpha_dot"], st["theta"], st["omega"]
    sa, ca = math.sin(a), math.cos(a)
    m11 = 10.0 + 2 * 0.2 + 2 * 0.5 / 0.25  # 14.4
    m31 = m * l * ca
    j = (1.0 + m * l**2) - m31**2 / m11
    a22 = 2 * (0.2 + 0.5 / 0.25) * 0.25 + m * l**2 * sa**2  # 1.1 + m l^2 sin^2
    # V1 entries used; v11 = v31 = v33 = 0
    v12, v13 = -m * l * sa * om, -m * l * sa * ad
    v21, v22, v23, v32 = m * l * sa * om, m * l**2 * sa * ca * ad, m * l**2 * sa * ca * om, -m * l**2 * sa * ca * om
    V_tt, V_ty = -m31 * v13 / m11, v32 - m31 * v12 / m11  # tilt row: alpha_dot, omega columns
    V_yt, V_yy = v23, v22
    k_, h_ = -m * g * l * sa, v21 * v
    M = np.diag([j, a22])
    V = np.array([[V_tt, -V_ty], [-V_yt, V_yy]])  # T V T, T = diag(-1, 1)
    D = np.array([-k_, h_])
    e = np.array([-a, th - ref.theta])
    zeta, zeta_d = np.array([-ad, om]), np.array([0.0, ref.omega])
    Lam, Kp = np.array([1.0, 5.0]), np.diag([10.0, 800.0])
    zeta_r = zeta_d - Lam * e
    zeta_r_dot = -Lam * (zeta - zeta_d)  # theta_d'' = 0
    s = zeta - zeta_r
    u1 = np.array([[1.0, 0.0], [-1.0, 1.0]]) @ (-Kp @ s + M @ zeta_r_dot + V @ zeta_r + D)  # B10^-1
    return {"s": s, "zeta_r": zeta_r, "zeta_r_dot": zeta_r_dot, "u1": u1}


def wheels(U: np.ndarray) -> tuple[float, float]:
    """tau1 = (tau_L + tau_R)/r, tau2 = (b/r)(tau_R - tau_L) solved for r = 0.5, b = 0.5."""
    return 0.25 * U[0] - 0.5 * U[1], 0.25 * U[0] + 0.5 * U[1]


def test_nominal_torque_22_matches_a_hand_computation():
    law = LiZhang({"reaction_torque": False}, 0.005, c0=(0.0,) * 6, sigma=lambda t: 0.0)  # u2 = 0
    tau = law.control(x_of(STATE), REF)
    hand = nominal_by_hand(STATE, REF)
    it = law.internals()
    np.testing.assert_allclose([it["s_tilt"], it["s_yaw"]], hand["s"], rtol=1e-12)
    np.testing.assert_allclose([it["u1_tilt"], it["u1_yaw"]], hand["u1"], rtol=1e-12)
    np.testing.assert_allclose(tau, wheels(hand["u1"]), rtol=1e-12)
    assert it["u2_tilt"] == it["u2_yaw"] == 0.0


def test_robust_terms_24_29_match_a_hand_computation():
    law = LiZhang({"reaction_torque": False}, 0.005)
    tau = law.control(x_of(STATE), REF)
    hand = nominal_by_hand(STATE, REF)
    s, q_dot = hand["s"], math.sqrt(STATE["v"] ** 2 + STATE["omega"] ** 2 + STATE["alpha_dot"] ** 2)
    n_r = np.linalg.norm(hand["zeta_r"])
    phi = [np.linalg.norm(hand["zeta_r_dot"]), n_r, q_dot * n_r, 1.0, q_dot, np.linalg.norm(hand["u1"])]
    # ln cosh(x) = ln(e^x + e^-x) - ln 2 (rho6 = 10 |u1| is far beyond cosh's range); sigma(0) = 1
    magnitude = sum(np.logaddexp(c * p, -c * p) - math.log(2.0) + 1.0 for c, p in zip(C0, phi))
    u2 = -magnitude / 0.9 * s / np.linalg.norm(s)
    it = law.internals()
    np.testing.assert_allclose([it["u2_tilt"], it["u2_yaw"]], u2, rtol=1e-12)
    np.testing.assert_allclose(tau, wheels(hand["u1"] + u2), rtol=1e-12)


def test_adaptation_30_35_grows_with_the_error_and_leaks_on_the_reference():
    h = 0.005
    law = LiZhang({}, h)
    law.control(x_of(STATE), REF)
    hand = nominal_by_hand(STATE, REF)
    n_s = float(np.linalg.norm(hand["s"]))
    c4 = law.internals()["c4"]
    assert c4 == pytest.approx(20.0 + h * (-1.0 * 20.0 + 0.5 * n_s * 1.0), rel=1e-12)  # delta(0) = 1

    # exactly on the reference (s = 0): only the leakage acts, c_i(h) = (1 - h delta(0)) c_i(0)
    on_ref = LiZhang({}, h)
    on_ref.control(np.array([0.0, 0.3, 0.0, 0.0, 0.0, 0.05]), Reference(theta=0.0, omega=0.05))
    it = on_ref.internals()
    assert it["s_tilt"] == it["s_yaw"] == 0.0
    np.testing.assert_allclose([it[f"c{i}"] for i in range(1, 7)], (1 - h) * C0, rtol=1e-12)

    # a large error makes c4 grow: c4' = -delta(0) c4 + gamma |s| = -20 + 0.5 x 100 > 0
    big = LiZhang({}, h)
    big.control(np.array([0.0, 0.0, 0.0, 0.0, 0.0, 100.0]), Reference(theta=0.0, omega=0.0))
    assert big.internals()["s_yaw"] == 100.0
    assert big.internals()["c4"] == pytest.approx(20.0 + h * 30.0, rel=1e-12)


@pytest.mark.parametrize("settings", [{}, AT_200HZ], ids=["paper", "at_200hz"])
def test_signs_lean_forward_drives_forward_and_heading_left_turns_right(settings):
    """R1: a forward lean (alpha > 0) must drive the wheels forward, under the centre of mass."""
    law = LiZhang({}, 0.005, **settings)
    tau_L, tau_R = law.control(np.array([0.0, 0.0, 0.05, 0.0, 0.0, 0.0]))
    assert tau_L + tau_R > 0.0
    law = LiZhang({}, 0.005, **settings)
    tau_L, tau_R = law.control(np.array([0.0, 0.0, 0.0, 0.0, 0.1, 0.0]))  # heading 0.1 rad left of the reference
    assert tau_R - tau_L < 0.0


def test_ln_cosh_is_exact_and_does_not_overflow():
    for x in (0.0, 1e-3, 0.7, -3.0, 20.0):
        assert ln_cosh(x) == pytest.approx(math.log(math.cosh(x)), rel=1e-12, abs=1e-15)
    assert ln_cosh(1e5) == pytest.approx(1e5 - math.log(2.0), rel=1e-15)
    assert inverse_square(0.0) == 1.0 and inverse_square(3.0) == 1.0 / 16


# -- the force loop (54) -----------------------------------------------------------------------


def test_force_loop_output_is_projected_out_of_the_wheel_torques():
    """tau_b enters u = tau_a - J^T tau_b (10); the wheels get what R^T u asks, and R^T J^T = 0.

    J B = 0 as well: no pair of wheel torques makes a lateral force, so (54) cannot act.
    """
    laws = [LiZhang({}, 0.005, **AT_200HZ, Kf=kf, lambda_d=ld) for kf, ld in ((10.0, 10.0), (0.0, 10.0), (10.0, -50.0))]
    rng = np.random.default_rng(3)
    tau_b = []
    for k in range(200):  # a turning, rocking trajectory, with theta_d'' != 0 so (54)'s c1 term acts
        t = 0.005 * k
        x = np.array([0.0, 0.8 + 0.1 * math.sin(t), 0.05 * math.sin(3 * t), 0.15 * math.cos(3 * t), 0.4 * t, 0.4])
        x[2:] += 0.01 * rng.standard_normal(4)
        ref = Reference(theta=0.3 * t + 0.1 * t**2, omega=0.3 + 0.2 * t)
        torques = [law.control(x, ref) for law in laws]
        np.testing.assert_allclose(torques[1], torques[0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(torques[2], torques[0], rtol=1e-12, atol=1e-12)
        tau_b.append([law.internals()["tau_b"] for law in laws])
    tau_b = np.array(tau_b)
    assert np.max(np.abs(tau_b[:, 0] - tau_b[:, 1])) > 10.0  # Kf e_lambda
    np.testing.assert_allclose(tau_b[:, 0] - tau_b[:, 2], 60.0, rtol=1e-9)  # the set-points' difference
    model = WipModel({})
    for theta in np.linspace(-3.0, 3.0, 13):
        fc = model.four_coordinate(theta, 0.7, 0.2, -0.3, 0.5)
        np.testing.assert_allclose(fc["R"].T @ fc["J"], 0.0, atol=1e-16)  # zero up to rounding
        np.testing.assert_allclose(fc["J"] @ fc["B"], 0.0, atol=1e-16)


@pytest.mark.parametrize("reaction", [False, True])
def test_constraint_force_model_matches_the_plant(plant_fmu2, reaction):
    """lambda_0 = Z[(M R' + V R) z + G - tau_a] is the plant's lateral ground force plus the
    spin-momentum term of the four-coordinate model (docs/plant-model.md), with the sign of J."""
    params = {"reaction_torque": reaction}
    me = ModelExchange(plant_fmu2, params)
    try:
        for st in (STATE, {"v": -1.1, "alpha": -0.3, "alpha_dot": 0.5, "theta": -2.0, "omega": -0.6}):
            law = LiZhang(params, 0.005)
            tau_L, tau_R = law.control(x_of(st), Reference(theta=st["theta"] + 0.05, omega=0.1))
            me.set_state({k: st[k] for k in ("v", "alpha", "alpha_dot", "theta", "omega")})
            me.set({"tau_L": tau_L, "tau_R": tau_R})
            (F_lat,) = me.get("F_lat")
            it = law.internals()
            assert it["F_lat_model"] == pytest.approx(F_lat, rel=1e-9, abs=1e-9)
            assert it["lambda_0"] == pytest.approx(-(F_lat + 2 * 0.5 / 0.25 * st["v"] * st["omega"]), rel=1e-9)
            # (55) with theta_d'' = 0: e_lambda = lambda_0 / (1 + Kf), tau_b = lambda_d - Kf e_lambda
            assert it["lambda_e"] == pytest.approx(it["lambda_0"] / 11.0, rel=1e-12)
            assert it["tau_b"] == pytest.approx(10.0 - 10.0 * it["lambda_e"], rel=1e-12)
    finally:
        me.close()


# -- closed loops on the plant FMU -----------------------------------------------------------


def test_paper_design_reproduces_the_paper_in_near_continuous_time(plant_fmu2):
    """The published gains at 10 kHz, noise-free, with the paper's disturbances: the tracking the
    paper reports (heading error 0.2 rad gone within a second, tilt held, torques settling)."""
    params = {"reaction_torque": False, **PAPER_START}
    run = run_loop(plant_fmu2, params, LiZhang(params, 1e-4), 2.0, noise=0.0, h_plant=1e-4)
    assert not run["fallen"]
    assert np.max(np.abs(after(run, "e_theta", 1.0))) < 0.02
    assert np.max(np.abs(run["alpha"])) < 0.05
    assert np.max(np.abs(after(run, "demand", 1.0))) < TORQUE_LIMIT


def test_paper_design_saturates_the_drives_at_200_hz(plant_fmu2):
    """Kp2 h / m22 = 800 x 0.005 / 1.1 = 3.6 > 2, and u26 multiplies u1 by about 1 + c6/b_:
    unclipped the demand diverges within milliseconds; behind the drives the loop turns
    into bang-bang at the torque limit, with c6 drifting up."""
    params = {"reaction_torque": False, **PAPER_START}
    run = run_loop(plant_fmu2, params, LiZhang(params, 0.005), 3.0)
    demand = np.max(np.abs(after(run, "demand", 1.0)), axis=1)
    assert np.mean(demand > TORQUE_LIMIT) > 0.95 and np.median(demand) > 10 * TORQUE_LIMIT
    assert run["c"][-1, 5] > C0[5]


MISMATCH = {
    "m+20%,I+20%": {"m_body": 12.0, "I_body_pitch": 1.2},
    "m-20%,I-20%": {"m_body": 8.0, "I_body_pitch": 0.8},
    "m+20%,I-20%": {"m_body": 12.0, "I_body_pitch": 0.8},
    "m-20%,I+20%": {"m_body": 8.0, "I_body_pitch": 1.2},
}
CASES = [("paper plant", False, {}), ("physical", True, {})] + [
    (f"physical, model {k}", True, v) for k, v in MISMATCH.items()
]


@pytest.mark.parametrize("reaction, model_error", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_retuned_law_at_200_hz_tracks_the_paper_scenario(plant_fmu2, reaction, model_error):
    plant = {"reaction_torque": reaction, **PAPER_START}
    law = LiZhang({**plant, **model_error}, 0.005, **AT_200HZ)
    run = run_loop(plant_fmu2, plant, law, 20.0)
    assert not run["fallen"]
    assert np.max(np.abs(after(run, "e_theta", 5.0))) < 0.02
    assert np.max(np.abs(after(run, "alpha", 2.0))) < 0.05
    c = run["c"]
    assert np.all(np.isfinite(c)) and np.all(c > 0.0) and np.all(c <= C0 + 1e-9), "adaptive parameters left [0, c(0)]"
    late = after(run, "c", 15.0)
    assert np.all(late[-1] - late[0] < 0.1 * C0), "adaptive parameters drifting"
    # what the law asks of the drives once the initial 0.2 rad heading error is taken up; the
    # 5 % heading noise grows with the heading (0.06 rad at 1.2 rad), and its rare peaks may
    # touch the limit, which the drives clip
    demand = np.max(np.abs(after(run, "demand", 0.5)), axis=1)
    assert np.mean(demand > TORQUE_LIMIT) < 1e-3 and np.percentile(demand, 99) < 0.5 * TORQUE_LIMIT
    assert np.max(np.abs(after(run, "lambda_e", 2.0))) < 0.1  # the paper's Fig. 7 quantity [N]


def test_friction_governor_keeps_a_fast_turn_inside_the_friction_cone(plant_fmu2):
    """This project's extension: at 1.5 m/s on mu = 0.1, a 1 rad/s turn needs about 16 N of
    lateral force against 10 N available; with the governor the turn rate is held to what
    0.8 of the cone allows, and the heading catches up once the reference stops turning.
    Noise-free: the governor predicts from the commanded rate; with 5 % noise at this speed the
    yaw-rate jitter (the robust terms' gain grows with |q'|) used up to 0.99 of the cone in trials."""
    plant = {"reaction_torque": True, "mu_static": 0.1, "mu_kinetic": 0.08, "v_0": 1.5}

    def turn(t: float) -> Reference:
        return Reference(theta=min(t, 2.0), omega=1.0 if t < 2.0 else 0.0)

    free = run_loop(plant_fmu2, plant, LiZhang(plant, 0.005, **AT_200HZ), 8.0, turn, None, noise=0.0)
    assert np.any(free["slipping"]), "without the governor this turn must slide"
    law = LiZhang(plant, 0.005, **AT_200HZ, friction_governor=FrictionGovernor(mu=0.1, margin=0.8))
    governed = run_loop(plant_fmu2, plant, law, 8.0, turn, None, noise=0.0)
    assert not np.any(governed["slipping"]) and not governed["fallen"]
    assert np.max(governed["friction_use"]) < 0.85
    assert abs(governed["e_theta"][-1]) < 0.02
    off = LiZhang({})  # off by default
    off.control(np.zeros(6))
    assert off.internals()["omega_max"] == math.inf
