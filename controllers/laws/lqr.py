"""Baseline: a discrete-time LQR on the linearised plant, tracking forward speed and heading.

The gains are computed from the plant parameters at construction (scipy's
discrete Riccati solver on the zero-order-hold model at the control period),
so they follow whatever robot the scenario describes. scipy is imported there,
not with the module: a rig that checks a scenario naming this law, while the
law runs in a node of its own, never needs it (4.6 s of a rig process's 29 s
start in the qemu guest of tests/test_vcan_hil.py).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from controllers.laws.linear_model import linearise
from controllers.reference import Reference

# Weights on [s, v, alpha, alpha_dot, theta, omega] and on [tau_L, tau_R].
Q_DEFAULT = (4.0, 10.0, 100.0, 1.0, 50.0, 2.0)
R_DEFAULT = (0.5, 0.5)


def zero_order_hold(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """The exact discretisation for inputs held over each period: expm([[A, B], [0, 0]] h)
    (scipy.signal's cont2discrete does the same, at a second of import time)."""
    from scipy.linalg import expm

    n, m = B.shape
    M = expm(np.block([[A, B], [np.zeros((m, n + m))]]) * h)
    return M[:n, :n], M[:n, n:]


class LQR:
    """u = -K (x - x_ref): state in, wheel torques out, no I/O."""

    name = "lqr"

    def __init__(
        self,
        params: Mapping[str, float | bool] | None = None,
        period: float = 0.005,
        q: tuple[float, ...] | None = None,
        r: tuple[float, float] | None = None,
        torque_limit: float = float("inf"),
    ) -> None:
        from scipy.linalg import solve_discrete_are

        Ad, Bd = zero_order_hold(*linearise(params), period)
        Q, R = np.diag(q or Q_DEFAULT), np.diag(r or R_DEFAULT)
        P = solve_discrete_are(Ad, Bd, Q, R)
        self.K = np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
        self.closed_loop_poles = np.linalg.eigvals(Ad - Bd @ self.K)
        self.period = period
        self.torque_limit = torque_limit

    def control(self, x: np.ndarray, ref: Reference = Reference()) -> tuple[float, float]:
        """Torques (tau_L, tau_R) for the state x = [s, v, alpha, alpha_dot, theta, omega]."""
        e = np.asarray(x, dtype=float) - (ref.s, ref.v, 0.0, 0.0, ref.theta, ref.omega)
        lim = self.torque_limit
        u = [min(max(float(tau), -lim), lim) for tau in -self.K @ e]  # np.clip costs more on two values
        self._last = (ref, e, u)
        return u[0], u[1]

    def internals(self) -> dict[str, float]:
        """References and tracking errors of the last control step (telemetry, reports)."""
        if not hasattr(self, "_last"):
            return {}
        ref, e, u = self._last
        return {
            "s_ref": ref.s,
            "v_ref": ref.v,
            "theta_ref": ref.theta,
            "omega_ref": ref.omega,
            "e_s": e[0],
            "e_v": e[1],
            "e_alpha": e[2],
            "e_theta": e[4],
            "tau_L": u[0],
            "tau_R": u[1],
        }
