"""Dao et al. 2019 (controllers/dao.py): the law against hand-computed values, the syntheses against
the inequality (18), and closed loops on the real plant FMU from the paper's initial state.

The robot is Dao's Table III as read in controllers/dao_2019_readings.md. The plant is stepped at
1 ms, the law runs at 200 Hz on the plant's true outputs (no bus), s from the relative wheel angles
as controllers/on_truth.py computes it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.laws.dao import (
    Dao,
    LeanPlan,
    Model,
    PitchEstimator,
    bang_bang,
    hermite,
    hinf_riccati,
    rest_state,
    riccati_residual,
)
from controllers.laws.linear_model import linearise
from controllers.reference import Reference
from rig.plant.fmu import Plant

# Table III (readings): J_theta = 1.5 is the whole yaw inertia, so the chassis gets what the wheels leave
DAO = {
    "m_body": 1.5,
    "l_com": 1.2,
    "I_body_pitch": 0.0,
    "I_body_roll": 0.0,
    "I_body_yaw": 0.0,
    "m_chassis": 5.0,
    "I_chassis_yaw": 1.5 - 2 * (1.0 + 1.5 / 0.25**2) * 0.075**2,
    "m_wheel": 1.0,
    "I_wheel": 1.5,
    "I_wheel_diam": 0.0,
    "r_wheel": 0.25,
    "track": 0.15,
    "g": 9.8,
}
# Table IV: heading 0.5 rad, x 1.5 m from its reference, tilt 0.8 rad, tilt rate 0.2 rad/s
INITIAL = {"theta_0": 0.5, "alpha_0": 0.8, "alpha_dot_0": 0.2}
REF = Reference(s=-1.5)  # s starts at 0: the reference is 1.5 m behind the start
# Tilt poles both at -8 rad/s and a heavier weight on x_e': no fall under the mismatches below
ROBUST = {"k1": 8.0**2 * 1.2, "k2": 2 * 8.0 * 1.2, "c_diag": (0.1, 0.1, 1.2, 1.0)}
PERIOD, STEP = 0.005, 0.001
FEEDBACK = ("phi_L", "phi_R", "alpha", "v", "alpha_dot", "theta", "omega")


def closed_loop(law: Dao, plant_params: dict, t_end: float) -> dict[str, np.ndarray]:
    """Run the law on the FMU; per control step: t, the state, both torques, phase, u."""
    rows = []
    with Plant() as plant:
        plant.setup(plant_params)
        idx = [plant.real_outputs.index(n) for n in FEEDBACK]
        fallen = plant.bool_outputs.index("fallen")
        r = plant_params["r_wheel"]
        tau = (0.0, 0.0)
        for i in range(round(t_end / STEP)):
            if i % round(PERIOD / STEP) == 0:
                out = plant.real_values()
                phi_L, phi_R, alpha, v, alpha_dot, theta, omega = (out[j] for j in idx)
                x = np.array([0.5 * r * (phi_L + phi_R) + r * alpha, v, alpha, alpha_dot, theta, omega])
                tau = law.control(x, REF)
                rows.append([i * STEP, *x, *tau, law.internals()["phase"], law.internals()["u"]])
            plant.set_inputs([tau[0], tau[1], 0.0, 0.0, 0.0, 0.0])
            plant.step(STEP)
            if plant.bool_values()[fallen]:
                break
        has_fallen = bool(plant.bool_values()[fallen])
    a = np.array(rows)
    return {
        "t": a[:, 0],
        "s": a[:, 1],
        "alpha": a[:, 3],
        "theta": a[:, 5],
        "tau": a[:, 7:9],
        "phase": a[:, 9],
        "u": a[:, 10],
        "fallen": has_fallen,
    }


def settles(run: dict, t_tilt: float, t_heading: float = 5.0, t_pos: float = 10.0) -> None:
    t = run["t"]
    assert not run["fallen"], "the robot fell"
    assert np.max(np.abs(run["theta"][t >= t_heading])) < 0.02, "heading not within 0.02 rad"
    assert np.max(np.abs(run["alpha"][t >= t_tilt])) < 0.02, f"tilt not within 0.02 rad after {t_tilt} s"
    assert np.max(np.abs(run["s"][t >= t_pos] - REF.s)) < 0.05, f"position not within 0.05 m after {t_pos} s"


# -- the law, by hand ---------------------------------------------------------------------------


def test_model_quantities_by_hand():
    m = Model.from_params({**DAO, "reaction_torque": False})
    assert m.m11 == pytest.approx(1.5 + 5 + 2 * 1 + 2 * 1.5 / 0.0625)  # 56.5
    assert m.J_a == pytest.approx(1.5 * 1.44) and m.l_e == pytest.approx(1.2)
    assert pytest.approx(1.5) == m.J0
    assert m.yaw_inertia(0.8) == pytest.approx(1.5 + 2.16 * math.sin(0.8) ** 2)


def test_heading_gain_is_the_closed_form_riccati_solution():
    """Double integrator, B1 = B2 = b e2: K = [sqrt(q1), sqrt(q2 + 2 p12)] / sqrt(1 - 1/gamma^2),
    p12 = sqrt(q1) / (b sqrt(1 - 1/gamma^2)), q = h^2 + margin * max(h^2) = (10010, 11)."""
    law = Dao({**DAO, "reaction_torque": False})
    # 1 - 1/1.5^2 = 0.555556, sqrt = 0.745356; sqrt(10010) = 100.049988 -> 134.2311
    # p12 = 134.2311 / 0.05 = 2684.622; sqrt(11 + 5369.244) = 73.35018 -> 98.4097
    assert law.K_heading == pytest.approx([134.2311, 98.4097], rel=1e-5)
    assert law.P1[0, 1] == pytest.approx(2684.622, rel=1e-5)


def test_lyapunov_tilt_law_and_first_torques_by_hand():
    """(35) at Table IV's tilt (k = 0, omega = 0): u = (k1 a + k2 a' + g sin a) / cos a, and (29)."""
    law = Dao({**DAO, "reaction_torque": False})
    a, ad = 0.8, 0.2
    # 9.8 sin 0.8 = 7.030090, 48.41*0.8 = 38.728, 39.27*0.2 = 7.854: 53.612090 / cos 0.8 (0.6967067) = 76.9507
    assert law.lyapunov_tilt(a, ad, 0.0) == pytest.approx(76.9507, rel=1e-5)
    # (29), k = 0, J_a = m l^2: ts = R [(m11 - m cos^2 a) u + (m l c / J_a) m g l s - m l s a'^2]
    # (56.5 - 1.5*0.485400) * 76.9507 = 4291.69; 17.64*0.717356*0.580589 = 7.34687;
    # -1.8*0.717356*0.04 = -0.0516496; sum 4298.98, times R = 0.25: 1074.75 N m
    tau_L, tau_R = law.control(np.array([0.0, 0.0, a, ad, 0.5, 0.0]), Reference())
    assert tau_L + tau_R == pytest.approx(1074.75, rel=1e-4)
    # heading (15): (tau_R - tau_L)/R = -134.2311 * 0.5 * J(0.8)/J0, J(0.8) = 1.5 + 2.16*0.514600 = 2.611536
    assert tau_R - tau_L == pytest.approx(0.25 * -134.2311 * 0.5 * 2.611536 / 1.5, rel=1e-5)
    assert law.internals()["phase"] == 1.0


def test_the_switch_hands_the_virtual_input_over_without_a_jump():
    """At the switch u3 starts from (35)'s value; the naive variant jumps straight to u_bar."""
    x = np.array([0.3, 1.0, 0.25, -0.5, 0.0, 0.0])
    for backstepping in (True, False):
        law = Dao({**DAO, "reaction_torque": False}, backstepping=backstepping)
        law.control(x, Reference())
        i = law.internals()
        assert i["phase"] == 2.0
        assert i["u"] == pytest.approx(i["u_lyap"] if backstepping else i["u_bar"])
    assert abs(i["u_bar"] - i["u_lyap"]) > 1.0, "the test state must be one where the two laws differ"


