"""Dao, Huong & Thanh (2019, IJMERR 8(3) 486-487), section III: H-infinity heading control, a
Lyapunov tilt law, and a backstepping virtual input that removes the torque jump at the switch.

The law in the paper's order (equation numbers are the paper's; "R:" marks an equation the text
extraction lost and that is rebuilt here from the plant model, see `dao_2019_readings.md`):

Heading, H-infinity (section III.A)
  (12) R: J(alpha) theta'' + n = (D/2) [u1 + (d_R - d_L)],  u1 = (tau_R - tau_L)/R  (a force),
          n = m l sin(alpha) v omega + 2 dI sin(alpha) cos(alpha) alpha' omega  (the plant's coupling)
  (15)    u1 = (2 J(alpha)/D) theta_ref'' + (J(alpha)/J0) u1_bar + (2/D) n,  theta_e = theta - theta_ref
  (16)    theta_e'' = (D / 2 J0) (u1_bar + d)
  (17)    xi1' = A xi1 + B1 u1_bar + B2 d, y = H xi1;  xi1 = [theta_e, theta_e'], A = [[0,1],[0,0]],
          B1 = B2 = [0, D/(2 J0)]^T
  (18)    A^T P1 + P1 A + P1 (B2 B2^T / gamma^2 - B1 B1^T) P1 + H^T H <= 0,  P1 = P1^T > 0
  (19)    u1_bar = -B1^T P1 xi1
  (28)    the LMI form of (18) in X = P1^-1 (Schur complement); here (18) is solved as a Riccati
          equation with H^T H + margin * |H^T H| I, so that (18) holds with a strictly negative residual.

Tilt and position (section III.B); u is the axle acceleration x''
  (13, 14) R: the plant's forward and pitch rows: m11 x'' + m l c a'' - m l s (a'^2 + omega^2) = ts/R,
          m l c x'' + J_a a'' - dI s c omega^2 - m g l s = -k ts  (k = 1 with the motors' reaction on
          the body; the paper's model has k = 0)
  (29) R: ts = [(m11 - (m l c)^2/J_a) u + (m l c/J_a) Gamma - m l s (a'^2 + omega^2)] / (1/R + k m l c/J_a),
          Gamma = m g l s + dI s c omega^2: collocated feedback linearisation, x'' = u exactly
  (30) R: a'' = phi(a, a', omega) - beta(a) u     (k = 0: a'' = (g sin a - u cos a)/l_e, l_e = J_a/(m l))
  (31) R: x_e'' = u - x_d''
  (35)    u = [phi + (k1 a + k2 a')/l_e] / beta   (k = 0, omega = 0: u = (k1 a + k2 a' + g sin a)/cos a),
          so that l_e a'' = -k1 a - k2 a': (a, a') reach the switching set |a| <= delta1, |a'| <= delta2
  (36)    xi' = F xi + G u3 + K x_d'',  u3' = z;  xi = [a, a', x_e, x_e'] (the linearisation of (30)-(31))
          u_bar = -G^T P2 xi, with P2 from the Riccati inequality of (18) for (F, G, K, C, gamma_x)
  (37)    z = -kappa (u3 - u_bar) - (dV2/dxi) G + (du_bar/dxi)(F xi + G u3),  V2 = xi^T P2 xi / 2,
          u3 starting at the switch from the value (35) has there: the applied u is continuous.

Why these reconstructions: (12)-(14) are the Li/Yang/Fan model the paper cites ([3]), which is the
plant's (docs/plant-model.md, E1-E3) with k = 0; (16)'s surviving form (D/2J)(u + d) fixes u1 as a force
and J as the yaw inertia. (29) must turn (13)-(14) into a double integrator (31) and a pendulum (30)
driven by u for (35)'s printed form (k1, k2, g sin, / cos) to cancel gravity: that is Spong's
collocated linearisation. (36)'s u3 appears twice with z as the new input, and (37)'s surviving
symbols (V2, u3 - u_bar, G, F xi + G u3) are exactly the integrator-backstepping step of Krstic
et al. ([9]), with u_bar the H-infinity law whose storage function is V2 ("u from (35)" is read as
u3's value at the switch: the only way (35) enters a law whose V2 is the H-infinity one). The
coupling terms n, omega^2 are the plant's and are cancelled rather than left as disturbances;
Reference carries no acceleration, so theta_ref'' = 0 and, without a plan, x_d'' = 0.

This project's extension, not the paper's (off unless `plan=True`): `LeanPlan`, a trajectory x_d(t)
planned at the switch with its acceleration bounded through the lean it needs, with that lean and
x_d'' fed forward, so that (36)-(37) act on the tracking error xi - xi_d (docs/papers.md, "The
lean-bounded reference"). The paper allows it: x_e = x - x_d, (36)'s x_d'' input, Assumption 2.

This project's extension, not the paper's (off unless `estimate=True`): `PitchEstimator`, least
squares on the integral of the pitch row (13)-(14) through phase 1 for the body mass and pitch
inertia; at the switch the law adopts them (certainty equivalence: (36)'s design, the plan and (29)
on the estimated model). The structure stays the paper's; only the model numbers it uses change
(docs/papers.md, "Estimating the pendulum").

The switch is latched: once (a, a') enters the set, the linear design holds. Tilt is positive with
the centre of mass ahead of the axle, x forward, heading counter-clockwise, as the plant's.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
from scipy.interpolate import PPoly
from scipy.linalg import solve_continuous_are

from controllers.laws.linear_model import DEFAULTS
from controllers.reference import Reference


def riccati_residual(
    A: np.ndarray, B1: np.ndarray, B2: np.ndarray, H: np.ndarray, gamma: float, P: np.ndarray
) -> np.ndarray:
    """Left-hand side of (18): negative semidefinite for a P1 that meets the H-infinity bound gamma."""
    return A.T @ P + P @ A + P @ (B2 @ B2.T / gamma**2 - B1 @ B1.T) @ P + H.T @ H


def hinf_riccati(
    A: np.ndarray, B1: np.ndarray, B2: np.ndarray, H: np.ndarray, gamma: float, margin: float = 1e-3
) -> np.ndarray:
    """P = P^T > 0 satisfying (18) strictly: the stabilising solution of its Riccati equation with
    H^T H raised by margin * |H^T H| * I. Raises if gamma is below what the plant allows."""
    Q = H.T @ H
    Q = Q + margin * np.linalg.norm(Q, 2) * np.eye(len(Q))
    try:
        # A^T P + P A - P [B1 B2] diag(1, -gamma^2)^-1 [B1 B2]^T P + Q = 0 is (18) with equality
        P = solve_continuous_are(A, np.hstack([B1, B2]), Q, np.diag([1.0] * B1.shape[1] + [-(gamma**2)] * B2.shape[1]))
    except (np.linalg.LinAlgError, ValueError) as e:
        raise ValueError(f"no H-infinity state feedback for gamma = {gamma}: {e}") from None
    P = 0.5 * (P + P.T)
    if np.min(np.linalg.eigvalsh(P)) <= 0 or np.max(np.linalg.eigvals(A - B1 @ B1.T @ P).real) >= 0:
        raise ValueError(f"gamma = {gamma} is too small: the Riccati solution is not a stabilising P > 0")
    return P


@dataclass(frozen=True)
class Model:
    """The plant quantities the law uses, from FMU parameter names (m: body, Mc: chassis, w: wheel)."""

    m: float  # pendulum (body) mass
    l: float  # axle to its centre of mass
    J_a: float  # pendulum pitch inertia about the axle, I_body_pitch + m l^2
    dI: float  # I_body_roll + m l^2 - I_body_yaw: tilt dependence of the yaw inertia
    m11: float  # forward inertia: m + Mc + 2 Mw + 2 Iw / R^2
    J0: float  # yaw inertia upright: I_body_yaw + I_chassis_yaw + 2 Kw + 2 (Mw + Iw/R^2) (D/2)^2
    R: float  # wheel radius
    D: float  # track
    g: float
    k: float  # 1: the motors' reaction torque acts on the body pitch; 0: the paper's model

    @classmethod
    def from_params(cls, params: Mapping[str, float | bool] | None) -> Model:
        p = {**DEFAULTS, **(params or {})}
        m, l, R, D = p["m_body"], p["l_com"], p["r_wheel"], p["track"]
        return cls(
            m=m,
            l=l,
            J_a=p["I_body_pitch"] + m * l**2,
            dI=p["I_body_roll"] + m * l**2 - p["I_body_yaw"],
            m11=m + p["m_chassis"] + 2 * p["m_wheel"] + 2 * p["I_wheel"] / R**2,
            J0=p["I_body_yaw"]
            + p["I_chassis_yaw"]
            + 2 * p["I_wheel_diam"]
            + 2 * (p["m_wheel"] + p["I_wheel"] / R**2) * (D / 2) ** 2,
            R=R,
            D=D,
            g=p["g"],
            k=1.0 if p["reaction_torque"] else 0.0,
        )

    @property
    def l_e(self) -> float:
        """Length of the equivalent point-mass pendulum, J_a / (m l): the paper's l for a point mass."""
        return self.J_a / (self.m * self.l)

    def yaw_inertia(self, alpha: float) -> float:
        return self.J0 + self.dI * math.sin(alpha) ** 2

    def feedback_linearisation(self, alpha: float, alpha_dot: float, omega: float) -> tuple[float, float, float, float]:
        """(mu, nu, rho, Gamma) of (29): ts = (mu u + nu) / rho gives x'' = u."""
        s, c = math.sin(alpha), math.cos(alpha)
        mlc = self.m * self.l * c
        gamma_ = self.m * self.g * self.l * s + self.dI * s * c * omega**2
        mu = self.m11 - mlc**2 / self.J_a
        nu = mlc / self.J_a * gamma_ - self.m * self.l * s * (alpha_dot**2 + omega**2)
        rho = 1.0 / self.R + self.k * mlc / self.J_a
        return mu, nu, rho, gamma_

    def tilt_dynamics(self, alpha: float, alpha_dot: float, omega: float) -> tuple[float, float]:
        """(phi, beta) of (30): alpha'' = phi - beta u once (29) makes x'' = u."""
        mu, nu, rho, gamma_ = self.feedback_linearisation(alpha, alpha_dot, omega)
        phi = (gamma_ - self.k * nu / rho) / self.J_a
        beta = (self.m * self.l * math.cos(alpha) + self.k * mu / rho) / self.J_a
        return phi, beta

    def linear_xi(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(F, G, K) of (36) for xi = [alpha, alpha', x_e, x_e'], input u, disturbance x_d''."""
        mu, _, rho, _ = self.feedback_linearisation(0.0, 0.0, 0.0)
        phi_a = (
            self.m * self.g * self.l - self.k * self.m * self.l / self.J_a * self.m * self.g * self.l / rho
        ) / self.J_a
        beta0 = (self.m * self.l + self.k * mu / rho) / self.J_a
        F = np.array([[0.0, 1.0, 0.0, 0.0], [phi_a, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0]])
        G = np.array([[0.0], [-beta0], [0.0], [1.0]])
        K = np.array([[0.0], [0.0], [0.0], [-1.0]])
        return F, G, K

    def lean_per_acceleration(self) -> float:
        """Steady tilt [rad] per m/s^2 of axle acceleration, -G[1] / F[1, 0] of (36): (m l + k R m11) / (m g l).
        It sets how much lean the position loop costs: 1/g on the paper's model, but with the motors'
        reaction on the pendulum the wheels' inertia (k R m11) adds to it, inversely with the pendulum mass."""
        F, G, _ = self.linear_xi()
        return float(-G[1, 0] / F[1, 0])


def hermite(start: np.ndarray, end: np.ndarray, T: float) -> np.ndarray:
    """Coefficients (in t, highest power first, as PPoly holds them) of the degree-(2n - 1) polynomial
    on [0, T] whose value and first n - 1 derivatives are `start` at 0 and `end` at T."""
    n = len(start)
    M = np.zeros((2 * n, 2 * n))
    for k in range(n):  # d^k/dt^k of t^j at t = 0 and at t = T
        M[k, k] = math.factorial(k)
        for j in range(k, 2 * n):
            M[n + k, j] = math.perm(j, k) * T ** (j - k)
    return np.linalg.solve(M, np.concatenate([start, end]))[::-1]


def bang_bang(first: np.ndarray, levels: tuple[float, ...], holds: tuple[float, ...], ramp: float) -> PPoly:
    """A C2 smoothed bang-bang: from (value, rate, rate of rate) `first` quintic ramps through each
    of `levels` (held for `holds`) and to 0 at the end; a ramp is `ramp` long, 2 ramp through zero."""
    ends = [np.array([lv, 0.0, 0.0]) for lv in (*levels, 0.0)]
    pieces = [(ramp, hermite(first, ends[0], ramp))]
    for i, hold in enumerate(holds):
        pieces.append((hold, np.r_[np.zeros(5), levels[i]]))
        d = ramp if ends[i + 1][0] == 0.0 else 2 * ramp
        pieces.append((d, hermite(ends[i], ends[i + 1], d)))
    pieces = [(d, c) for d, c in pieces if d > 1e-12]
    return PPoly(np.column_stack([c for _, c in pieces]), np.r_[0.0, np.cumsum([d for d, _ in pieces])])


def rest_state(acc: PPoly, y0: float, y1: float) -> tuple[float, float]:
    """(y, y') at the end of acc, from y(0) = y0, y'(0) = y1."""
    T = float(acc.x[-1])
    return y0 + y1 * T + float(acc.antiderivative(2)(T)), y1 + float(acc.antiderivative(1)(T))


def _two_lobes(first: np.ndarray, peak: float, ramp: float, y0: float, y1: float) -> tuple[PPoly, float] | None:
    """Levels (peak, -peak): the plateaus add peak (t_a - t_b) to the end velocity, so t_b follows
    from t_a, and the end position is then a quadratic in t_a; None if no t_a, t_b >= 0 rests at 0."""
    v_ramps = rest_state(bang_bang(first, (peak, -peak), (0.0, 0.0), ramp), y0, y1)[1]
    t0 = max(0.0, -v_ramps / peak)
    if t0 + v_ramps / peak < -1e-12:
        return None

    def plan(t_a: float) -> PPoly:
        return bang_bang(first, (peak, -peak), (t_a, max(0.0, t_a + v_ramps / peak)), ramp)

    quad = np.polyfit([t0, t0 + 1.0, t0 + 2.0], [rest_state(plan(t), y0, y1)[0] for t in (t0, t0 + 1.0, t0 + 2.0)], 2)
    roots = sorted(r.real for r in np.roots(quad) if abs(r.imag) < 1e-9 and r.real >= t0 - 1e-9)
    return (plan(max(roots[0], t0)), peak) if roots else None


@dataclass(frozen=True)
class LeanPlan:
    """This project's extension to Dao et al. (docs/papers.md, "The lean-bounded reference"): a planned
    x_d(t) with the lean it needs fed forward, so that (36)-(37) only take out the tracking error.

    Planned in the flat output y = x_e + alpha / b of the linearised (36) (a = F[1, 0], b = -G[1, 0]):
    y'' = alpha / lean, so alpha_d = lean y_d'', x_d = y_d - alpha_d / b and x_d'' = y_d'' - y_d'''' / a
    make [alpha_d, alpha_d', x_d, x_d'] an exact trajectory of (36) with input x_d''. y_d'' is
    `bang_bang` with |peak| <= max_lean / lean and the plateaus that bring y_d to rest at 0; C2, so
    x_d'' and with it the torque stay continuous. The x_d'' fed forward is the model's (30) solved for
    u along alpha_d (y_d'' - y_d'''' / a to first order): at 0.6 rad the linear one is 4 % off.
    Time counts from the plan's start; after T the plan is 0."""

    acc: PPoly  # y_d'' on [0, T]
    y0: float  # y_d(0)
    y1: float  # y_d'(0)
    lean: float  # rad per m/s^2, b / a: Model.lean_per_acceleration
    a: float  # F[1, 0] of (36) [1/s^2]
    peak: float  # the plateaus' y_d'' [m/s^2], signed
    model: Model

    @property
    def T(self) -> float:
        return float(self.acc.x[-1])

    @classmethod
    def from_state(cls, xi: np.ndarray, u: float, model: Model, max_lean: float, ramp: float) -> LeanPlan | None:
        """Plan from xi = [alpha, alpha', x_e, x_e'] (x_e off the scenario's reference) and the applied
        u, so that the plan starts on the state: no tracking error, x_d''(0) = u. The largest |peak|
        (down from the bound in steps of 20 %) for which both plateaus exist, the faster direction
        of the two; None if even 1 % of the bound overshoots (the goal too close to need a plan)."""
        F, G, _ = model.linear_xi()
        a, b = float(F[1, 0]), float(-G[1, 0])
        lean = b / a
        alpha, alpha_dot, x_e, x_dot_e = (float(e) for e in xi)
        y0, y1 = x_e + alpha / b, x_dot_e + alpha_dot / b
        phi, beta = model.tilt_dynamics(alpha, alpha_dot, 0.0)
        first = np.array([alpha, alpha_dot, phi - beta * u]) / lean  # y'', y''', y'''' from alpha and its rates
        for top in max_lean / lean * 0.8 ** np.arange(21):
            plans = [p for p in (_two_lobes(first, top, ramp, y0, y1), _two_lobes(first, -top, ramp, y0, y1)) if p]
            if plans:
                acc, peak = min(plans, key=lambda p: p[0].x[-1])
                return cls(acc=acc, y0=y0, y1=y1, lean=lean, a=a, peak=float(peak), model=model)
        return None

    def derivatives(self, t: float) -> np.ndarray:
        """y_d and its first four time derivatives at t."""
        if t >= self.T:
            return np.zeros(5)
        t, pos = max(t, 0.0), self._position
        return np.array([self.y0 + self.y1 * t + pos(t), self.y1 + pos(t, 1), *(self.acc(t, k) for k in range(3))])

    @cached_property
    def _position(self) -> PPoly:
        return self.acc.antiderivative(2)

    def at(self, t: float) -> tuple[np.ndarray, float]:
        """(xi_d, u_d) at t: [alpha_d, alpha_d', x_d, x_d'] (x_d off the reference) and x_d''."""
        y, y1, y2, y3, y4 = self.derivatives(t)
        b = self.lean * self.a
        alpha_d, alpha_dot_d = self.lean * y2, self.lean * y3
        xi_d = np.array([alpha_d, alpha_dot_d, y - alpha_d / b, y1 - alpha_dot_d / b])
        phi, beta = self.model.tilt_dynamics(alpha_d, alpha_dot_d, 0.0)
        return xi_d, float((phi - self.lean * y4) / beta)


class PitchEstimator:
    """This project's extension to Dao et al. (docs/papers.md, "Estimating the pendulum"): the body
    mass m and pitch inertia about the axle J_a by least squares on the pitch row (13)-(14),
        m (l c x'' - g l s - l^2 s c omega^2) + J_a alpha'' = -k ts + (dI - m l^2) s c omega^2,
    linear in (m, J_a) (dI - m l^2 = I_body_roll - I_body_yaw is known), in its integral form over
    a sliding window of `window` samples, so that no signal is differentiated: with c x'' =
    d(c v)/dt + s alpha' v,
        m (l [c v] + l I(s alpha' v) - g l I(s) - l^2 I(s c w^2)) + J_a [alpha']
            = -k I(ts) + (dI - m l^2) I(s c w^2),
    [q] the change of q over the window, I(q) its integral (trapezoidal; ts held over each period,
    as the drives apply it). A Gaussian prior at the model's (m, J_a) with relative spread `spread`
    regularises it: on the paper's model (k = 0) the row is homogeneous and only J_a / m is in the
    data; the scale then comes from the prior."""

    def __init__(self, model: Model, window: int = 14, noise: float = 1.0, spread: float = 0.5) -> None:
        self.model, self.window, self.noise = model, window, noise
        self.theta0 = np.array([model.m, model.J_a])
        self.info0 = np.diag(1.0 / (spread * self.theta0) ** 2)
        self.info = self.info0.copy()
        self.rhs = self.info0 @ self.theta0
        self.history: list[np.ndarray] = []  # per sample: alpha', c v, then the running integrals
        self._last: tuple[float, float, float] | None = None  # s a' v, s, s c w^2 at the last sample
        self._sums = np.zeros(4)  # I(s a' v), I(s), I(s c w^2), I(ts)

    def update(self, alpha: float, alpha_dot: float, v: float, omega: float, ts: float, h: float) -> None:
        """One sample: the state now and the summed wheel torque ts applied over the last period."""
        mdl = self.model
        s, c = math.sin(alpha), math.cos(alpha)
        now = (s * alpha_dot * v, s, s * c * omega**2)
        if self._last is not None:
            self._sums += h * np.array([*(0.5 * (a + b) for a, b in zip(self._last, now)), ts])
        self._last = now
        self.history.append(np.array([alpha_dot, c * v, *self._sums]))
        if len(self.history) <= self.window:
            return
        old, new = self.history.pop(0), self.history[-1]
        d = new - old  # [alpha'], [c v], I(s a' v), I(s), I(s c w^2), I(ts)
        phi = np.array([mdl.l * (d[1] + d[2]) - mdl.g * mdl.l * d[3] - mdl.l**2 * d[4], d[0]])
        y = -mdl.k * d[5] + (mdl.dI - mdl.m * mdl.l**2) * d[4]
        w = 1.0 / (self.noise * self.window * h) ** 2  # the row's error: noise [N m] over the window
        self.info += w * np.outer(phi, phi)
        self.rhs += w * phi * y

    def estimate(self) -> np.ndarray:
        """(m, J_a) now, each held within a factor 2 of the model's. With k = 0 (the paper's model)
        the data fix only J_a / m: m stays the model's and J_a is its conditional estimate."""
        if self.model.k == 0.0:
            m = self.theta0[0]
            theta = np.array([m, (self.rhs[1] - self.info[1, 0] * m) / self.info[1, 1]])
        else:
            theta = np.linalg.solve(self.info, self.rhs)
        return np.clip(theta, 0.5 * self.theta0, 2.0 * self.theta0)

    def model_estimate(self) -> Model:
        """The law's model with m and J_a estimated (dI and m11 move with m)."""
        m, J_a = (float(e) for e in self.estimate())
        mdl = self.model
        return replace(mdl, m=m, J_a=J_a, dI=mdl.dI + (m - mdl.m) * mdl.l**2, m11=mdl.m11 + (m - mdl.m))


# Table V of the paper: its design choices (the gains u1 and u3 it lists are results, synthesised here).
GAMMA = 1.5
H_DIAG = (100.0, 1.0)
K1, K2 = 48.41, 39.27
C_DIAG = (0.1, 0.1, 1.2, 0.1)  # on xi = [alpha, alpha', x_e, x_e']
GAMMA_X = 100.0
KAPPA = 100.0
SWITCH_TILT, SWITCH_RATE = 0.3, 1.0  # rad, rad/s
# this project's LeanPlan (not the paper's): the planned lean's bound and the ramps' length
PLAN_LEAN, PLAN_RAMP = 0.6, 0.5  # rad, s
# this project's PitchEstimator (not the paper's): its window in control periods (70 ms at 200 Hz)
ESTIMATE_WINDOW = 14


class Dao:
    """Dao et al. 2019: heading by H-infinity (19); tilt by (35), then position and tilt by the
    H-infinity law u_bar reached through the backstepping integrator (36)-(37). No I/O."""

    name = "dao"

    def __init__(
        self,
        params: Mapping[str, float | bool] | None = None,
        period: float = 0.005,
        gamma: float = GAMMA,
        h_diag: tuple[float, float] = H_DIAG,
        k1: float = K1,
        k2: float = K2,
        c_diag: tuple[float, float, float, float] = C_DIAG,
        gamma_x: float = GAMMA_X,
        kappa: float = KAPPA,
        switch_tilt: float = SWITCH_TILT,
        switch_rate: float = SWITCH_RATE,
        margin: float = 1e-3,
        backstepping: bool = True,
        torque_limit: float = float("inf"),
        plan: bool = False,
        plan_lean: float = PLAN_LEAN,
        plan_ramp: float = PLAN_RAMP,
        estimate: bool = False,
        estimate_window: int = ESTIMATE_WINDOW,
    ) -> None:
        """`backstepping=False` is the naive variant the paper improves on: u jumps from (35) to u_bar.
        `plan=True` adds this project's LeanPlan at the switch: phase 2 tracks a reference planned to
        lean at most `plan_lean` rad, with its lean and x_d'' fed forward (docs/papers.md).
        `estimate=True` adds this project's PitchEstimator: through phase 1 it estimates the body mass
        and pitch inertia from the pitch row (window `estimate_window` periods); at the switch the
        law adopts them (certainty equivalence): (36)'s F, G, K, P2 and K_xi are synthesised again,
        and the plan and (29) use the estimated model."""
        self.model = mdl = Model.from_params(params)
        self.period = period
        self.k1, self.k2, self.kappa = k1, k2, kappa
        self.switch_tilt, self.switch_rate = switch_tilt, switch_rate
        self.backstepping = backstepping
        self.torque_limit = torque_limit
        self.plan, self.plan_lean, self.plan_ramp = plan, plan_lean, plan_ramp
        self.estimate, self.estimate_window = estimate, estimate_window
        self.model0, self.margin = mdl, margin

        # heading, (17)-(19)
        self.A = np.array([[0.0, 1.0], [0.0, 0.0]])
        self.B1 = np.array([[0.0], [mdl.D / (2 * mdl.J0)]])
        self.B2 = self.B1.copy()
        self.H = np.diag(h_diag)
        self.gamma = gamma
        self.P1 = hinf_riccati(self.A, self.B1, self.B2, self.H, gamma, margin)
        self.K_heading = (self.B1.T @ self.P1).ravel()  # u1_bar = -K_heading @ [theta_e, theta_e']

        # tilt and position, (36)
        self.C = np.diag(c_diag)
        self.gamma_x = gamma_x
        self._synthesise_xi(mdl)
        self.reset()

    def _synthesise_xi(self, mdl: Model) -> None:
        """(36)'s (F, G, K) from the model and P2, K_xi of its H-infinity design."""
        self.F, self.G, self.K = mdl.linear_xi()
        self.P2 = hinf_riccati(self.F, self.G, self.K, self.C, self.gamma_x, self.margin)
        self.K_xi = (self.G.T @ self.P2).ravel()  # u_bar = -K_xi @ xi

    def reset(self) -> None:
        """Back to the first phase (before the switch)."""
        self.phase = 1
        self.u3 = 0.0
        self.steps = 0
        self.switch_time = math.nan
        self.lean_plan: LeanPlan | None = None
        if self.model is not self.model0:
            self.model = self.model0
            self._synthesise_xi(self.model0)
        self.estimator = PitchEstimator(self.model0, window=self.estimate_window) if self.estimate else None
        self._ts_prev = 0.0
        self._internals: dict[str, float] = {}

    def closed_loop_matrix(self) -> np.ndarray:
        """The linearised phase-2 loop in [xi, u3]: (36) with z from (37)."""
        F, G, P2, Kx = self.F, self.G, self.P2, self.K_xi[None, :]
        # z = -kappa (u3 + Kx xi) - xi^T P2 G - Kx (F xi + G u3)
        z_xi = -self.kappa * Kx - (P2 @ G).T - Kx @ F
        z_u = -self.kappa - float(self.K_xi @ G[:, 0])
        return np.block([[F, G], [z_xi, np.array([[z_u]])]])

    def heading(
        self, alpha: float, alpha_dot: float, v: float, omega: float, theta_e: float, theta_dot_e: float
    ) -> float:
        """u1 of (15) (a force: (tau_R - tau_L)/R), with theta_ref'' = 0."""
        mdl = self.model
        u1_bar = -float(self.K_heading @ (theta_e, theta_dot_e))
        s, c = math.sin(alpha), math.cos(alpha)
        n = mdl.m * mdl.l * s * v * omega + 2 * mdl.dI * s * c * alpha_dot * omega
        self._internals.update(u1_bar=u1_bar)
        return mdl.yaw_inertia(alpha) / mdl.J0 * u1_bar + 2 / mdl.D * n

    def lyapunov_tilt(self, alpha: float, alpha_dot: float, omega: float) -> float:
        """u of (35): l_e alpha'' = -k1 alpha - k2 alpha' through (29)-(30)."""
        phi, beta = self.model.tilt_dynamics(alpha, alpha_dot, omega)
        return (phi + (self.k1 * alpha + self.k2 * alpha_dot) / self.model.l_e) / beta

    def control(self, x: np.ndarray, ref: Reference = Reference()) -> tuple[float, float]:
        """Torques (tau_L, tau_R) for the state x = [s, v, alpha, alpha_dot, theta, omega]."""
        s, v, alpha, alpha_dot, theta, omega = (float(e) for e in x)
        mdl, h = self.model, self.period
        xi = np.array([alpha, alpha_dot, s - ref.s, v - ref.v])
        if self.estimator is not None and self.phase == 1:
            self.estimator.update(alpha, alpha_dot, v, omega, self._ts_prev, h)
        u_lyap = self.lyapunov_tilt(alpha, alpha_dot, omega)
        if self.phase == 1 and abs(alpha) <= self.switch_tilt and abs(alpha_dot) <= self.switch_rate:
            self.phase, self.u3, self.switch_time = 2, u_lyap, self.steps * h
            if self.estimator is not None:  # certainty equivalence: phase 2 on the estimated model
                self.model = mdl = self.estimator.model_estimate()
                self._synthesise_xi(mdl)
                u_lyap = self.u3 = self.lyapunov_tilt(alpha, alpha_dot, omega)
            if self.plan:  # from the state and the u applied now: no tracking error, no jump in u
                self.lean_plan = LeanPlan.from_state(xi, u_lyap, mdl, self.plan_lean, self.plan_ramp)
        # the planned reference (zero without a plan): (36)-(37) act on the error e = xi - xi_d
        t_plan = self.steps * h - self.switch_time
        xi_d, u_d = self.lean_plan.at(t_plan) if self.lean_plan else (np.zeros(4), 0.0)
        e = xi - xi_d
        u_bar = u_d - float(self.K_xi @ e)
        z = 0.0
        if self.phase == 1:
            u = u_lyap
        elif self.backstepping:
            u = self.u3
            # (37) on the error, for u3 - u_d, advanced exactly over the period with e held:
            # (u3 - u_d)' = -lam (u3 - u_d) + w; u_d's own change is fed forward
            Kx = self.K_xi
            lam = self.kappa + float(Kx @ self.G[:, 0])
            w = self.kappa * (u_bar - u_d) - float(e @ self.P2 @ self.G[:, 0]) - float(Kx @ self.F @ e)
            u_d_next = self.lean_plan.at(t_plan + h)[1] if self.lean_plan else 0.0
            z = w - lam * (u - u_d) + (u_d_next - u_d) / h
            decay = math.exp(-lam * h)
            self.u3 = u_d_next + (u - u_d) * decay + w * (-math.expm1(-lam * h) / lam if lam != 0 else h)
        else:
            u = u_bar
        mu, nu, rho, _ = mdl.feedback_linearisation(alpha, alpha_dot, omega)
        ts = (mu * u + nu) / rho  # (29)

        theta_e, theta_dot_e = theta - ref.theta, omega - ref.omega
        diff = mdl.R * self.heading(alpha, alpha_dot, v, omega, theta_e, theta_dot_e)
        lim = self.torque_limit
        ts = min(max(ts, -2 * lim), 2 * lim)  # balance first, heading from what is left
        head = 2 * lim - abs(ts)
        diff = min(max(diff, -head), head)
        self.steps += 1
        self._ts_prev = ts
        self._internals.update(
            m_model=mdl.m,
            J_a_model=mdl.J_a,
            phase=float(self.phase),
            switch_time=self.switch_time,
            u=u,
            u_lyap=u_lyap,
            u_bar=u_bar,
            u3=self.u3,
            z=z,
            theta_e=theta_e,
            theta_dot_e=theta_dot_e,
            alpha=alpha,
            alpha_dot=alpha_dot,
            x_e=e[2],
            x_dot_e=e[3],
            alpha_d=float(xi_d[0]),
            x_d=float(xi_d[2]),
            u_d=u_d,
            plan_T=self.lean_plan.T if self.lean_plan else math.nan,
            k_heading_theta=float(self.K_heading[0]),
            k_heading_theta_dot=float(self.K_heading[1]),
            tau_sum=ts,
            tau_diff=diff,
        )
        return 0.5 * (ts - diff), 0.5 * (ts + diff)

    def internals(self) -> dict[str, float]:
        """The last step's working: H-infinity heading gains, errors, virtual input, phase (1 or 2)."""
        return dict(self._internals)
