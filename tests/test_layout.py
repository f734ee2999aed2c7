"""The code's layout holds: the import contracts in pyproject.toml ([tool.importlinter]: the
controllers never import the rig, can_dbc imports neither, the rig's packages stay in their
layers) and no module grows past MAX_LINES."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("rig", "controllers", "can_dbc")
MAX_LINES = 600


def test_import_contracts_are_kept() -> None:
    exe = Path(sys.executable).with_name("lint-imports")
    cmd = [str(exe)] if exe.exists() else [shutil.which("lint-imports") or "lint-imports"]
    p = subprocess.run([*cmd, "--no-cache"], cwd=ROOT, capture_output=True, text=True, timeout=300, check=False)
    assert p.returncode == 0, f"lint-imports exited {p.returncode}:\n{p.stdout}\n{p.stderr}"


def test_no_module_is_over_the_line_limit() -> None:
    sizes = {
        p.relative_to(ROOT).as_posix(): len(p.read_text(encoding="utf-8").splitlines())
        for package in PACKAGES
        for p in sorted((ROOT / package).rglob("*.py"))
    }
    over = {path: n for path, n in sizes.items() if n > MAX_LINES}
    assert sizes, "no modules found"
    assert not over, f"modules over {MAX_LINES} lines (split them): " + ", ".join(
        f"{path} ({n})" for path, n in sorted(over.items(), key=lambda kv: -kv[1])
    )
