"""The environment the tests that boot a qemu guest (scripts/vcan-run) give it.

python-can imports asammdf (and with it pandas and sympy) at `import can` when it is installed,
for its MF4 log format: about 40 s in the emulated guest. `wiprig` and `python -m controllers`
keep it out themselves (can_dbc/mf4.py), but the guest's pytest processes (the inner suite, the
README's HIL file with the rig's plugin) and the probe import python-can directly, and no guest
test logs MF4. So every guest run puts tests/vcan/guest_path (an `asammdf` that refuses to
import) first on the guest's PYTHONPATH: python-can there is as where asammdf is missing.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

GUEST_PATH = Path(__file__).resolve().parent / "vcan" / "guest_path"


def guest_env(env: Mapping[str, str], *passed: str) -> dict[str, str]:
    """ENV for scripts/vcan-run: PYTHONPATH with GUEST_PATH first, and PYTHONPATH and PASSED
    added to the variables vcan-run hands to the guest (VCAN_RUN_ENV)."""
    pythonpath = os.pathsep.join(p for p in (str(GUEST_PATH), env.get("PYTHONPATH")) if p)
    names = " ".join(n for n in (env.get("VCAN_RUN_ENV"), "PYTHONPATH", *passed) if n)
    return {**env, "PYTHONPATH": pythonpath, "VCAN_RUN_ENV": names}
