"""The default scenario on one drive profile, as the issue's 60 s check runs it: shared by each
profile's tests (tests/test_cia402.py, tests/test_mit.py), which then read its bus log their own
way (the profile's description file, independent of the rig's decoders)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rig.loop.run import run_scenario
from rig.scenario import Scenario, load_scenario


def balanced_default_run(profile: str, out: Path) -> tuple[Scenario, dict[str, Any]]:
    """(the scenario, the summary) of a 60 s default run on `profile` into `out`, once it is
    shown to have stayed up and tracked: tilt under 0.15 rad, velocity error rms under 0.2 m/s."""
    scenario = load_scenario("default", [f"drives.profile={profile}", "rig.telemetry=false"])
    s = run_scenario(scenario, out=out, report=False).summary
    assert s["status"] == "completed" and not s["metrics"]["fell"], (profile, s["status"], s["error"])
    assert s["metrics"]["tilt"]["max"] < 0.15 and s["metrics"]["velocity_error"]["rms"] < 0.2, s["metrics"]
    return scenario, s