def test_lean_per_acceleration_by_hand():
    """Why the physical robot settles its tilt slower: (m l + k R m11) / (m g l) rad per m/s^2.
    k = 0: 1/g = 0.102; k = 1: (1.8 + 0.25 * 56.5) / 17.64 = 0.9028, and a 20 % lighter pendulum
    needs (1.44 + 0.25 * 56.2) / 14.112 = 1.0977 (+22 %), where the paper's model needs the same 1/g."""
    lean = {
        (k, m): Model.from_params({**DAO, "reaction_torque": k, "m_body": m}).lean_per_acceleration()
        for k in (False, True)
        for m in (1.2, 1.5)
    }
    assert lean[False, 1.5] == pytest.approx(1 / 9.8) and lean[False, 1.2] == pytest.approx(1 / 9.8)
    assert lean[True, 1.5] == pytest.approx(0.902778, rel=1e-5) and lean[True, 1.2] == pytest.approx(1.097647, rel=1e-5)


def mismatched_loop_poles(law: Dao, plant_params: dict) -> np.ndarray:
    """Eigenvalues of the phase-2 loop linearised about upright on a plant the law's model does not
    match: the plant's own (A, B) (linear_model), the law's (29) with its model, u3 and (37)."""
    A, B = linearise(plant_params)
    order = [2, 3, 0, 1]  # xi = [alpha, alpha', s, v]
    A_xi, b_ts = A[np.ix_(order, order)], B[order].sum(axis=1, keepdims=True) / 2  # tau_L = tau_R = ts/2
    mu, _, rho, _ = law.model.feedback_linearisation(0.0, 0.0, 0.0)
    mdl = law.model
    dnu = mdl.m * mdl.l / mdl.J_a * mdl.m * mdl.g * mdl.l  # d nu / d alpha at upright
    loop = law.closed_loop_matrix()
    loop[:4, :4] = A_xi + b_ts @ np.array([[dnu / rho, 0.0, 0.0, 0.0]])
    loop[:4, 4:] = b_ts * mu / rho
    return np.linalg.eigvals(loop)


