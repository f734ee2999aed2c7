"""Independent reference model of the two-wheeled inverted pendulum (WIP) plant.

This module re-derives the plant dynamics from first principles with sympy so
that tests can check the FMU (``fmu/src/model.c``) against something that does
not share its equations.  It was written without reading the C model and
without copying the equations of the design note the plant was written from
(``docs/plant-model.md`` states them as the C model implements them); the test
file compares the two.

Derivation
----------
Generalised coordinates ``q = [X, Y, theta, alpha, phi_L, phi_R, Z]``: world
position of the axle midpoint (east, north), heading (CCW+), tilt from vertical
(centre of mass ahead of the axle positive), absolute spin angle of each wheel
about the axle (positive rolls forward), and a seventh auxiliary coordinate, the
axle height ``Z``.  ``Z`` is held by the holonomic constraint ``Z' = 0``; it is
there only so that the total normal ground force appears as a Lagrange
multiplier and enters the slip equations consistently.

Frames: heading ``e_x = (cos th, sin th, 0)``, ``e_y = (-sin th, cos th, 0)``,
``e_z`` up.  Body orientation ``R = Rz(theta) Ry(alpha)``, so the body axis is
``R e_z = sin(alpha) e_x + cos(alpha) e_z`` and the body angular velocity in
body axes, ``vee(R^T R')``, is ``[-theta' sin a, a', theta' cos a]``.

Bodies and kinetic energy ``T``:

* body: mass ``m`` at ``O + l R e_z``, principal inertias ``I1, I2, I3`` (roll,
  pitch, yaw, body axes) about its centre of mass;
* chassis: mass ``Mc`` at ``O``, yaw inertia ``Ic``, does not tilt;
* wheels: mass ``Mw`` at ``O +- b e_y`` (left +, ``b = track/2``), angular
  velocity ``theta' e_z + phi' e_y``, axisymmetric inertia ``Iw`` about the axle
  and ``Kw`` about any diameter.

Potential ``V = m g (Z + l cos alpha) + (Mc + 2 Mw) g Z``.

Lagrange's equations ``M(q) q'' + C(q, q') + dV/dq = Q + A(q)^T lambda`` are
formed symbolically from ``T`` (``M`` its Hessian in ``q'``,
``C = d(dT/dq')/dq q' - dT/dq``).  The constraint rows ``A q' = 0`` are written
from the velocity of each wheel's material contact point
``c_w' + w_w x (-r e_z)``, so that every multiplier is a physical ground force:

* ``e_y . O' = 0``                 (no lateral slip)  -> ``F_lat`` (left +, both wheels);
* ``e_x . contact velocity L = 0``  (rolling, left)   -> ``F_long_L`` (forward traction);
* ``e_x . contact velocity R = 0``  (rolling, right)  -> ``F_long_R``;
* ``Z' = 0``                                          -> ``F_normal`` (total, up).

The rolling rows are ``r phi_L' = v - b theta'`` and ``r phi_R' = v + b theta'``
with ``v = X' cos th + Y' sin th``.  Generalised forces ``Q`` come from the
virtual work, each written from the geometry (``d`` = virtual displacement):

* motors: ``tau_i (d phi_i - k d alpha)``, ``k = 1`` when ``reaction_torque``
  is true, 0 for the seed papers' idealisation;
* bearings: ``-b_bearing (phi_i' - alpha') (d phi_i - d alpha)``, reaction always
  on the body;
* ``F_dist_L``, ``F_dist_R`` along ``e_x`` at the wheel hubs ``O +- b e_y``;
  ``tau_dist_pitch`` on ``d alpha``; ``F_dist_lat`` along ``e_y`` at ``O``;
* slip mode only: the lateral row is dropped and the ground applies
  ``F_y = -mu_kinetic F_normal slip_dir`` along ``e_y`` at the contacts.  As
  ``F_normal`` is the multiplier of ``Z' = 0`` this is one more linear term in
  the same linear system, solved exactly (no iteration).

At run time the velocities ``q'`` are built from the heading-frame state, and
the linear system ``[[M, -A^T], [A, 0]] [q''; lambda] = [Q - C - dV/dq; -A' q']``
is solved numerically, with ``M``, ``A``, ``A' q'`` and the right-hand side
lambdified once (cached).

The linearisation uses the reduced (Maggi/Kane) form of the same equations:
``q' = S(q) u`` with ``u = [v, omega, alpha']`` spanning the null space of the
stick constraints (checked symbolically), ``S^T M S u' = S^T (Q - C - dV/dq -
M S' u)``; its Jacobian at upright rest is taken symbolically.  The IMU
outputs differentiate the symbolic world position ``O + h R e_z`` twice in time.

Comparison with the design note (``python tests/test_reference_model.py``)
-------------------------------------------------------------------------
The note's stick equations E1-E3, ``F_lat``, ``F_normal``, the slip 4x4
system, the gyro and accelerometer formulas, the stick energy, the skew
symmetry of ``M1' - 2 V1`` and the claim that the 4-coordinate (Li & Zhang)
multiplier is ``F_lat + (2 Iw/r^2) v omega`` agree with this model to
rounding error.  Differences:

* the yaw gain: ``omega' = (b/r)/Ith (tau_R - tau_L)`` with ``b = track/2``
  gives ``Ith = 1.1`` and ``0.909`` for the Li & Zhang parameters; the
  note's ``Ith = 4.4``, ``0.4545`` used ``b = track``;
* the slip energy has, besides ``1/2 mt v_lat^2``, the cross term
  ``m l sin(alpha) v_lat omega``;
* the note has no bearing friction: it enters as ``tau_i -> tau_i -
  b_bearing phi_rel_i`` in E1 and E2 and ``+ b_bearing (phi_rel_L +
  phi_rel_R)`` on the right of E3 whatever ``reaction_torque`` is.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np
import sympy as sp

PARAMS_DEFAULT: dict[str, float | bool] = {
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
    "mu_static": 0.8,
    "mu_kinetic": 0.7,
    "b_bearing": 0.0,
    "reaction_torque": True,
}

STATE_KEYS = ("theta", "alpha", "v", "v_lat", "omega", "alpha_dot")
INPUT_KEYS = ("tau_L", "tau_R", "F_dist_L", "F_dist_R", "tau_dist_pitch", "F_dist_lat")
#: State order of :func:`linearisation`.
LIN_STATE = ("alpha", "v", "omega", "alpha_dot")
#: State order of :func:`linearisation_full` (its inputs are :data:`INPUT_KEYS`).
LIN_STATE_FULL = ("x", "y", "theta", "alpha", "v", "omega", "alpha_dot")

Contact = Literal["stick", "slip"]


@dataclass(frozen=True)
class _Model:
    """Lambdified pieces of the constrained Lagrangian model."""

    mass: Callable[..., np.ndarray]  # (params, q) -> M, 7x7
    constraints: Callable[..., np.ndarray]  # (params, q) -> A, 4x7 rows [lat, L, R, Z]
    constraint_bias: Callable[..., np.ndarray]  # (params, q, qd) -> A' q', 4
    rhs: Callable[..., np.ndarray]  # (params, q, qd, u) -> Q - C - dV/dq, 7 (no friction)
    lateral: Callable[..., np.ndarray]  # (q) -> generalised direction of a lateral ground force, 7
    kinetic: Callable[..., float]  # (params, q, qd) -> T
    lin: Callable[..., np.ndarray]  # params -> [A_u | B_u]: d(u')/d[alpha, v, omega, alpha', inputs]
    imu: Callable[..., np.ndarray]  # (params, heading-frame state and rates, h) -> [gyro, acc]


_P = {name: sp.Symbol(name, real=True) for name in PARAMS_DEFAULT}
_Q = sp.symbols("X Y theta alpha phi_L phi_R Z", real=True)
_QD = sp.symbols("Xd Yd thetad alphad phid_L phid_R Zd", real=True)
_U = sp.symbols(" ".join(INPUT_KEYS), real=True)


def _rot_z(angle: sp.Expr) -> sp.Matrix:
    c, s = sp.cos(angle), sp.sin(angle)
    return sp.Matrix([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _rot_y(angle: sp.Expr) -> sp.Matrix:
    c, s = sp.cos(angle), sp.sin(angle)
    return sp.Matrix([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _vee(skew: sp.Matrix) -> sp.Matrix:
    return sp.Matrix([skew[2, 1], skew[0, 2], skew[1, 0]])


def _derive() -> _Model:
    """Do the symbolic derivation (slow, a few seconds) and lambdify it."""
    p = _P
    m, l, g = p["m_body"], p["l_com"], p["g"]
    inertia_body = sp.diag(p["I_body_roll"], p["I_body_pitch"], p["I_body_yaw"])
    mc, ic = p["m_chassis"], p["I_chassis_yaw"]
    mw, iw, kw, r = p["m_wheel"], p["I_wheel"], p["I_wheel_diam"], p["r_wheel"]
    b = p["track"] / 2
    k = p["reaction_torque"]
    q, qd = sp.Matrix(_Q), sp.Matrix(_QD)
    x, y, th, al, _, _, z = _Q
    tau_l, tau_r, f_dl, f_dr, tau_dp, f_dlat = _U

    def rate(expr: sp.Matrix) -> sp.Matrix:
        return sum((expr.diff(qi) * qdi for qi, qdi in zip(q, qd)), sp.zeros(*expr.shape))

    ex = sp.Matrix([sp.cos(th), sp.sin(th), 0])
    ey = sp.Matrix([-sp.sin(th), sp.cos(th), 0])
    ez = sp.Matrix([0, 0, 1])
    axle = sp.Matrix([x, y, z])
    rot = _rot_z(th) * _rot_y(al)
    w_body = sp.simplify(_vee(rot.T * rate(rot)))  # body axes
    com = axle + l * rot * ez
    hub = {"L": axle + b * ey, "R": axle - b * ey}
    spin_rate = {"L": qd[4], "R": qd[5]}
    w_wheel = {s: qd[2] * ez + spin_rate[s] * ey for s in "LR"}
    wheel_inertia = iw * ey * ey.T + kw * (sp.eye(3) - ey * ey.T)

    kinetic = (
        m * rate(com).dot(rate(com)) / 2
        + (w_body.T * inertia_body * w_body)[0] / 2
        + mc * rate(axle).dot(rate(axle)) / 2
        + ic * qd[2] ** 2 / 2
    )
    for s in "LR":
        kinetic += mw * rate(hub[s]).dot(rate(hub[s])) / 2
        kinetic += (w_wheel[s].T * wheel_inertia * w_wheel[s])[0] / 2
    kinetic = sp.simplify(sp.expand(kinetic))
    potential = m * g * (z + l * sp.cos(al)) + (mc + 2 * mw) * g * z

    momentum = sp.Matrix([kinetic]).jacobian(qd).T
    mass = sp.simplify(momentum.jacobian(qd))
    coriolis = momentum.jacobian(q) * qd - sp.Matrix([kinetic]).jacobian(q).T
    gravity = sp.Matrix([potential]).jacobian(q).T

    # Constraint rows from the material velocity of each contact point.
    contact_vel = {s: rate(hub[s]) + w_wheel[s].cross(-r * ez) for s in "LR"}
    rows = [
        ey.dot(rate(axle)),
        ex.dot(contact_vel["L"]),
        ex.dot(contact_vel["R"]),
        qd[6],
    ]
    constraints = sp.simplify(sp.Matrix(rows).jacobian(qd))
    constraint_bias = sp.simplify((constraints * qd).jacobian(q) * qd)

    # Generalised forces from virtual work.
    dq = sp.Matrix(sp.symbols("dX dY dtheta dalpha dphi_L dphi_R dZ", real=True))

    def disp(point: sp.Matrix) -> sp.Matrix:
        return point.jacobian(q) * dq

    work = tau_dp * dq[3] + f_dlat * ey.dot(disp(axle))
    for s, tau, f_d, i in (("L", tau_l, f_dl, 4), ("R", tau_r, f_dr, 5)):
        work += tau * (dq[i] - k * dq[3])
        work += -p["b_bearing"] * (qd[i] - qd[3]) * (dq[i] - dq[3])
        work += f_d * ex.dot(disp(hub[s]))
    forces = sp.Matrix([work]).jacobian(dq).T
    lateral = sp.Matrix([ey.dot(disp(axle))]).jacobian(dq).T
    rhs = forces - coriolis - gravity

    # Reduced stick dynamics for the linearisation: q' = S(q) u.
    u_sym = sp.Matrix(sp.symbols("v omega alpha_dot", real=True))
    v_s, om_s, ad_s = u_sym
    basis = sp.Matrix(
        [
            v_s * sp.cos(th),
            v_s * sp.sin(th),
            om_s,
            ad_s,
            (v_s - b * om_s) / r,
            (v_s + b * om_s) / r,
            0,
        ]
    )
    if sp.simplify(constraints * basis) != sp.zeros(4, 1):
        raise AssertionError("S(q) u does not satisfy the stick constraints")
    s_mat = basis.jacobian(u_sym)
    on_basis = dict(zip(_QD, basis))
    basis_rate = basis.jacobian(q) * basis  # S' u, u held fixed
    mass_red = s_mat.T * mass * s_mat
    force_red = s_mat.T * (rhs.subs(on_basis) - mass * basis_rate)
    lin_vars = sp.Matrix([al, v_s, om_s, ad_s, *_U])
    rest = {al: 0, th: 0, v_s: 0, om_s: 0, ad_s: 0, **{s: 0 for s in _U}}
    jac = force_red.jacobian(lin_vars).subs(rest)
    lin = sp.simplify(mass_red.subs(rest).LUsolve(jac))

    # IMU: a point at h on the body axis; heading-frame speeds as functions of t.
    t, h = sp.symbols("t h", real=True)
    th_t, al_t, v_t, vl_t = (sp.Function(n)(t) for n in ("th", "al", "v", "vl"))
    rot_t = _rot_z(th_t) * _rot_y(al_t)
    point_vel = sp.Matrix([v_t * sp.cos(th_t) - vl_t * sp.sin(th_t), v_t * sp.sin(th_t) + vl_t * sp.cos(th_t), 0]) + (
        h * rot_t * ez
    ).diff(t)
    specific_force = rot_t.T * (point_vel.diff(t) + g * ez)
    gyro = _vee(rot_t.T * rot_t.diff(t))
    imu_syms = sp.symbols("theta alpha v v_lat omega alpha_dot v_dot v_lat_dot omega_dot alpha_ddot", real=True)
    derivs = [
        (th_t.diff(t, 2), imu_syms[8]),
        (al_t.diff(t, 2), imu_syms[9]),
        (th_t.diff(t), imu_syms[4]),
        (al_t.diff(t), imu_syms[5]),
        (v_t.diff(t), imu_syms[6]),
        (vl_t.diff(t), imu_syms[7]),
        (th_t, imu_syms[0]),
        (al_t, imu_syms[1]),
        (v_t, imu_syms[2]),
        (vl_t, imu_syms[3]),
    ]
    imu = sp.simplify(sp.Matrix([gyro, specific_force]).subs(derivs))

    par = list(_P.values())
    return _Model(
        mass=sp.lambdify([par, _Q], mass, "numpy"),
        constraints=sp.lambdify([par, _Q], constraints, "numpy"),
        constraint_bias=sp.lambdify([par, _Q, _QD], constraint_bias, "numpy"),
        rhs=sp.lambdify([par, _Q, _QD, _U], rhs, "numpy"),
        lateral=sp.lambdify([_Q], lateral, "numpy"),
        kinetic=sp.lambdify([par, _Q, _QD], kinetic, "numpy"),
        lin=sp.lambdify([par], lin, "numpy"),
        imu=sp.lambdify([par, imu_syms, h], imu, "numpy"),
    )


@functools.cache
def _model() -> _Model:
    return _derive()


def _resolve(params: Mapping[str, float | bool]) -> tuple[dict[str, float], list[float]]:
    """Parameters merged over the defaults, as a dict and in lambdify order."""
    unknown = set(params) - set(PARAMS_DEFAULT)
    if unknown:
        raise KeyError(f"unknown parameters: {sorted(unknown)}")
    merged = {name: float(value) for name, value in {**PARAMS_DEFAULT, **params}.items()}
    return merged, list(merged.values())


def _coordinates(par: Mapping[str, float], state: Mapping[str, float]) -> tuple[list[float], list[float]]:
    """q and q' (wheel rates from the rolling constraints) from a heading-frame state."""
    r, b = par["r_wheel"], par["track"] / 2
    th, al = float(state["theta"]), float(state["alpha"])
    v, v_lat = float(state["v"]), float(state.get("v_lat", 0.0))
    om, ad = float(state["omega"]), float(state["alpha_dot"])
    q = [0.0, 0.0, th, al, 0.0, 0.0, 0.0]
    qd = [
        v * np.cos(th) - v_lat * np.sin(th),
        v * np.sin(th) + v_lat * np.cos(th),
        om,
        ad,
        (v - b * om) / r,
        (v + b * om) / r,
        0.0,
    ]
    return q, qd


