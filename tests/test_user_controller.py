"""A user's own control law, from outside the repository, run by configuration only.

The law lives in a package of its own (written here into a temporary folder, with a
pyproject.toml that declares a `wiprig.controllers` entry point) and is given to the rig
three ways: as a file (`path/law.py:Class`), as an importable module (`pkg.module:Class`)
and by its entry-point name once the package is installed. Each runs in-process and keeps
the robot up; its parameters are checked against its signature; a user's pytest file
passes with it. Over vcan, in its own process: tests/vcan/test_cross_process.py, with
the same law (tests/user_law.py) given by its file.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from user_law import LAW

ROOT = Path(__file__).resolve().parents[1]
WIPRIG = ROOT / ".venv" / "bin" / "wiprig"

PYPROJECT = """
[build-system]
requires = ["setuptools>=68"]
build-backend = "setuptools.build_meta"

[project]
name = "userlaw"
version = "0.1"

[project.entry-points."wiprig.controllers"]
upright = "userlaw.law:Upright"

[tool.setuptools]
packages = ["userlaw"]
"""

USER_TEST = """
import pytest

@pytest.mark.rig_scenario("default", "rig.duration=8", "controller.params.tilt_weight=300.0")
def test_my_law_balances(rig_run):
    run = rig_run()
    run.signal("alpha").after(2.0).stays_within(0.1)
"""


@pytest.fixture(scope="module")
def user_package(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The user's project, outside the repository, and an install of it (pip --target)."""
    project = tmp_path_factory.mktemp("userproject")
    (project / "userlaw").mkdir()
    (project / "userlaw" / "__init__.py").write_text("")
    (project / "userlaw" / "law.py").write_text(LAW)
    (project / "pyproject.toml").write_text(PYPROJECT)
    site = project / "site"
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--quiet",
            "--no-deps",
            "--no-build-isolation",
            "--target",
            str(site),
            str(project),
        ],
        capture_output=True,
        text=True,
    )
    assert p.returncode == 0, p.stderr
    return project


def _wiprig(*args: str, cwd: Path, pythonpath: Path | None = None) -> subprocess.CompletedProcess:
    env = {**os.environ, "RUST_LOG": "error"}
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath)
    return subprocess.run([str(WIPRIG), *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


@pytest.mark.parametrize("how", ["file", "module", "entry point"])
def test_a_users_law_runs_in_process_and_balances(user_package: Path, tmp_path: Path, how: str) -> None:
    name, path = {
        "file": (str(user_package / "userlaw" / "law.py") + ":Upright", None),
        "module": ("userlaw.law:Upright", user_package),
        "entry point": ("upright", user_package / "site"),
    }[how]
    p = _wiprig(
        "run",
        "--controller",
        name,
        "--duration",
        "8",
        "--no-telemetry",
        "--quiet",
        "--out",
        str(tmp_path / "r"),
        cwd=tmp_path,
        pythonpath=path,
    )
    assert p.returncode == 0, p.stderr
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["status"] == "completed" and not summary["metrics"]["fell"]
    assert summary["metrics"]["tilt"]["max"] < 0.1  # rad after 2 s: drive-off at 2 s, rocking from 5 s
    internals = (tmp_path / "r" / "controller.csv").read_text().splitlines()
    assert "k_alpha" in internals[0] and len(internals) > 10, "the law's internals are recorded"


def test_a_users_law_parameters_are_checked_against_its_signature(user_package: Path, tmp_path: Path) -> None:
    law = str(user_package / "userlaw" / "law.py") + ":Upright"
    p = _wiprig(
        "run", "--controller", law, "--set", "controller.params.gain=2", "--out", str(tmp_path / "r"), cwd=tmp_path
    )
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert "takes no parameter 'gain'; it takes ['tilt_weight']" in p.stderr, p.stderr
    assert not (tmp_path / "r").exists(), "nothing ran"


def test_a_users_pytest_file_passes_with_the_users_law(user_package: Path, tmp_path: Path) -> None:
    (tmp_path / "test_mine.py").write_text(textwrap.dedent(USER_TEST))
    env = {**os.environ, "PYTHONPATH": str(user_package / "site"), "RUST_LOG": "error"}
    p = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--rig-controller", "upright", "test_mine.py"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert p.returncode == 0 and "1 passed" in p.stdout, p.stdout[-3000:]


AUDIT_HOOK = """
import os, sys
def _log(event, args):
    if event == "subprocess.Popen":
        with open(os.environ["WIPRIG_TEST_SPAWNS"], "a") as f:
            f.write(" ".join(map(str, args[1])) + "\\n")
sys.addaudithook(_log)
"""


@pytest.mark.parametrize("given", ["resolved file", "name"])
def test_the_node_process_reads_a_resolved_scenario_itself_and_asks_the_rig_for_a_name(
    tmp_path: Path, given: str
) -> None:
    """A controller process given a resolved scenario (what the pytest plugin passes for each
    run, or a record's scenario.toml) starts no rig process; given a name it asks the rig. The
    processes it starts are seen through an audit hook (sitecustomize) in the process itself."""
    from rig.scenario import load_scenario, scenario_to_toml

    resolved = tmp_path / "scenario.toml"
    resolved.write_text(scenario_to_toml(load_scenario("default", ["controller.name='pid'"])))
    hook = tmp_path / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(AUDIT_HOOK)
    spawns = tmp_path / "spawns.txt"
    spawns.touch()
    env = {**os.environ, "PYTHONPATH": str(hook), "WIPRIG_TEST_SPAWNS": str(spawns)}
    scenario = str(resolved) if given == "resolved file" else "default"
    cmd = [sys.executable, "-m", "controllers", "--scenario", scenario, "--interface", "virtual", "--duration", "0"]
    p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300, check=False)
    assert p.returncode == 0, p.stdout + p.stderr
    law = "pid" if given == "resolved file" else "lqr"  # the file's own law; the named scenario's
    assert p.stdout.startswith(f"controller {law} on virtual:"), p.stdout
    asked_the_rig = "rig.cli scenario" in spawns.read_text()
    assert asked_the_rig == (given == "name"), spawns.read_text()