@pytest.mark.parametrize("reaction", [False, True], ids=["idealised", "physical"])
def test_a_lighter_pendulum_slows_the_physical_loop(reaction):
    """The mismatched loop's slowest pole: on the physical plant a pendulum 20 % lighter than the
    model (point mass both) slows it from -1.51 to -0.66 rad/s (the lean per m/s^2 is 22 % off);
    on the paper's model the lean is 1/g whatever the mass and the pole stays at -1.49."""
    params = {**DAO, "reaction_torque": reaction}
    law = Dao(params, PERIOD, k1=76.8, k2=19.2, c_diag=(0.1, 0.1, 3.0, 2.0))
    matched = mismatched_loop_poles(law, params)
    assert np.allclose(np.sort_complex(matched), np.sort_complex(np.linalg.eigvals(law.closed_loop_matrix())))
    slowest = -np.max(mismatched_loop_poles(law, {**params, "m_body": 1.2}).real)
    assert slowest == pytest.approx(0.66 if reaction else 1.49, abs=0.01)
    assert -np.max(matched.real) == pytest.approx(1.51 if reaction else 1.52, abs=0.01)


# -- the syntheses --------------------------------------------------------------------------------


@pytest.mark.parametrize("reaction", [False, True])
@pytest.mark.parametrize("robot", ["dao", "li-zhang"])
def test_riccati_solutions_satisfy_the_inequality_and_stabilise(robot, reaction):
    params = {**(DAO if robot == "dao" else {}), "reaction_torque": reaction}
    law = Dao(params)
    for A, B1, B2, H, gamma, P in (
        (law.A, law.B1, law.B2, law.H, law.gamma, law.P1),
        (law.F, law.G, law.K, law.C, law.gamma_x, law.P2),
    ):
        assert np.allclose(P, P.T) and np.min(np.linalg.eigvalsh(P)) > 0
        residual = riccati_residual(A, B1, B2, H, gamma, P)
        assert np.max(np.linalg.eigvalsh(residual)) <= 0.0, "(18) must hold"
        assert np.max(np.linalg.eigvals(A - B1 @ B1.T @ P).real) < 0
    assert np.max(np.linalg.eigvals(law.closed_loop_matrix()).real) < 0, "the phase-2 loop with (37)"


