"""Li & Zhang 2010 (Automatica 46, 1346-1353), section 5: robust adaptive motion/force control.

A plain control law (no I/O), shaped like `controllers.laws.lqr.LQR`. Equation
numbers are the paper's. The text extraction in `shared/seeds` lost the Greek
letters, hats, dots, minus signs and matrices; every reconstruction (R1-R9) is
listed below with its reason.

Model. The reduced dynamics (8), z = [v, omega, alpha_dot], from the plant's
parameters (`docs/plant-model.md`, which (56) matches as far as it can be
read; (56)'s m22 seems to carry (4 r^2/d^2) Im inside its bracket, i.e. Im as a yaw
inertia too, which the plant's I_body_yaw = 0 leaves out):
M1 z' + V1 z + G1 = R^T u, whose actuated rows are tau1 = (tau_L + tau_R)/r and
tau2 = (b/r)(tau_R - tau_L), b = track/2. Eliminating z1' gives (17),
M zeta' + V zeta + D = B1 U, U = [tau1, tau2], zeta = [z3, z2]:

    M  = [[m33 - m31 m13/m11, m32 - m31 m12/m11], [m23 - m21 m13/m11, m22 - m21 m12/m11]]
    V  = the same pattern in v_ij (columns z3, z2)                                          (R3)
    D  = [(v31 - m31 v11/m11) z1 + g3 - m31 g1/m11, (v21 - m21 v11/m11) z1 + g2 - m21 g1/m11]
    B1 = [[-m31/m11, 0], [-m21/m11, 1]]    (reaction_torque false; true adds -r to B1[0, 0]; unused)

Motion law, with the tilt channel sign-flipped (R1): eta = [-alpha, theta],
zeta = eta' = [-alpha_dot, omega], eta_d = [-alpha_d, theta_d], alpha_d = 0:

    e = eta - eta_d,  zeta_r = zeta_d - Lambda1 e,  s = zeta - zeta_r = e' + Lambda1 e    (19) R2
    U  = u1 + u2                                                                        (21)
    u1 = B10^-1 (-Kp s + M0 zeta_r' + V0 zeta_r + D0)                                   (22) R4
    u2 = sum_i u2i,  u2i = -(1/b_) (s/|s|) (ln cosh(rho_i) + sigma(t))                  (23)-(29) R5
    rho_i = c_i phi_i,  phi = [|zeta_r'|, |zeta_r|, |q'| |zeta_r|, 1, |q'|, |u1|]                R6
    c_i' = -delta_i(t) c_i + gamma_i |s| phi_i                                          (30)-(35) R7
    delta_i -> 0 and integral of delta_i finite (36)-(37); section 6: delta_i = sigma = 1/(t+1)^2

M0, V0, D0: the model with the controller's parameters and no disturbance;
B10 and b_ are design constants (section 6: [[1, 0], [1, 1]] and 0.9).

Force loop, in the paper's coordinates q = [x, y, theta, alpha]: J q' = 0 with
J = [sin theta, -cos theta, 0, 0], q' = R z, R^T J^T = 0, Z = (J M^-1 J^T)^-1 J M^-1:

    lambda = Z [(M R' + V R) z + G + F - tau_a] + tau_b                                 (12)
    tau_b  = c1 Z R^+T zd' + lambda_d - Kf e_lambda,  e_lambda = lambda - lambda_d      (54) R8
    (1 + Kf) e_lambda = Z [(M R' + V R) z + G - tau_a] + c1 Z R^+T zd'                  (55) R9
    u = tau_a - J^T tau_b                                                               (10)

tau_b is a lateral force (J B = 0: no wheel torque makes one). The wheel
torques are what R^T u asks of the wheels, and R^T J^T = 0 removes tau_b
there: it is computed and reported, as the paper does, and has no effect on the
robot. `lambda_e` is the paper's Fig. 7 "constraint force error": the model's
natural constraint force (the plant's lateral ground force plus the wheels'
spin-momentum term 2 Iw/r^2 v omega, sign of J) divided by 1 + Kf, not a
measured force; the model's claim is lambda = lambda_d + lambda_e.

Reconstructions:

R1  (56) in (17) gives B1[0, 0] = -m l cos(alpha)/m11 < 0 in the plant's convention
    (alpha > 0 = centre of mass ahead), against Property 3.3 (eigenvalues of B1 positive),
    on which B10 = [[1, 0], [1, 1]] and b_ = 0.9 > 0 rely: with it, u1 would push the tilt
    the wrong way. The law therefore tracks -alpha: M -> T M T, V -> T V T, D -> T D,
    B1 -> T B1 with T = diag(-1, 1), giving B1 = diag(m l cos(alpha)/m11, 1).
R2  "e = - d, e' = - d" lost its symbols: e is the error of the angles eta, e' of the rates
    zeta. Only then does (19) zeta = zeta_r + s hold with zeta = [z3, z2] the rates, and
    section 6 gives angle references (theta_d = 0.05 t, alpha_d = 0).
R3  After (16), e, f, h, k are printed with m_ij where the Coriolis entries v_ij must stand:
    h = (m21 - m21 m11^-1 m11) z1 + ... as printed would be identically zero in z1.
R4  The minus of -B10^-1 Kp s in (22) is lost; (40)-(41) need it.
R5  u2i's minus sign is lost; (42) needs s^T B1 u21 <= -|s| (ln cosh(rho1) + sigma) with
    b_ < lambda_min(B1) (Remark 3.2), i.e. -(1/b_) sgn(s) with sgn(s) = s/|s| as printed.
R6  |q| in the bounds on V - V0, D - D0 and in rho3, rho5 is |q'| (dot lost): those
    differences grow with speed, and |q| (position, heading) grows without bound on any
    drive. |q'| = |[x', y', theta', alpha']| = |z|.
R7  (30)-(35) read "c_i' = -[] c_i + [] |s| ...": leakage delta_i (a sigma-modification
    whose weight vanishes by (36)-(37)) and gain gamma_i (the brief's kappa_i = 0.5); the
    proof's (46) carries delta_i/(4 gamma_i) c_i^2, which fixes which is which. The constant
    in the robust terms is called sigma here; section 6 sets both to 1/(t+1)^2, so the
    naming does not change the scenario. Lemma 2.2 wants that constant >= 1 (it states
    1 + 1/(1+t)^2); 1/(t+1)^2 is smaller, which weakens (42) by at most ln(2) |s|.
R8  (54) prints "tau_b = c1 Z R+ zd + lambda_d - Kf e". c1 is read as the adaptive c1
    (inertia x acceleration = force; (55) prints M1 in that term, which would not be a
    force), R+ as R^+T = R (R^T R)^-1 = R, zd' = [0, theta_d'', 0] (z1 has no reference).
    The term vanishes in section 6 (theta_d'' = 0); its sign is as printed.
R9  lambda in (54) depends on tau_b through (12); (55) solves that loop, with the unknown
    disturbance F = 0 in the controller's model.

The paper's b_ = 0.9 exceeds lambda_min(B1) = m l/m11 = 0.69 of its own robot, against
Remark 3.2; it only scales the robust terms and is kept.

Sampling. As published (the defaults) the law needs near-continuous time. Its yaw
s-loop runs at Kp2/m22 = 800/1.1 = 727 rad/s, beyond a 200 Hz loop (Kp2 h/m22 = 3.6 > 2),
and u26 ~ (c6/b_)|u1| adds about c6/b_ = 11 times u1 on top: with the paper's gains the
torque demand diverges within milliseconds at 200 Hz, 1 kHz and 2 kHz (behind the rig's
20 N m drives, a 200 Hz loop becomes bang-bang at the limit, demanding some 600 N m,
with c6 drifting up); at 10 kHz without noise the law does what the paper shows. With the paper's 5 % noise, the vanishing
leakage lets the c_i integrate |s| phi_i for ever (parameter drift), and c6 grows until
even the 10 kHz loop crosses its sampling limit (after about 7 s).
`AT_200HZ` is this project's retune for the rig's 200 Hz loop, found by a sweep
(tilt gain 50-800, yaw gain 10-30, eps 0.05-0.2, three noise seeds, both plants):
Kp = diag[200, 30], Lambda1 = diag[5, 1] ([tilt, yaw]), and a boundary layer,
s/max(|s|, eps) with eps = 0.2 rad/s in place of s/|s| (Slotine's remedy for
chattering; eps = 0 is the paper's law). A tilt gain of 800 could lock into a
saturated, chattering regime for seconds, because u26 multiplies u1 by 1 + c6/b_.

Friction-aware reference governor (`friction_governor`): this project's extension,
not in the paper, off by default. It limits the commanded turn rate zeta_r[1] (the
yaw rate s drives omega to) so that the predicted lateral ground force
(mt v + 2 m l cos(alpha) alpha_dot) omega_cmd stays within margin x mu F_normal.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from controllers.laws.linear_model import DEFAULTS
from controllers.reference import Reference

T_TILT = np.array([-1.0, 1.0])  # R1: the law's zeta = T [alpha_dot, omega]

# This project's retune for a 200 Hz loop (see "Sampling" above); pass as **AT_200HZ.
AT_200HZ: dict[str, tuple[float, float] | float] = {"Kp": (200.0, 30.0), "Lambda1": (5.0, 1.0), "boundary_layer": 0.2}


def inverse_square(t: float) -> float:
    """Section 6's delta_i(t) = sigma(t) = 1/(t + 1)^2: vanishing and integrable, (36)-(37)."""
    return 1.0 / (t + 1.0) ** 2


