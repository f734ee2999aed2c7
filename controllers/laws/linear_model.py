"""The plant linearised about upright rest, in closed form, from the plant's own parameters.

Controllers compute their gains from this (never typed-in numbers), so a
scenario that changes the robot changes the gains. Tests check it against the
FMU's finite-difference Jacobian and an independent symbolic derivation.

State: [s, v, alpha, alpha_dot, theta, omega] (s: distance travelled along the
heading); input: [tau_L, tau_R].
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

STATE = ("s", "v", "alpha", "alpha_dot", "theta", "omega")

DEFAULTS = {
    "m_body": 10.0,
    "l_com": 1.0,
    "I_body_pitch": 1.0,
    "I_body_roll": 0.0,
    "I_body_yaw": 0.0,
    "m_chassis": 0.0,
    "I_chassis_yaw": 0.0,
    "m_wheel": 0.2,
    "I_wheel": 0.5,
    "I_wheel_diam": 0.0,
    "r_wheel": 0.5,
    "track": 1.0,
    "g": 9.81,
    "b_bearing": 0.0,
    "reaction_torque": True,
}


def linearise(params: Mapping[str, float | bool] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of x' = A x + B u about upright rest, for FMU parameter names (defaults filled in)."""
    p = {**DEFAULTS, **(params or {})}
    m, l, r, b, bb = p["m_body"], p["l_com"], p["r_wheel"], 0.5 * p["track"], p["b_bearing"]
    k = 1.0 if p["reaction_torque"] else 0.0
    m11 = m + p["m_chassis"] + 2 * p["m_wheel"] + 2 * p["I_wheel"] / r**2
    J = p["I_body_pitch"] + m * l**2
    Ith = p["I_body_yaw"] + p["I_chassis_yaw"] + 2 * p["I_wheel_diam"] + 2 * (p["m_wheel"] + p["I_wheel"] / r**2) * b**2
    det = m11 * J - (m * l) ** 2

    # [v', alpha''] = Minv @ [f_v, f_a], with f linear in (v, alpha, alpha_dot, tau_sum)
    Minv = np.array([[J, -m * l], [-m * l, m11]]) / det
    # bearing torque sum: -bb * (2 v / r - 2 alpha_dot); its reaction acts on the body
    f_v = {"v": -2 * bb / r**2, "alpha_dot": 2 * bb / r, "alpha": 0.0, "tau": 1 / r}
    f_a = {"v": 2 * bb / r, "alpha_dot": -2 * bb, "alpha": m * p["g"] * l, "tau": -k}

    A = np.zeros((6, 6))
    B = np.zeros((6, 2))
    i = {n: j for j, n in enumerate(STATE)}
    A[i["s"], i["v"]] = 1
    A[i["alpha"], i["alpha_dot"]] = 1
    A[i["theta"], i["omega"]] = 1
    for row, name in ((i["v"], 0), (i["alpha_dot"], 1)):
        for col in ("v", "alpha", "alpha_dot"):
            A[row, i[col]] = Minv[name] @ [f_v[col], f_a[col]]
        B[row, :] = Minv[name] @ [f_v["tau"], f_a["tau"]]
    # yaw: (b/r)(tau_R - tau_L) minus the bearing's differential torque, -bb 2 b omega / r
    A[i["omega"], i["omega"]] = -(b / r) * bb * 2 * b / r / Ith
    B[i["omega"], :] = np.array([-1.0, 1.0]) * b / r / Ith
    return A, B