def test_gamma_at_or_below_one_is_refused_for_the_heading():
    """d enters (16) exactly as u1 does, so no feedback gets its L2 gain to 1 or below."""
    law = Dao({**DAO, "reaction_torque": False})
    with pytest.raises(ValueError):  # noqa: PT011 - any refusal of the bad value
        hinf_riccati(law.A, law.B1, law.B2, law.H, 1.0)


def test_table_v_gains_are_feasible_points_of_the_same_inequalities():
    """Table V's u1 and u3 are not our Riccati (least) solutions, but each is -B^T P for a P that
    satisfies (18): the paper's LMI solver returned an interior point of the same feasible set."""
    law = Dao({**DAO, "reaction_torque": False})
    b, c = law.B1[1, 0], law.B1[1, 0] ** 2 * (1 - 1 / 1.5**2)
    p12, p22 = 884.43 / b, 477.63 / b
    P1 = np.array([[c * p12 * p22, p12], [p12, p22]])  # off-diagonal of the residual zeroed
    assert np.min(np.linalg.eigvalsh(P1)) > 0
    assert np.max(np.linalg.eigvalsh(riccati_residual(law.A, law.B1, law.B2, law.H, 1.5, P1))) < 0
    # u3 = -[98.49 31.99 3.44 10.65] [a, a', x_e, x_e'] in the paper's signs is u_bar = -K_xi xi with
    # K_xi = -[...] in ours; P2 below (an SDP solver's point, rounded) certifies it
    P2 = np.array(
        [
            [1732.237, 384.991, 109.697, 222.336],
            [384.991, 188.718, 41.271, 125.275],
            [109.697, 41.271, 36.373, 30.953],
            [222.336, 125.275, 30.953, 93.746],
        ]
    )
    assert (law.G.T @ P2).ravel() == pytest.approx([-98.49, -31.99, -3.44, -10.65], abs=2e-3)
    assert np.min(np.linalg.eigvalsh(P2)) > 0
    assert np.max(np.linalg.eigvalsh(riccati_residual(law.F, law.G, law.K, law.C, 100.0, P2))) < 0
    assert law.K_heading[0] < 884.43 / 6 and np.all(np.abs(law.K_xi) < [98.49, 31.99, 3.44, 10.65])


# -- closed loop on the plant FMU -----------------------------------------------------------------


@pytest.mark.parametrize("reaction", [False, True], ids=["idealised", "physical"])
def test_table_v_tuning_recovers_from_the_papers_initial_state(plant_fmu2, reaction):
    """Heading in 5 s and position in 10 s as asked; the tilt takes until 10 s, not 5 (see the report:
    the 0.8 rad recovery throws the robot 2-4 m forward at 0.5-6 m/s, and taking that back costs lean)."""
    params = {**DAO, **INITIAL, "reaction_torque": reaction}
    run = closed_loop(Dao(params, PERIOD), params, 12.0)
    settles(run, t_tilt=10.0)
    assert np.max(np.abs(run["alpha"][run["t"] >= 5.0])) > 0.02, "if this now settles by 5 s, tighten the test"


def _mismatch(f_m: float, f_J: float) -> tuple[dict, dict]:
    """(plant, model) with plant mass f_m and pitch inertia about the axle f_J times the model's;
    a point-mass model cannot be 20 % too heavy in inertia, so then the model gets an I_body_pitch."""
    m0, l2 = DAO["m_body"], DAO["l_com"] ** 2
    I_model = max(0.0, f_m * m0 * l2 / f_J - m0 * l2)
    I_plant = f_J * (I_model + m0 * l2) - f_m * m0 * l2
    return {"m_body": f_m * m0, "I_body_pitch": I_plant}, {"I_body_pitch": I_model}