def ln_cosh(x: float) -> float:
    """ln(cosh x) without overflow: rho6 = c6 |u1| reaches thousands in a transient."""
    a = abs(x)
    return a + math.log1p(math.exp(-2.0 * a)) - math.log(2.0)


@dataclass(frozen=True)
class FrictionGovernor:
    """This project's extension: keep the predicted lateral force within margin x mu F_normal."""

    mu: float
    margin: float = 0.8


class WipModel:
    """The controller's model of the robot, from FMU parameter names (defaults filled in).

    Viscous bearing friction (b_bearing) is not in the paper's model; the robust
    terms have to cover it.
    """

    def __init__(self, params: Mapping[str, float | bool] | None = None) -> None:
        p = {**DEFAULTS, **(params or {})}
        self.m, self.l, self.r, self.b = p["m_body"], p["l_com"], p["r_wheel"], 0.5 * p["track"]
        self.g, self.Iw, self.I2 = p["g"], p["I_wheel"], p["I_body_pitch"]
        self.k = 1.0 if p["reaction_torque"] else 0.0
        self.mt = self.m + p["m_chassis"] + 2 * p["m_wheel"]
        self.m11 = self.mt + 2 * self.Iw / self.r**2
        self.dI = p["I_body_roll"] + self.m * self.l**2 - p["I_body_yaw"]
        self.Ith0 = (
            p["I_body_yaw"]
            + p["I_chassis_yaw"]
            + 2 * p["I_wheel_diam"]
            + 2 * (p["m_wheel"] + self.Iw / self.r**2) * self.b**2
        )
        # tau = W U: the actuated rows of R^T B, [[1/r, 1/r], [-b/r, b/r]], inverted
        self.W = np.linalg.inv(np.array([[1.0, 1.0], [-self.b, self.b]]) / self.r)

    def reduced(self, v: float, alpha: float, alpha_dot: float, omega: float) -> tuple[np.ndarray, ...]:
        """M1, V1, G1 of (8) for z = [v, omega, alpha_dot], V1 factored so M1' - 2 V1 is skew."""
        m, l = self.m, self.l
        sa, ca = math.sin(alpha), math.cos(alpha)
        dsc = self.dI * sa * ca
        M1 = np.array(
            [
                [self.m11, 0.0, m * l * ca],
                [0.0, self.Ith0 + self.dI * sa**2, 0.0],
                [m * l * ca, 0.0, self.I2 + m * l**2],
            ]
        )
        V1 = np.array(
            [
                [0.0, -m * l * sa * omega, -m * l * sa * alpha_dot],
                [m * l * sa * omega, dsc * alpha_dot, dsc * omega],
                [0.0, -dsc * omega, 0.0],
            ]
        )
        G1 = np.array([0.0, 0.0, -m * self.g * l * sa])
        return M1, V1, G1

    def zeta_model(self, v: float, alpha: float, alpha_dot: float, omega: float) -> tuple[np.ndarray, ...]:
        """M, V, D of (17) in the law's coordinates zeta = [-alpha_dot, omega] (R1, R3)."""
        M1, V1, G1 = self.reduced(v, alpha, alpha_dot, omega)
        idx = (2, 1)  # zeta = [z3, z2]; z1' eliminated with row 0
        f = M1[:, 0] / M1[0, 0]
        M = np.array([[M1[i, j] - f[i] * M1[0, j] for j in idx] for i in idx])
        V = np.array([[V1[i, j] - f[i] * V1[0, j] for j in idx] for i in idx])
        D = np.array([(V1[i, 0] - f[i] * V1[0, 0]) * v + G1[i] - f[i] * G1[0] for i in idx])
        T = T_TILT
        return T[:, None] * M * T, T[:, None] * V * T, T * D

    def four_coordinate(
        self, theta: float, v: float, alpha: float, alpha_dot: float, omega: float
    ) -> dict[str, np.ndarray]:
        """M, (M R' + V R) z, G, B, J, R of (1) and (7) for q = [x, y, theta, alpha].

        The wheels' spin energy is written with v = x' cos(theta) + y' sin(theta), as the
        paper's model does, so R^T M R = M1 and the multiplier is the lateral force of a
        robot whose spin momentum counts as translation (docs/plant-model.md).
        """
        m, l, r = self.m, self.l, self.r
        st, ct, sa, ca = math.sin(theta), math.cos(theta), math.sin(alpha), math.cos(alpha)
        xd, yd = v * ct, v * st
        kw = 2 * self.Iw / r**2
        M = np.array(
            [
                [self.mt + kw * ct**2, kw * st * ct, -m * l * st * sa, m * l * ct * ca],
                [kw * st * ct, self.mt + kw * st**2, m * l * ct * sa, m * l * st * ca],
                [-m * l * st * sa, m * l * ct * sa, self.Ith0 + self.dI * sa**2, 0.0],
                [m * l * ct * ca, m * l * st * ca, 0.0, self.I2 + m * l**2],
            ]
        )
        s2t, c2t = 2 * st * ct, ct**2 - st**2
        coriolis = np.array(
            [  # V(q, q') q'
                kw * omega * (yd * c2t - xd * s2t)
                - m * l * ((omega**2 + alpha_dot**2) * sa * ct + 2 * omega * alpha_dot * st * ca),
                kw * omega * (xd * c2t + yd * s2t)
                - m * l * ((omega**2 + alpha_dot**2) * sa * st - 2 * omega * alpha_dot * ct * ca),
                0.5 * kw * ((xd**2 - yd**2) * s2t - 2 * xd * yd * c2t) + 2 * self.dI * sa * ca * omega * alpha_dot,
                -self.dI * sa * ca * omega**2,
            ]
        )
        R = np.array([[ct, 0.0, 0.0], [st, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
        R_dot_z = np.array([-st * omega * v, ct * omega * v, 0.0, 0.0])
        B = np.array([[ct, ct], [st, st], [-self.b, self.b], [-self.k * r, -self.k * r]]) / r
        return {
            "M": M,
            "VRz": M @ R_dot_z + coriolis,
            "G": np.array([0.0, 0.0, 0.0, -m * self.g * l * sa]),
            "B": B,
            "J": np.array([st, -ct, 0.0, 0.0]),
            "R": R,
        }


def _governor(value: FrictionGovernor | Mapping[str, float] | None) -> FrictionGovernor | None:
    """The governor from a scenario's table; a wrong field is an error that names it."""
    if value is None or isinstance(value, FrictionGovernor):
        return value
    if not isinstance(value, Mapping):
        raise TypeError(f"friction_governor: a table {{mu = ..., margin = ...}}, not {value!r}")
    fields = {"mu", "margin"}
    if unknown := sorted(set(value) - fields):
        raise TypeError(f"friction_governor: unknown field(s) {unknown}; fields: mu, margin")
    if "mu" not in value:
        raise TypeError("friction_governor: mu (the ground's friction coefficient the governor assumes) is required")
    for key, v in value.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
            raise TypeError(f"friction_governor: {key} must be a positive number, got {v!r}")
    return FrictionGovernor(**{k: float(v) for k, v in value.items()})


class LiZhang:
    """Li & Zhang's motion/force law: state estimate in, wheel torques out, no I/O.

    The defaults are the paper's section 6 design (see the module docstring for
    what that needs of the sampling rate; `AT_200HZ` for the rig's loop). The law
    keeps its own clock (t advances by `period` per call) for delta(t), sigma(t)
    and the adaptation, which it integrates with forward Euler over the period.
    ref.theta and ref.omega are theta_d and theta_d'; theta_d'' is their backward
    difference. ref.s and ref.v are not used: z1, the forward speed, is the zero
    dynamics of the paper's design and is not tracked.
    """

    name = "li_zhang"

    def __init__(
        self,
        params: Mapping[str, float | bool] | None = None,
        period: float = 0.005,
        *,
        Kp: Sequence[float] = (10.0, 800.0),
        Lambda1: Sequence[float] = (1.0, 5.0),
        gamma: Sequence[float] = (0.5,) * 6,
        B10: Sequence[Sequence[float]] = ((1.0, 0.0), (1.0, 1.0)),
        b: float = 0.9,
        c0: Sequence[float] = (1.0, 1.0, 10.0, 20.0, 10.0, 10.0),
        Kf: float = 10.0,
        lambda_d: float = 10.0,
        delta: Callable[[float], float] = inverse_square,
        sigma: Callable[[float], float] = inverse_square,
        boundary_layer: float = 0.0,
        friction_governor: FrictionGovernor | Mapping[str, float] | None = None,
    ) -> None:
        """Kp, Lambda1 are [tilt, yaw] (zeta's order); gamma, c0 the six adaptive gains and
        initial values; b the robust terms' b_; Kf, lambda_d [N] the force loop (54);
        friction_governor a FrictionGovernor or its fields as a table (a scenario's params:
        `friction_governor = {mu = 0.1, margin = 0.8}`)."""
        self.model = WipModel(params)
        self.period = period
        self.Kp, self.Lambda1 = np.diag(np.asarray(Kp, dtype=float)), np.asarray(Lambda1, dtype=float)
        self.gamma = np.asarray(gamma, dtype=float)
        self.B10_inv = np.linalg.inv(np.asarray(B10, dtype=float))
        self.b, self.Kf, self.lambda_d = b, Kf, lambda_d
        self.delta, self.sigma = delta, sigma
        self.boundary_layer = boundary_layer
        self.governor = _governor(friction_governor)
        self.c = np.array(c0, dtype=float)
        self.t = 0.0
        self._omega_d_prev: float | None = None
        self._internals: dict[str, float] = {}

    def control(self, x: np.ndarray, ref: Reference = Reference()) -> tuple[float, float]:
        """Torques (tau_L, tau_R) for the estimate x = [s, v, alpha, alpha_dot, theta, omega]."""
        _, v, alpha, alpha_dot, theta, omega = (float(xi) for xi in x)
        mdl, t, h = self.model, self.t, self.period
        omega_d_dot = 0.0 if self._omega_d_prev is None else (ref.omega - self._omega_d_prev) / h
        self._omega_d_prev = ref.omega

        # (19) in the law's coordinates (R1, R2); the heading error wraps to [-pi, pi]
        e_theta = math.remainder(theta - ref.theta, 2 * math.pi)
        e = np.array([-alpha, e_theta])
        zeta = T_TILT * np.array([alpha_dot, omega])
        zeta_d, zeta_d_dot = np.array([0.0, ref.omega]), np.array([0.0, omega_d_dot])
        zeta_r = zeta_d - self.Lambda1 * e
        zeta_r_dot = zeta_d_dot - self.Lambda1 * (zeta - zeta_d)
        omega_max = self._turn_rate_limit(v, alpha, alpha_dot)
        if abs(zeta_r[1]) > omega_max:
            zeta_r[1], zeta_r_dot[1] = math.copysign(omega_max, zeta_r[1]), 0.0
        s = zeta - zeta_r

        # (22): nominal part
        M0, V0, D0 = mdl.zeta_model(v, alpha, alpha_dot, omega)
        u1 = self.B10_inv @ (-self.Kp @ s + M0 @ zeta_r_dot + V0 @ zeta_r + D0)

        # (23)-(29): adaptive robust part
        q_dot = math.sqrt(v**2 + omega**2 + alpha_dot**2)  # R6
        n_s, n_r = float(np.linalg.norm(s)), float(np.linalg.norm(zeta_r))
        phi = np.array([np.linalg.norm(zeta_r_dot), n_r, q_dot * n_r, 1.0, q_dot, np.linalg.norm(u1)])
        magnitude = sum(ln_cosh(rho_i) for rho_i in self.c * phi) + 6 * self.sigma(t)
        u2 = -(magnitude / self.b) * s / max(n_s, self.boundary_layer, np.finfo(float).tiny)
        U = u1 + u2

        # (55), (54), (10): the force loop; R^T J^T = 0 takes tau_b out of the wheel torques
        fc = mdl.four_coordinate(theta, v, alpha, alpha_dot, omega)
        tau_a = fc["B"] @ (mdl.W @ U)
        Minv_Jt = np.linalg.solve(fc["M"], fc["J"])
        Z = Minv_Jt / (fc["J"] @ Minv_Jt)  # (J M^-1 J^T)^-1 J M^-1, M symmetric
        lambda_0 = float(Z @ (fc["VRz"] + fc["G"] - tau_a))
        feedforward = float(self.c[0] * Z @ fc["R"] @ np.array([0.0, omega_d_dot, 0.0]))  # R8
        lambda_e = (lambda_0 + feedforward) / (1.0 + self.Kf)
        tau_b = feedforward + self.lambda_d - self.Kf * lambda_e
        u = tau_a - fc["J"] * tau_b
        tau_L, tau_R = mdl.W @ (fc["R"].T @ u)[:2]

        # (30)-(35), then the clock
        self.c += h * (-self.delta(t) * self.c + self.gamma * n_s * phi)
        self.t = t + h

        self._internals = {
            "t": t,
            "theta_d": ref.theta,
            "omega_d": ref.omega,
            "alpha_d": 0.0,
            "e_theta": e_theta,
            "e_alpha": alpha,
            "s_tilt": float(s[0]),
            "s_yaw": float(s[1]),
            "omega_cmd": float(zeta_r[1]),
            "omega_max": omega_max,
            "u1_tilt": float(u1[0]),
            "u1_yaw": float(u1[1]),
            "u2_tilt": float(u2[0]),
            "u2_yaw": float(u2[1]),
            **{f"c{i + 1}": float(c_i) for i, c_i in enumerate(self.c)},
            "lambda_0": lambda_0,
            "lambda_e": lambda_e,
            "lambda_model": self.lambda_d + lambda_e,
            "tau_b": tau_b,
            "F_lat_model": -lambda_0 - 2 * mdl.Iw / mdl.r**2 * v * omega,
        }
        return float(tau_L), float(tau_R)

    def internals(self) -> dict[str, float]:
        """The last call's references, errors (e_alpha, e_theta in the plant's signs; s in the
        law's, R1), adaptive parameters after its update, and the force loop."""
        return dict(self._internals)

    def _turn_rate_limit(self, v: float, alpha: float, alpha_dot: float) -> float:
        """The governor's bound on |omega_cmd| (infinite without the governor)."""
        if self.governor is None:
            return math.inf
        mdl = self.model
        f_normal = mdl.mt * mdl.g - mdl.m * mdl.l * math.cos(alpha) * alpha_dot**2
        per_omega = abs(mdl.mt * v + 2 * mdl.m * mdl.l * math.cos(alpha) * alpha_dot)
        allowed = self.governor.margin * self.governor.mu * max(f_normal, 0.0)
        return allowed / per_omega if per_omega > 0.0 else math.inf
