"""The pytest plugin, tested with pytester: a real rig run inside a user's test file."""

from __future__ import annotations

import re

pytest_plugins = ["pytester"]

USER_TEST = """
import pytest

@pytest.mark.rig_scenario("default", "rig.duration=3", "reference.steps=[]")
def test_upright(rig_run, record_property):
    run = rig_run()
    run.signal("alpha").after(1.0).stays_within(0.05)

@pytest.mark.rig_scenario("default", "rig.duration=3")
def test_impossible(rig_run):
    run = rig_run()
    run.signal("alpha").after(0.5).stays_within(1e-6)
"""


def test_a_failing_requirement_reads_like_one_and_keeps_the_record(pytester):
    pytester.makepyfile(test_user=USER_TEST)
    records = pytester.path / "kept"
    result = pytester.runpytest_subprocess("--rig-records", str(records), "--junitxml=report.xml")
    result.assert_outcomes(passed=1, failed=1)
    text = result.stdout.str()
    m = re.search(
        r"alpha must stay within 0 \+/- 1e-06 after 0\.5 s, but was (\S+) at t = (\S+) s \(record: (\S+)\)", text
    )
    assert m, text
    assert float(m.group(2)) >= 0.5 and abs(float(m.group(1))) > 1e-6
    kept = list(records.glob("*test_impossible*/run0/summary.json"))
    assert kept, "the failed test's record is kept"
    assert (kept[0].parent / "report.png").stat().st_size > 0, "a kept record has its report.png"
    assert not list(records.glob("*test_upright*")), "a passing test's record is not"
    xml = (pytester.path / "report.xml").read_text()
    assert 'name="rig_run0_record"' in xml and 'name="rig_run0_tilt_max"' in xml and "rig_records_kept" in xml
