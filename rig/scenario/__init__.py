"""Scenarios: what one rig run simulates, read from a TOML file and validated.

`rig.scenario.tables` holds the validated tables (one pydantic model per TOML
table), `rig.scenario.files` finds, loads, overrides and writes them, and
`library/` holds the scenarios shipped with the rig.
"""

from rig.errors import ScenarioError
from rig.scenario.files import (
    SCENARIOS,
    list_scenarios,
    load_scenario,
    scenario_to_toml,
    scenario_warnings,
    with_faults,
    with_realtime,
)
from rig.scenario.tables import PlantParameters, RealtimeTable, Scenario, model_info, plant_inputs

__all__ = [
    "SCENARIOS",
    "PlantParameters",
    "RealtimeTable",
    "Scenario",
    "ScenarioError",
    "list_scenarios",
    "load_scenario",
    "model_info",
    "plant_inputs",
    "scenario_to_toml",
    "scenario_warnings",
    "with_faults",
    "with_realtime",
]
