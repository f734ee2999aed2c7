"""HIL tests written the way a user writes them: the same file runs on the virtual bus
(default) and on vcan0 or a real adapter (`--rig-interface socketcan --rig-channel vcan0`,
`--rig-controller external` or `cmd:...`), with the same assertions and thresholds.

The runs are as short as their assertions allow (tests/test_vcan_hil.py runs this file across
processes in an emulated guest, where a simulated second costs several wall-clock seconds),
and without telemetry: these checks read the run record, not Zenoh.
"""

from __future__ import annotations

import pytest


# Drives off at 0.5 m/s at 2 s, rocked by the pitch disturbance from 5 s: the speed has
# settled to within 0.07 of 0.5 by 7 s.
@pytest.mark.rig_scenario("default", "rig.duration=9", "rig.telemetry=false")
def test_balances_and_drives_off(rig_run):
    run = rig_run()
    assert run.summary["status"] == "completed"
    run.signal("alpha").after(5.0).stays_within(0.03)
    run.signal("v").after(7.0).stays_within(0.1, around=0.5)
    run.frame("Get_Encoder_Estimates").arrives_every(0.005, tolerance=0.05)
    run.frame("RateOfTurn").arrives_every(0.005, tolerance=0.05)


# Commands stop at 2.2 s, while the robot leans into the drive-off: it is down by 3.1 s.
@pytest.mark.rig_scenario("default", "rig.duration=4", "rig.telemetry=false", "controller.stop_sending_at=2.2")
def test_drives_go_idle_when_commands_stop(rig_run):
    run = rig_run()
    run.drive("left").is_idle_within(0.15 + 0.1, after=2.2)  # watchdog 100 ms, heartbeat every 100 ms
    run.drive("right").is_idle_within(0.15 + 0.1, after=2.2)
    assert run.summary["metrics"]["fell"]
