"""What the tests that boot a qemu guest (scripts/vcan-run) give it: the environment, and the
lanes the inner suite runs in.

python-can imports asammdf (and with it pandas and sympy) at `import can` when it is installed,
for its MF4 log format: about 40 s in the emulated guest. `wiprig` and `python -m controllers`
keep it out themselves (can_dbc/mf4.py), but the guest's pytest processes (the inner suite, the
README's HIL file with the rig's plugin) and the probe import python-can directly, and no guest
test logs MF4. So every guest run puts tests/vcan/guest_path (an `asammdf` that refuses to
import) first on the guest's PYTHONPATH: python-can there is as where asammdf is missing.
"""

from __future__ import annotations

import os
import shlex
from collections.abc import Mapping
from pathlib import Path

GUEST_PATH = Path(__file__).resolve().parent / "vcan" / "guest_path"

# The inner suite's lanes: one pytest process each (`--vcan-lane NAME`, tests/vcan/conftest.py),
# all at once in the guest, each in a network namespace of its own with its own vcan0, so that
# one lane's frames never reach another. A cross-process run keeps about one of the guest's two
# CPUs busy (the rig and the node take turns), so two lanes take about the longer lane's time,
# not the sum. (Pinning lane i to CPU i was tried: no faster, over four alternated runs.)
HIL_FILE_LANE = "hil-file"  # the README's HIL file: three rig runs, about half the guest's time
MAIN_LANE = "main"  # every other test in tests/vcan
# Each lane's pytest collects only its path: the HIL-file lane's test is in the README's file, and
# importing the other files (the rig, for the cross-process tests) would cost it about 14 s there.
LANES = {HIL_FILE_LANE: "tests/vcan/test_readme_vcan.py", MAIN_LANE: "tests/vcan"}
# A lane's start: its own loopback and vcan0, as scripts/vcan-run's init makes them for the guest.
NETNS_VCAN0 = "ip link set lo up && ip link add dev vcan0 type vcan && ip link set vcan0 up"


def guest_env(env: Mapping[str, str], *passed: str) -> dict[str, str]:
    """ENV for scripts/vcan-run: PYTHONPATH with GUEST_PATH first, and PYTHONPATH and PASSED
    added to the variables vcan-run hands to the guest (VCAN_RUN_ENV)."""
    pythonpath = os.pathsep.join(p for p in (str(GUEST_PATH), env.get("PYTHONPATH")) if p)
    names = " ".join(n for n in (env.get("VCAN_RUN_ENV"), "PYTHONPATH", *passed) if n)
    return {**env, "PYTHONPATH": pythonpath, "VCAN_RUN_ENV": names}


def lanes_command(pytest_command: str, out: Path) -> str:
    """A shell command for scripts/vcan-run that runs PYTEST_COMMAND once per lane, on the lane's
    path (LANES): lane NAME leaves its JUnit XML in OUT/NAME.xml and its exit status in
    OUT/NAME.rc, and its output lines start with `[NAME] `. In the guest (VCAN_RUN=guest) the lanes run all at once, each in a
    network namespace of its own; on a host with vcan0 (VCAN_RUN=native, where a network
    namespace needs root) one after the other, on the host's vcan0."""
    in_netns = shlex.quote(NETNS_VCAN0 + ' && exec "$@"')
    run = f'{pytest_command} --vcan-lane "$1" --junitxml="{out}/$1.xml" "$2"'
    apart = f"unshare -n sh -c {in_netns} lane {run}"
    lane = (
        f'lane() {{ {{ if [ "$VCAN_RUN" = guest ]; then {apart}; else {run}; fi; echo $? > "{out}/$1.rc"; }} 2>&1 '
        f'| sed -u "s/^/[$1] /"; }}'
    )
    together = " ".join(f"lane {name} {shlex.quote(path)} &" for name, path in LANES.items())
    one_by_one = "; ".join(f"lane {name} {shlex.quote(path)}" for name, path in LANES.items())
    return f'{lane}; if [ "$VCAN_RUN" = guest ]; then {together} wait; else {one_by_one}; fi'
