"""The cascaded PID (controllers/pid.py): gains against hand-computed values for the default robot,
its anti-windup, the linearised loop's eigenvalues, and a velocity step on the real plant FMU."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.laws.linear_model import DEFAULTS, linearise
from controllers.laws.pid import CascadedPID
from controllers.reference import Reference
from rig.plant.fmu import Plant

FEEDBACK = ("phi_L", "phi_R", "alpha", "v", "alpha_dot", "theta", "omega")


def test_gains_by_hand_for_the_default_robot():
    """Li & Zhang robot, reaction torque on: m11 = 14.4, J = 11, det = 58.4 (docs/plant-model.md);
    a_g = 14.4*98.1/58.4 = 24.1890, b_a = -(10*1/0.5 + 14.4)/58.4 = -0.589041,
    a_v = -10*98.1/58.4 = -16.7979, b_v = (11/0.5 + 10)/58.4 = 0.547945."""
    law = CascadedPID(DEFAULTS)
    assert law.a_g == pytest.approx(24.1890, rel=1e-5) and law.b_a == pytest.approx(-0.589041, rel=1e-5)
    # G_acc = -16.7979 + 0.547945*24.1890/0.589041 = 5.70349; zero = sqrt(5.70349*0.589041/0.547945) = 2.47614
    assert law.G_acc == pytest.approx(5.70349, rel=1e-5)
    assert law.zero == pytest.approx(2.47614, rel=1e-5)
    # w_a = 2 sqrt(24.1890) = 9.83646: kp_a = (96.7562 + 24.1890)/0.589041 = 205.324, kd_a = 2*9.83646/0.589041 = 33.3984
    assert law.kp_a == pytest.approx(205.324, rel=1e-5) and law.kd_a == pytest.approx(33.3984, rel=1e-5)
    # w_v = 2.47614/4 = 0.619035: kp_v = 1.4*0.619035/5.70349 = 0.151951, ki_v = 0.619035^2/5.70349 = 0.0671876
    assert law.kp_v == pytest.approx(0.151951, rel=1e-5) and law.ki_v == pytest.approx(0.0671876, rel=1e-5)
    # heading: Ith = 2 (0.2 + 0.5/0.25) 0.5^2 = 1.1, b_h = (0.5/0.5)/1.1 = 0.909091; w_h = 9.83646/4 = 2.45912:
    # kp_h = 6.04727/0.909091 = 6.65200, kd_h = 4.91823/0.909091 = 5.41006
    assert law.kp_h == pytest.approx(6.65200, rel=1e-5) and law.kd_h == pytest.approx(5.41006, rel=1e-5)


def test_control_by_hand():
    law = CascadedPID(DEFAULTS)
    # leaning 0.01 rad forward at rest: ts = kp_a * 0.01, shared equally
    tau_L, tau_R = law.control(np.array([0.0, 0.0, 0.01, 0.0, 0.0, 0.0]), Reference())
    assert tau_L == tau_R == pytest.approx(0.5 * 2.05324, rel=1e-5)
    # upright, 0.1 m/s too slow and 0.1 rad right of the heading: lean set-point kp_v*0.1 (the
    # integral is still empty), torque from the lean error and the holding torque
    law.reset()
    tau_L, tau_R = law.control(np.array([0.0, 0.0, 0.0, 0.0, -0.1, 0.0]), Reference(v=0.1))
    sp = law.kp_v * 0.1
    assert law.internals()["alpha_sp"] == pytest.approx(sp)
    assert tau_L + tau_R == pytest.approx(-law.kp_a * sp - law.a_g / law.b_a * sp)
    assert tau_R - tau_L == pytest.approx(law.kp_h * 0.1)


def test_anti_windup_holds_the_integral_while_the_lean_is_at_its_limit():
    law = CascadedPID(DEFAULTS, tilt_limit=0.05)
    x = np.zeros(6)
    for _ in range(2000):  # 10 s asking for 5 m/s more: kp_v * 5 = 0.76 rad, far over the limit
        law.control(x, Reference(v=5.0))
    assert law.internals()["alpha_sp"] == 0.05 and law.integral == 0.0
    law.control(x, Reference(v=-0.1))  # the error turns: the lean follows at once, no stored integral
    assert law.internals()["alpha_sp"] == pytest.approx(-0.1 * law.kp_v, rel=1e-9)
    free = CascadedPID(DEFAULTS, tilt_limit=10.0)
    for _ in range(2000):
        free.control(x, Reference(v=5.0))
    assert free.integral == pytest.approx(50.0), "unsaturated, the integral integrates"


def test_anti_windup_holds_the_integral_while_the_torque_saturates():
    law = CascadedPID(DEFAULTS, torque_limit=1.0)
    for _ in range(100):
        tau = law.control(np.array([0.0, 0.0, 0.3, 0.0, 0.0, 0.0]), Reference(v=0.5))
    assert max(map(abs, tau)) <= 1.0 and law.integral == 0.0


@pytest.mark.parametrize("reaction", [True, False])
def test_linearised_loop_is_stable(reaction):
    """The cascade closed around the linear model: [s, v, alpha, alpha', theta, omega, integral]."""
    params = {**DEFAULTS, "reaction_torque": reaction}
    law = CascadedPID(params)
    A, B = linearise(params)
    n = 7
    M = np.zeros((n, n))
    M[:6, :6] = A
    sp = np.zeros(n)
    sp[1], sp[6] = -law.kp_v, law.ki_v
    ts = np.zeros(n)
    ts[2], ts[3] = law.kp_a, law.kd_a
    ts += (-law.kp_a - law.a_g / law.b_a) * sp
    td = np.zeros(n)
    td[4], td[5] = -law.kp_h, -law.kd_h
    M[:6] += np.outer(B[:, 0], 0.5 * (ts - td)) + np.outer(B[:, 1], 0.5 * (ts + td))
    M[6, 1] = -1.0
    eig = np.linalg.eigvals(M)
    eig = eig[np.abs(eig) > 1e-9]  # s itself is free: one zero eigenvalue
    assert np.max(eig.real) < -0.3


@pytest.mark.parametrize("reaction", [True, False], ids=["physical", "idealised"])
def test_balances_and_tracks_a_velocity_step_on_the_plant(plant_fmu2, reaction):
    params = {**DEFAULTS, "reaction_torque": reaction, "alpha_0": 0.05}
    law = CascadedPID(params, period=0.005)
    rows = []
    with Plant() as plant:
        plant.setup(params)
        idx = [plant.real_outputs.index(n) for n in FEEDBACK]
        r, tau = params["r_wheel"], (0.0, 0.0)
        for i in range(12000):
            t = i * 0.001
            if i % 5 == 0:
                phi_L, phi_R, alpha, v, alpha_dot, theta, omega = (plant.real_values()[j] for j in idx)
                x = np.array([0.5 * r * (phi_L + phi_R) + r * alpha, v, alpha, alpha_dot, theta, omega])
                ref = Reference(v=0.5 if t >= 1.0 else 0.0, theta=0.3 if t >= 6.0 else 0.0)
                tau = law.control(x, ref)
                rows.append((t, v, alpha, theta))
            plant.set_inputs([tau[0], tau[1], 0.0, 0.0, 0.0, 0.0])
            plant.step(0.001)
        assert not plant.get(["fallen"])["fallen"]
    t, v, alpha, theta = np.array(rows).T
    assert np.max(np.abs(alpha)) < 0.15
    assert np.max(np.abs(v[t >= 8.0] - 0.5)) < 0.03, "speed within 0.03 m/s of 0.5 from 7 s after the step"
    assert np.max(v) < 0.5 * 1.3, "overshoot under 30 %"
    assert np.max(np.abs(theta[t >= 9.0] - 0.3)) < 0.01
    assert not math.isnan(law.internals()["integral"])