@pytest.mark.parametrize("reaction", [False, True], ids=["idealised", "physical"])
@pytest.mark.parametrize("f_m, f_J", [(1.0, 1.0), (0.8, 0.8), (1.2, 1.2), (0.8, 1.2), (1.2, 0.8)])
def test_robust_tuning_under_mass_and_inertia_mismatch(plant_fmu2, reaction, f_m, f_J):
    plant_extra, model_extra = _mismatch(f_m, f_J)
    params = {**DAO, **INITIAL, "reaction_torque": reaction}
    run = closed_loop(Dao({**params, **model_extra}, PERIOD, **ROBUST), {**params, **plant_extra}, 12.0)
    settles(run, t_tilt=9.0)
    assert np.max(np.abs(run["alpha"])) < 1.1, "no near-fall on the way"


def _switch_rates(params: dict, **kw: object) -> tuple[float, float]:
    """Largest |d(tau_L + tau_R)/dt| within the switch's steps, and over the rest of 3 s."""
    run = closed_loop(Dao(params, PERIOD, **kw), params, 3.0)
    k = int(np.argmax(run["phase"] == 2))
    rate = np.abs(np.diff(run["tau"].sum(axis=1))) / PERIOD
    return rate[k - 1 : k + 3].max(), np.delete(rate, range(k - 1, k + 3))[1:].max()


@pytest.mark.parametrize("reaction", [False, True], ids=["idealised", "physical"])
def test_backstepping_takes_the_jump_out_of_the_switch(plant_fmu2, reaction):
    """(36)-(37) against the naive switch from (35) to u_bar (which steps the torque by 322 N m,
    idealised, in one period). kappa = 100 spreads the change over a few periods (time constant
    10 ms, 2.5x lower peak rate); kappa = 20 takes it below the rest of the run's torque rates."""
    params = {**DAO, **INITIAL, "reaction_torque": reaction}
    naive, naive_elsewhere = _switch_rates(params, backstepping=False)
    paper, _ = _switch_rates(params)
    slow, slow_elsewhere = _switch_rates(params, kappa=20.0)
    assert naive > naive_elsewhere, "the naive switch makes the run's largest torque step"
    assert naive > 2 * paper, f"naive {naive:.0f} N m/s, backstepping {paper:.0f} N m/s"
    assert naive > 8 * slow and slow < slow_elsewhere, f"kappa 20: {slow:.0f} N m/s vs {slow_elsewhere:.0f}"


@pytest.mark.parametrize(
    "reaction, alpha_0, recovers",
    [(False, 0.1, True), (False, 0.15, False), (False, 0.8, False), (True, 0.8, True)],
    ids=["idealised-0.1", "idealised-0.15", "idealised-0.8", "physical-0.8"],
)
def test_what_a_20_Nm_drive_can_recover(plant_fmu2, reaction, alpha_0, recovers):
    """The rig's drives give 20 N m a wheel. Idealised (the reaction torque lost), the cart must
    out-accelerate gravity: 40 N m / R / 55.8 kg = 2.9 m/s^2, so a lean above ~0.1 rad (with
    0.2 rad/s) is lost. Physically the motors push the 1.5 kg pendulum directly: 0.8 rad recovers."""
    params = {**DAO, **INITIAL, "alpha_0": alpha_0, "reaction_torque": reaction}
    law = Dao(params, PERIOD, torque_limit=20.0)
    run = closed_loop(law, params, 15.0)
    assert np.max(np.abs(run["tau"])) <= 20.0 + 1e-9
    if recovers:
        settles(run, t_tilt=14.0, t_heading=14.0, t_pos=14.0)
    else:
        assert run["fallen"]


# -- this project's LeanPlan (not the paper's) ----------------------------------------------------

PHYSICAL = Model.from_params({**DAO, "reaction_torque": True})


def test_hermite_by_hand():
    """1 - 10 t^3 + 15 t^4 - 6 t^5 (from 1 to 0, rates 0) and 3 (t/2)^2 - 2 (t/2)^3 (0 to 1 over 2 s)."""
    assert hermite(np.array([1.0, 0.0, 0.0]), np.zeros(3), 1.0) == pytest.approx([-6.0, 15.0, -10.0, 0.0, 0.0, 1.0])
    assert hermite(np.array([0.0, 0.0]), np.array([1.0, 0.0]), 2.0) == pytest.approx([-0.25, 0.75, 0.0, 0.0], abs=1e-12)


