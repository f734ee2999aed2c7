"""The LQR law on plant truth (the FMU's own outputs), with no bus in between.

Open loop the robot falls within a second or two, so whatever needs a robot
that stays up without the rig runs this: trajectory comparisons (CS against ME,
one engine against another), the cross-check input, and the benchmark's
"plain fmpy" loop.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np

from controllers.laws.linear_model import DEFAULTS
from controllers.laws.lqr import LQR
from controllers.reference import Reference

FEEDBACK_OUTPUTS = ("phi_L", "phi_R", "alpha", "v", "alpha_dot", "theta", "omega")


def lqr_feedback(
    params: Mapping[str, float | bool] | None = None,
    period: float = 0.001,
    reference: Callable[[float], Reference] = lambda t: Reference(),
    feedforward: Callable[[float], tuple[float, float]] = lambda t: (0.0, 0.0),
) -> Callable[[float, Mapping[str, float]], dict[str, float]]:
    """controller(t, outputs) -> inputs: LQR on [s, v, alpha, alpha_dot, theta, omega] plus feedforward torque."""
    p = {**DEFAULTS, **(params or {})}
    lqr = LQR(p, period=period)

    def controller(t: float, y: Mapping[str, float]) -> dict[str, float]:
        # distance travelled from the absolute wheel angles: phi relative to the body plus the tilt
        s = 0.5 * p["r_wheel"] * (y["phi_L"] + y["phi_R"]) + p["r_wheel"] * y["alpha"]
        x = np.array([s, y["v"], y["alpha"], y["alpha_dot"], y["theta"], y["omega"]])
        tau_L, tau_R = lqr.control(x, reference(t))
        ff_L, ff_R = feedforward(t)
        return {"tau_L": tau_L + ff_L, "tau_R": tau_R + ff_R}

    return controller
