"""`wiprig bench` as the bench tests run it (tests/test_bench.py, test_campaign.py, test_dashboard.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from typing import Any


def bench_json(*flags: str) -> dict[str, Any]:
    """`wiprig bench FLAGS --quick --json` in its own process, as a user runs it: its JSON object."""
    p = subprocess.run(
        [sys.executable, "-m", "rig.cli", "bench", *flags, "--quick", "--json"],
        capture_output=True,
        text=True,
        timeout=900,
        check=False,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout)