def test_bang_bang_rests_and_is_c2():
    """From rest with levels (p, -p) held h each and ramps d (T = 4 d + 2 h): the profile is odd about
    T/2, so the velocity ends at 0 and the distance is 2 int_0^{T/2} (T/2 - t) y'' dt. With the
    smoothstep S = 10 x^3 - 15 x^4 + 6 x^5 (int S = 1/2, int x S = 5/14; over [0, 1/2] int (1/2 - x) S
    = 1/112) that is p (15 d^2 / 7 + 3 d h + h^2): 85/56 m for p = 0.5, d = 0.5, h = 1, in 4 s."""
    acc = bang_bang(np.zeros(3), (0.5, -0.5), (1.0, 1.0), 0.5)
    assert acc.x[-1] == pytest.approx(4.0)
    assert rest_state(acc, 0.0, 0.0) == pytest.approx((85 / 56, 0.0), abs=1e-12)
    assert rest_state(bang_bang(np.zeros(3), (0.5, -0.5), (1.5, 1.0), 0.5), 0.0, 0.0)[1] == pytest.approx(
        0.25
    )  # p (t_a - t_b)
    for t in acc.x[1:-1]:  # value, rate and rate of rate agree on both sides of every joint
        assert [float(acc(t - 1e-9, k)) for k in range(3)] == pytest.approx(
            [float(acc(t + 1e-9, k)) for k in range(3)], abs=1e-6
        )


def test_lean_plan_from_rest_by_hand():
    """85/56 m ahead at rest, lean bound 0.5 m/s^2 times the lean per acceleration (0.902778 rad):
    the plateaus h solve 85/56 = 0.5 (15/28 + 1.5 h + h^2) (test_bang_bang_rests_and_is_c2), so
    h = 1 and T = 4 s, leaning -0.451389 rad toward the goal."""
    lean = PHYSICAL.lean_per_acceleration()
    plan = LeanPlan.from_state(np.array([0.0, 0.0, 85 / 56, 0.0]), 0.0, PHYSICAL, 0.5 * lean, 0.5)
    assert plan is not None and pytest.approx(4.0, abs=1e-9) == plan.T and plan.peak == pytest.approx(-0.5)
    xi_d, _ = plan.at(1.0)  # on the first plateau
    assert xi_d[0] == pytest.approx(-0.451389, rel=1e-5) and xi_d[1] == pytest.approx(0.0, abs=1e-12)
    assert plan.at(0.0)[0] == pytest.approx([0.0, 0.0, 85 / 56, 0.0], abs=1e-12)
    assert plan.at(4.0 - 1e-9)[0] == pytest.approx(np.zeros(4), abs=1e-6) and np.all(plan.at(5.0)[0] == 0.0)


def test_lean_plan_from_the_switch_is_bounded_starts_on_the_state_and_follows_the_linear_model():
    """From the state the physical robot switches in with FAST's (35) (0.37 s: 1.66 m ahead and still
    going away): xi_d(0) = xi and x_d''(0) = u (no tracking error, no jump), |alpha_d| within the
    bound, at rest at 0 after T, and alpha_d'' = F[1,0] alpha_d + G[1,0] x_d'' as (36) linearised."""
    xi, u = np.array([0.163, -0.979, 1.659, 0.388]), -0.665
    plan = LeanPlan.from_state(xi, u, PHYSICAL, 0.6, 0.5)
    assert plan is not None and 3.0 < plan.T < 5.0
    xi_0, u_0 = plan.at(0.0)
    assert xi_0 == pytest.approx(xi, abs=1e-12) and u_0 == pytest.approx(u, abs=1e-9)
    dt = 1e-3
    t = np.arange(0.0, plan.T + 0.5, dt)
    xi_d = np.array([plan.at(s)[0] for s in t])
    assert np.max(np.abs(xi_d[:, 0])) <= 0.6 + 1e-9 and np.max(np.abs(xi_d[:, 0])) > 0.599
    assert np.all(xi_d[t >= plan.T] == 0.0) and plan.at(plan.T - 1e-6)[0] == pytest.approx(np.zeros(4), abs=1e-6)
    for tj in plan.acc.x[1:]:  # x_d'' continuous at every joint of the plan and at its end: no torque step
        assert plan.at(tj - 1e-9)[1] == pytest.approx(plan.at(tj + 1e-9)[1], abs=1e-6)
    F, G, _ = PHYSICAL.linear_xi()
    acc = np.diff(xi_d[:, [0, 2]], 2, axis=0) / dt**2  # alpha_d'', x_d''
    assert acc[:, 0] == pytest.approx(F[1, 0] * xi_d[1:-1, 0] + G[1, 0] * acc[:, 1], abs=2e-3)