def accelerations(
    params: Mapping[str, float | bool],
    state: Mapping[str, float],
    inputs: Mapping[str, float],
    contact: Contact = "stick",
    slip_dir: float = 0.0,
) -> dict[str, float]:
    """Accelerations and ground forces of the WIP at one instant.

    ``params``: FMU parameter names, missing ones from :data:`PARAMS_DEFAULT`
    (``mu_static`` is not used here: deciding when to slip is the caller's).
    ``state``: keys of :data:`STATE_KEYS` (``v_lat`` defaults to 0; in stick
    mode it should be 0, the constraint then keeps ``v_lat_dot = 0``; other
    keys such as ``x``, ``y`` are ignored).  ``inputs``: keys of
    :data:`INPUT_KEYS`, missing ones are 0.  ``contact="slip"`` drops the
    lateral constraint and applies ``F_y = -mu_kinetic F_normal slip_dir``
    (``slip_dir = 0``: frictionless).

    Returns ``v_dot``, ``v_lat_dot`` (time derivatives of the heading-frame
    speeds ``v = X' cos th + Y' sin th``, ``v_lat = -X' sin th + Y' cos th``),
    ``omega_dot``, ``alpha_ddot``, ``x_dot``, ``y_dot`` (world),
    ``phi_dot_L``, ``phi_dot_R`` (wheel rate relative to the body,
    ``phi' - alpha'``), ``F_lat`` (total lateral ground force, left +),
    ``F_normal`` (total normal ground force), ``F_long_L``, ``F_long_R``
    (longitudinal ground traction on each wheel, forward +: the multipliers of
    the rolling constraints).
    """
    if contact not in ("stick", "slip"):
        raise ValueError(f"contact must be 'stick' or 'slip', not {contact!r}")
    unknown = set(inputs) - set(INPUT_KEYS)
    if unknown:
        raise KeyError(f"unknown inputs: {sorted(unknown)}")
    model = _model()
    merged, par = _resolve(params)
    q, qd = _coordinates(merged, state)
    u = [float(inputs.get(name, 0.0)) for name in INPUT_KEYS]
    friction = merged["mu_kinetic"] * float(slip_dir)  # F_y = -friction * F_normal

    mass = np.asarray(model.mass(par, q), dtype=float)
    a_full = np.asarray(model.constraints(par, q), dtype=float)
    bias_full = np.asarray(model.constraint_bias(par, q, qd), dtype=float).ravel()
    rhs = np.asarray(model.rhs(par, q, qd, u), dtype=float).ravel()
    keep = [0, 1, 2, 3] if contact == "stick" else [1, 2, 3]
    a_mat, bias = a_full[keep], bias_full[keep]
    force_cols = -a_mat.T
    if contact == "slip":  # the friction force, moved to the left with the F_normal column
        force_cols[:, -1] += friction * np.asarray(model.lateral(q), dtype=float).ravel()
    n, c = mass.shape[0], a_mat.shape[0]
    kkt = np.zeros((n + c, n + c))
    kkt[:n, :n], kkt[:n, n:], kkt[n:, :n] = mass, force_cols, a_mat
    sol = np.linalg.solve(kkt, np.concatenate([rhs, -bias]))
    qdd, lam = sol[:n], sol[n:]
    if contact == "stick":
        f_lat, f_long_l, f_long_r, f_normal = lam
    else:
        f_long_l, f_long_r, f_normal = lam
        f_lat = -friction * f_normal

    th, om = q[2], qd[2]
    v = qd[0] * np.cos(th) + qd[1] * np.sin(th)
    v_lat = -qd[0] * np.sin(th) + qd[1] * np.cos(th)
    return {
        "v_dot": float(qdd[0] * np.cos(th) + qdd[1] * np.sin(th) + om * v_lat),
        "v_lat_dot": float(-qdd[0] * np.sin(th) + qdd[1] * np.cos(th) - om * v),
        "omega_dot": float(qdd[2]),
        "alpha_ddot": float(qdd[3]),
        "x_dot": float(qd[0]),
        "y_dot": float(qd[1]),
        "phi_dot_L": float(qd[4] - qd[3]),
        "phi_dot_R": float(qd[5] - qd[3]),
        "F_lat": float(f_lat),
        "F_normal": float(f_normal),
        "F_long_L": float(f_long_l),
        "F_long_R": float(f_long_r),
    }


