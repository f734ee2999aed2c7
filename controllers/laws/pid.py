"""A cascaded PID of the kind hobby balancing robots run, with its gains computed from the plant.

    outer:   alpha_sp = clip(Kp_v e_v + Ki_v integral(e_v), +-tilt_limit),  e_v = v_ref - v
    inner:   ts = Kp_a (alpha - alpha_sp) + Kd_a alpha' + ts_hold(alpha_sp)       (tau_L + tau_R)
    heading: td = Kp_h e_theta + Kd_h e_omega                                    (tau_R - tau_L)

The gains come from the linearised plant (controllers/linear_model.py) by pole placement on the
reduced loops the cascade assumes, so a different robot gets matching gains:
  - tilt: alpha'' = a_g alpha + b_a ts (exact about upright without bearing friction); the PD makes
    the tilt error obey e'' + 2 zeta w_a e' + w_a^2 e = 0, w_a = tilt_ratio * sqrt(a_g) (the open-loop
    fall rate times a ratio); ts_hold = -a_g alpha_sp / b_a holds the set-point tilt against gravity.
  - speed: holding alpha_sp the robot accelerates at v' = G_acc alpha_sp (G_acc = a_v - b_v a_g / b_a,
    from the speed row v' = a_v alpha + b_v ts); on that steady-lean model the PI makes the speed
    error obey e'' + 2 zeta_v w_v e' + w_v^2 e = 0. The speed response to torque has a right-half-plane zero at
    z = sqrt(G_acc |b_a| / b_v) (to lean forward the wheels must first roll back), and a speed loop
    near z goes unstable however fast the tilt loop is: w_v = z / zero_ratio keeps it well below.
  - heading: omega' = b_h td; the PD puts two poles at -zeta w_h, w_h = w_a / heading_ratio (no
    right-half-plane zero limits it; the ratio leaves the balance loop torque headroom).
Anti-windup: the speed integral stops growing while the tilt set-point is at its limit in the
direction the error pushes, or the wheel torque saturates (conditional integration), so a long
saturation does not leave a store of integral behind it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from controllers.laws.linear_model import STATE, linearise
from controllers.reference import Reference

IDX = {n: j for j, n in enumerate(STATE)}


class CascadedPID:
    """Speed PI -> tilt set-point -> tilt PD -> wheel torque sum; heading PD -> torque difference."""

    name = "pid"

    def __init__(
        self,
        params: Mapping[str, float | bool] | None = None,
        period: float = 0.005,
        tilt_ratio: float = 2.0,
        zero_ratio: float = 4.0,
        zeta: float = 1.0,
        zeta_v: float = 0.7,
        heading_ratio: float = 4.0,
        tilt_limit: float = 0.2,
        torque_limit: float = float("inf"),
    ) -> None:
        """tilt_ratio: tilt-loop bandwidth over the open-loop fall rate; zero_ratio: the right-half-plane
        zero over the speed bandwidth; heading_ratio: tilt over heading bandwidth; zeta, zeta_v:
        damping of the tilt and heading, and of the speed
        loop; tilt_limit [rad]: largest lean the speed loop may ask for; torque_limit [N m] per wheel."""
        A, B = linearise(params)
        self.a_g, self.b_a = float(A[IDX["alpha_dot"], IDX["alpha"]]), float(B[IDX["alpha_dot"], 0])
        a_v, b_v = float(A[IDX["v"], IDX["alpha"]]), float(B[IDX["v"], 0])
        self.G_acc = a_v - b_v * self.a_g / self.b_a
        b_h = float(B[IDX["omega"], 1])
        if self.a_g <= 0 or self.b_a >= 0 or b_v <= 0 or self.G_acc <= 0 or b_h <= 0:
            raise ValueError("the cascade needs an upright that falls (a_g > 0) and a lean that accelerates forward")

        self.w_a = tilt_ratio * math.sqrt(self.a_g)
        self.zero = math.sqrt(self.G_acc * -self.b_a / b_v)
        self.w_v = self.zero / zero_ratio
        self.kp_a = -(self.w_a**2 + self.a_g) / self.b_a
        self.kd_a = -2 * zeta * self.w_a / self.b_a
        self.kp_v = 2 * zeta_v * self.w_v / self.G_acc
        self.ki_v = self.w_v**2 / self.G_acc
        self.w_h = self.w_a / heading_ratio
        self.kp_h = self.w_h**2 / b_h
        self.kd_h = 2 * zeta * self.w_h / b_h
        self.period = period
        self.tilt_limit = tilt_limit
        self.torque_limit = torque_limit
        self.reset()

    def reset(self) -> None:
        self.integral = 0.0
        self._internals: dict[str, float] = {}

    def control(self, x: np.ndarray, ref: Reference = Reference()) -> tuple[float, float]:
        """Torques (tau_L, tau_R) for the state x = [s, v, alpha, alpha_dot, theta, omega]."""
        _, v, alpha, alpha_dot, theta, omega = (float(e) for e in x)
        e_v = ref.v - v
        sp_raw = self.kp_v * e_v + self.ki_v * self.integral
        alpha_sp = min(max(sp_raw, -self.tilt_limit), self.tilt_limit)

        ts_raw = self.kp_a * (alpha - alpha_sp) + self.kd_a * alpha_dot - self.a_g / self.b_a * alpha_sp
        lim = self.torque_limit
        ts = min(max(ts_raw, -2 * lim), 2 * lim)
        td = self.kp_h * (ref.theta - theta) + self.kd_h * (ref.omega - omega)
        head = 2 * lim - abs(ts)  # balance first, heading from what is left
        td = min(max(td, -head), head)

        # clamping: no integration while the lean is at its limit in the direction e_v pushes, nor
        # while the torque saturates (then balance, not speed, is what the wheels are busy with)
        blocked = e_v * (sp_raw - alpha_sp) > 0 or ts_raw != ts
        if not blocked:
            self.integral += e_v * self.period
        self._internals = {
            "e_v": e_v,
            "integral": self.integral,
            "alpha_sp": alpha_sp,
            "tau_sum": ts,
            "tau_diff": td,
            "anti_windup": float(blocked),
            "kp_a": self.kp_a,
            "kd_a": self.kd_a,
            "kp_v": self.kp_v,
            "ki_v": self.ki_v,
        }
        return 0.5 * (ts - td), 0.5 * (ts + td)

    def internals(self) -> dict[str, float]:
        """The last step's working: errors, set-point, integral, saturation, gains."""
        return dict(self._internals)