def test_lean_plan_feeds_the_nonlinear_lean_forward_by_hand():
    """Paper's model (k = 0): on a plateau (alpha_d' = alpha_d'' = 0) (30) gives x'' = g tan(alpha_d):
    9.8 tan(-0.3) = 9.8 * -0.309336 = -3.031495 m/s^2, where the linear lean per acceleration says -0.3 g = -2.94."""
    plan = LeanPlan.from_state(
        np.array([0.0, 0.0, 10.0, 0.0]), 0.0, Model.from_params({**DAO, "reaction_torque": False}), 0.3, 0.5
    )
    assert plan is not None
    xi_d, u_d = plan.at(0.5 * (plan.acc.x[1] + plan.acc.x[2]))
    assert xi_d[0] == pytest.approx(-0.3) and u_d == pytest.approx(-3.031495, rel=1e-6)


def test_the_law_plans_at_the_switch_and_not_when_the_goal_is_too_close():
    """plan=True: at the switch the plan starts on the state (x_e = x - x_d = 0, alpha_d = alpha) and
    u is (35)'s; 1 mm from the goal no plan fits even 1 % of the bound, and the paper's law runs."""
    x = np.array([1.659 - 1.5, 0.388, 0.163, -0.979, 0.0, 0.0])
    law = Dao({**DAO, "reaction_torque": True}, PERIOD, plan=True)
    law.control(x, REF)
    i = law.internals()
    assert i["phase"] == 2.0 and i["u"] == pytest.approx(i["u_lyap"]) and i["u_bar"] == pytest.approx(i["u_lyap"])
    assert (
        i["x_e"] == pytest.approx(0.0, abs=1e-12)
        and i["alpha_d"] == pytest.approx(0.163)
        and math.isfinite(i["plan_T"])
    )
    assert LeanPlan.from_state(np.array([0.0, 0.0, 0.001, 0.0]), 0.0, PHYSICAL, 0.6, 0.5) is None
    near = Dao({**DAO, "reaction_torque": True}, PERIOD, plan=True)
    near.control(np.array([-1.5 + 0.001, 0.0, 0.0, 0.0, 0.0, 0.0]), REF)
    assert near.lean_plan is None and math.isnan(near.internals()["plan_T"])


def pitch_row_samples(m: float, J_a: float, k: float, h: float = 0.005, t_end: float = 1.0):
    """Samples (alpha, alpha', v, omega, ts, h) on which the pitch row holds for a body (m, J_a):
    alpha = 0.3 sin 3t, omega = 0. With k = 1: x = 0.5 sin 2t and ts = -(m l c x'' + J_a alpha'' -
    m g l s), taken at each period's midpoint (what a torque held over the period amounts to, to
    O(h^2)). With k = 0 the row fixes x'' = (g s - J_a alpha'' / (m l)) / c, v integrated finely."""
    l, g = DAO["l_com"], DAO["g"]

    def row(t: float) -> tuple[float, float, float]:  # alpha, alpha'', x'' (k = 1: the chosen one)
        a, add = 0.3 * math.sin(3 * t), -2.7 * math.sin(3 * t)
        xdd = -2.0 * math.sin(2 * t) if k else (g * math.sin(a) - J_a * add / (m * l)) / math.cos(a)
        return a, add, xdd

    def ts_at(t: float) -> float:
        a, add, xdd = row(t)
        return -(m * l * math.cos(a) * xdd + J_a * add - m * g * l * math.sin(a)) / k if k else 0.0

    v, fine = 1.0 if k else 0.0, 50
    for n in range(round(t_end / h) + 1):
        t = n * h
        yield 0.3 * math.sin(3 * t), 0.9 * math.cos(3 * t), v, 0.0, ts_at(t - 0.5 * h), h
        if not k:  # v(t + h): trapezoid over fine substeps
            v += sum(0.5 * (row(t + i * h / fine)[2] + row(t + (i + 1) * h / fine)[2]) for i in range(fine)) * h / fine
        else:
            v = math.cos(2 * (t + h))