def energy(params: Mapping[str, float | bool], state: Mapping[str, float]) -> float:
    """Mechanical energy: kinetic energy of all bodies + m g l cos(alpha).

    Includes the ``v_lat`` terms when ``state`` has a lateral speed (slip).
    """
    merged, par = _resolve(params)
    q, qd = _coordinates(merged, state)
    potential = merged["m_body"] * merged["g"] * merged["l_com"] * np.cos(q[3])
    return float(_model().kinetic(par, q, qd)) + float(potential)


def linearisation(params: Mapping[str, float | bool]) -> tuple[np.ndarray, np.ndarray]:
    """Analytic linearisation of the stick dynamics about upright rest.

    State :data:`LIN_STATE` = ``[alpha, v, omega, alpha_dot]``, inputs
    ``[tau_L, tau_R]``; returns ``(A, B)`` with ``x' = A x + B u``.
    """
    a_full, b_full = linearisation_full(params)
    rows = [LIN_STATE_FULL.index(name) for name in LIN_STATE]
    return a_full[np.ix_(rows, rows)], b_full[np.ix_(rows, [0, 1])]


def linearisation_full(params: Mapping[str, float | bool], theta0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Analytic linearisation about upright rest at heading ``theta0``.

    State :data:`LIN_STATE_FULL` = ``[x, y, theta, alpha, v, omega,
    alpha_dot]``, inputs :data:`INPUT_KEYS` (``F_dist_lat`` has a zero column:
    while sticking it only changes ``F_lat``).
    """
    jac = np.asarray(_model().lin(_resolve(params)[1]), dtype=float)  # rows v', omega', alpha''
    n_in = len(INPUT_KEYS)
    a_mat = np.zeros((7, 7))
    b_mat = np.zeros((7, n_in))
    a_mat[0, 4], a_mat[1, 4] = np.cos(theta0), np.sin(theta0)  # x' = v cos th, y' = v sin th
    a_mat[2, 5] = 1.0  # theta' = omega
    a_mat[3, 6] = 1.0  # alpha' = alpha_dot
    cols = [3, 4, 5, 6]  # jac columns: alpha, v, omega, alpha_dot
    a_mat[4:, cols] = jac[:, :4]
    b_mat[4:, :] = jac[:, 4:]
    return a_mat, b_mat


def imu(
    params: Mapping[str, float | bool],
    state: Mapping[str, float],
    accelerations: Mapping[str, float],
    h: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Gyro and accelerometer of an IMU at ``h`` along the body axis above the axle.

    ``accelerations``: the dict of :func:`accelerations` (``v_dot``,
    ``v_lat_dot``, ``omega_dot``, ``alpha_ddot`` are used).  Returns
    ``(gyro, acc)`` in body axes (x forward along the body, y left, z along the
    body axis): the body angular velocity and the specific force (acceleration
    minus gravity; ``[0, 0, +g]`` at rest upright).
    """
    values = [
        float(state["theta"]),
        float(state["alpha"]),
        float(state["v"]),
        float(state.get("v_lat", 0.0)),
        float(state["omega"]),
        float(state["alpha_dot"]),
        float(accelerations["v_dot"]),
        float(accelerations["v_lat_dot"]),
        float(accelerations["omega_dot"]),
        float(accelerations["alpha_ddot"]),
    ]
    out = np.asarray(_model().imu(_resolve(params)[1], values, float(h)), dtype=float).ravel()
    return out[:3], out[3:]
