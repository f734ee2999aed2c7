"""From the numbers a rig sends to what the plots draw: which signals, in which units, beside
which references.

The telemetry carries the plant's truth (`wiprig/<rig>/plant`: tilt, heading, speed, the
wheel torques the drives delivered, friction use) but no reference: the references come
from the run's scenario (the `scenario` queryable live, scenario.toml in a record), through
the same reference profile the rig's tracking metrics use. The tilt's reference is upright
(0): a scenario asks for a speed and a yaw rate, and the balancing controller holds the
body upright while it tracks them. The commanded torques are the controller's own
(`controller/<name>`: tau_L, tau_R), drawn beside the delivered ones.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from rig.errors import ScenarioError
from rig.scenario import Scenario

DEG = 180.0 / math.pi
PLANT_COLUMNS = ("t", "x", "y", "theta", "alpha", "v", "phi_L", "phi_R", "tau_L", "tau_R", "friction_use")
"""What a feed keeps of each plant sample (the FMU's output names, and the delivered torques)."""
BUS_COLUMNS = ("t", "load", "errors")


@dataclass(frozen=True)
class RunSetup:
    """What the page needs to know of a run's scenario: its names for the rig list, its
    reference profile for the plots, the robot's size for its picture."""

    scenario: str = "?"
    controller: str = "?"
    mode: str = "?"
    references_at: Callable[[np.ndarray], np.ndarray] | None = None  # times -> rows (s, v, theta, omega)
    r_wheel: float = 0.5
    l_com: float = 1.0
    track: float = 1.0

    @classmethod
    def from_document(cls, doc: Mapping[str, Any]) -> RunSetup:
        """From a resolved scenario as a dict (the queryable's `?format=json`, a record's).

        The reference profile is built from the `[reference]` table and the plant's theta_0
        alone: a scenario whose controller is a law this machine does not have (a user's
        file on the rig's PC) still gives its references."""
        plant = doc.get("plant") or {}
        try:
            minimal = {
                "name": doc.get("name") or "?",
                "reference": doc.get("reference") or {},
                "plant": {"theta_0": plant.get("theta_0", 0.0)},
            }
            references_at = Scenario.model_validate(minimal).references_at
        except (ValueError, ScenarioError):  # pydantic's ValidationError is a ValueError
            references_at = None
        return cls(
            scenario=str(doc.get("name") or "?"),
            controller=str((doc.get("controller") or {}).get("name") or "?"),
            mode=str((doc.get("rig") or {}).get("mode") or "?"),
            references_at=references_at,
            r_wheel=float(plant.get("r_wheel", cls.r_wheel)),
            l_com=float(plant.get("l_com", cls.l_com)),
            track=float(plant.get("track", cls.track)),
        )

    def references(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(v_ref [m/s], theta_ref [rad]) at the times t; NaN when the scenario is not known."""
        if self.references_at is None:
            nan = np.full(len(t), math.nan)
            return nan, nan.copy()
        refs = self.references_at(t)
        return refs[:, 1], refs[:, 2]


def plant_view(cols: Mapping[str, np.ndarray], setup: RunSetup) -> dict[str, np.ndarray]:
    """The plant plots' columns: angles in degrees, each tracked signal beside its reference."""
    t = cols["t"]
    v_ref, theta_ref = setup.references(t)
    return {
        "t": t,
        "alpha": cols["alpha"] * DEG,
        "alpha_ref": np.zeros(len(t)),
        "theta": cols["theta"] * DEG,
        "theta_ref": theta_ref * DEG,
        "v": cols["v"],
        "v_ref": v_ref,
        "tau_L": cols["tau_L"],
        "tau_R": cols["tau_R"],
        "friction_use": cols["friction_use"],
        "x": cols["x"],
        "y": cols["y"],
    }


def bus_view(cols: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Bus load in percent of the bitrate."""
    return {"t": cols["t"], "load": cols["load"] * 100.0}