@pytest.mark.parametrize("m, J_a", [(1.2, 0.8 * 1.5 * 1.44), (1.8, 1.2 * 1.5 * 1.44)])
def test_pitch_estimator_recovers_the_body_by_hand(m, J_a):
    """This project's PitchEstimator on exact data of a body 20 % off the model's (1.5 kg, 2.16 kg m^2):
    the window's integral row is exact up to the quadrature, so m and J_a come back to 0.5 %."""
    est = PitchEstimator(Model.from_params({**DAO, "reaction_torque": True}))
    for sample in pitch_row_samples(m, J_a, k=1.0):
        est.update(*sample)
    assert est.estimate() == pytest.approx([m, J_a], rel=5e-3)
    mdl = est.model_estimate()
    assert (mdl.m, mdl.J_a) == pytest.approx((m, J_a), rel=5e-3)
    assert mdl.m11 - Model.from_params(DAO).m11 == pytest.approx(m - 1.5, abs=0.01)  # 56.5 kg + the change in m


def test_pitch_estimator_without_data_is_the_model_and_on_the_papers_model_finds_the_ratio():
    """No window complete: the prior, the model's (1.5, 2.16). k = 0: the row is homogeneous, so only
    J_a / m is in it; m stays the model's 1.5 kg and J_a = 1.5 * J_a / m of the data's body
    (1.2 kg with 0.8 * 2.16: l_e = J_a / (m l) = 1.2 m, J_a = 2.16; 1.2 kg with 1.2 * 2.16: 3.24)."""
    model = Model.from_params({**DAO, "reaction_torque": False})
    est = PitchEstimator(model, window=14)
    assert est.estimate() == pytest.approx([1.5, 2.16])
    for m, J_a, expected in [(1.2, 0.8 * 2.16, 2.16), (1.2, 1.2 * 2.16, 3.24)]:
        est = PitchEstimator(model)
        for sample in pitch_row_samples(m, J_a, k=0.0):
            est.update(*sample)
        assert est.estimate() == pytest.approx([1.5, expected], rel=5e-3)


def test_the_law_adopts_the_estimate_at_the_switch_and_reset_restores_the_model():
    """estimate=True: the model (and (36)'s H-infinity gain K_xi) change at the switch only, to the
    estimator's; reset() goes back to the scenario's model and gains."""
    params = {**DAO, "reaction_torque": True}
    law = Dao(params, estimate=True)
    nominal = law.K_xi.copy()
    est = law.estimator
    for sample in pitch_row_samples(1.2, 1.728, k=1.0):
        est.update(*sample)
    est.update = lambda *sample: None  # the one state below is no trajectory: keep it out of the data
    law.control(np.array([0.0, 0.0, 0.1, 0.0, 0.0, 0.0]), Reference(s=-0.5))  # in the box: switches
    assert law.phase == 2 and (law.model.m, law.model.J_a) == pytest.approx((1.2, 1.728), rel=5e-3)
    assert not np.allclose(law.K_xi, nominal)
    assert law.K_xi == pytest.approx(Dao({**params, "m_body": 1.2, "I_body_pitch": 1.728 - 1.2 * 1.44}).K_xi, rel=2e-2)
    law.reset()
    assert law.model is law.model0 and law.K_xi == pytest.approx(nominal)
