"""The hot path compiled with mypyc (rig/compiled.py) is the same rig as its pure-Python sources.

Each run is a child process, so that WIPRIG_PURE decides its imports from the start. Without the
extensions (`make compiled` not run, or no compiler) the pure half still runs and the comparison
is skipped, saying why.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from rig.compiled import MODULES, PURE_ENV, choose

RUN = """
import json, sys
from pathlib import Path
from rig import compiled
from rig.loop.run import run_scenario
from rig.scenario import load_scenario
scenario = load_scenario("default", ["rig.duration=3", "rig.telemetry=false"])
result = run_scenario(scenario, out=Path(sys.argv[1]), report=False)
print(json.dumps({"status": result.summary["status"], "modules": compiled.describe()}))
"""
RECORD_FILES = ("plant.csv", "bus.blf", "events.jsonl", "controller.csv")


def run(out: Path, pure: bool) -> dict:
    env = {k: v for k, v in os.environ.items() if k != PURE_ENV} | ({PURE_ENV: "1"} if pure else {})
    p = subprocess.run([sys.executable, "-c", RUN, str(out)], env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.splitlines()[-1])


def test_pure_python_is_forced_by_the_environment_and_says_so(tmp_path: Path) -> None:
    done = run(tmp_path / "pure", pure=True)
    assert done["status"] == "completed"
    assert done["modules"] == dict.fromkeys(MODULES, f"pure Python ({PURE_ENV}=1)")


def test_compiled_and_pure_runs_leave_byte_identical_records(tmp_path: Path) -> None:
    built = [m for m in MODULES if choose(m) == "compiled"]
    if not built:
        pytest.skip(f"the hot path runs as pure Python here ({choose(MODULES[0])}): only the pure run is tested")
    pure, compiled = run(tmp_path / "pure", pure=True), run(tmp_path / "compiled", pure=False)
    assert pure["status"] == compiled["status"] == "completed"
    assert [m for m, status in compiled["modules"].items() if status == "compiled"] == built
    for name in RECORD_FILES:
        assert (tmp_path / "pure" / name).read_bytes() == (tmp_path / "compiled" / name).read_bytes(), name
