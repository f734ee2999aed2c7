"""Every shipped control law balances the default robot on every drive profile: the profiles
change the wire and the drives, never what the controller can do with them."""

from __future__ import annotations

from pathlib import Path

import pytest

from controllers.config import NodeConfig
from controllers.drives import ADAPTERS, DriveProfileError
from rig.devices.profiles import PROFILES
from rig.loop.run import run_scenario
from rig.scenario import load_scenario


def test_the_rig_and_the_controllers_know_the_same_profiles() -> None:
    assert set(PROFILES) == set(ADAPTERS) == {"odrive", "mit", "cia402"}


def test_a_node_config_names_the_profile_it_cannot_speak() -> None:
    doc = load_scenario("default", ["rig.telemetry=false"]).model_dump()
    with pytest.raises(DriveProfileError, match=r"drives.profile: the controllers speak .*, not 'cheetah'"):
        NodeConfig.from_scenario({**doc, "drives": {**doc["drives"], "profile": "cheetah"}})


@pytest.mark.parametrize("profile", ["mit", "cia402"])
@pytest.mark.parametrize("law", ["lqr", "pid", "li-zhang", "dao"])
def test_every_law_balances_on_every_profile(built_fmus: None, tmp_path: Path, profile: str, law: str) -> None:
    scenario = load_scenario("default", [f"drives.profile={profile}", "rig.duration=20", "rig.telemetry=false"])
    s = run_scenario(scenario, controller=law, out=tmp_path / "run", report=False).summary
    assert s["status"] == "completed" and not s["metrics"]["fell"], s["metrics"]
    assert s["metrics"]["tilt"]["max"] < 0.15
    assert all(d["armed"] and d["counters"]["arms"] == 1 for d in s["drives"].values())
