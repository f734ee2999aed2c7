"""The campaign's statistics (rig.campaign.stats) and its report (rig.campaign.report), the report
made from a real small campaign run in this process (`workers=0`: no cluster to start)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from scipy.stats import binomtest
from test_campaign import CAMPAIGN

from rig.campaign import load_campaign, run_campaign, wilson
from rig.campaign.report import draw_study, load_study, report
from rig.campaign.stats import bins, cases_to_show, quantiles
from rig.cli import main

pytestmark = pytest.mark.xdist_group("campaign")

# Wilson 95 % intervals worked by hand from the formula (centre (p + z^2/2n) / (1 + z^2/n), half-width
# z / (1 + z^2/n) sqrt(p(1-p)/n + z^2/4n^2), z = 1.959964), as textbooks tabulate them (Newcombe 1998,
# Table I, gives 0/10 as 0 to 0.2775 and 1/29 as 0.0061 to 0.1718; Brown, Cai & DasGupta 2001 the same).
KNOWN = {
    (0, 20): (0.0, 0.1611),
    (20, 20): (0.8389, 1.0),
    (5, 100): (0.0215, 0.1118),
    (0, 10): (0.0, 0.2775),
    (1, 29): (0.0061, 0.1718),
}


@pytest.mark.parametrize("k, n", list(KNOWN))
def test_wilson_interval_matches_known_values(k: int, n: int) -> None:
    interval = wilson(k, n)
    assert (round(interval.low, 4), round(interval.high, 4)) == KNOWN[k, n]
    assert interval.p == k / n and interval.low <= interval.p <= interval.high


@pytest.mark.parametrize(
    "k, n, confidence", [(0, 20, 0.95), (20, 20, 0.95), (5, 100, 0.95), (3, 128, 0.99), (64, 128, 0.9), (1, 1, 0.95)]
)
def test_wilson_interval_matches_scipy(k: int, n: int, confidence: float) -> None:
    ours = wilson(k, n, confidence)
    theirs = binomtest(k, n).proportion_ci(confidence_level=confidence, method="wilson")
    assert (ours.low, ours.high) == (pytest.approx(theirs.low, abs=1e-12), pytest.approx(theirs.high, abs=1e-12))


def test_wilson_keeps_a_width_where_the_normal_approximation_collapses() -> None:
    """0 falls: the normal approximation says [0, 0] whatever n; Wilson an upper bound that shrinks with n."""
    assert [round(wilson(0, n).high, 4) for n in (20, 128, 1000)] == [0.1611, 0.0291, 0.0038]
    assert wilson(0, 0).low == 0.0 and wilson(0, 0).high == 1.0, "no cases: nothing known"
    assert cases_to_show(0.02) == 189
    assert wilson(0, 189).high < 0.02 <= wilson(0, 188).high
    with pytest.raises(ValueError, match="need 0 <= k <= n"):
        wilson(3, 2)


def test_quantiles_are_cases_values() -> None:
    assert quantiles([3.0, 1.0, 2.0, 4.0], [0.5, 0.95, 1.0]) == [2.0, 4.0, 4.0]
    assert quantiles([1.0, math.inf, None], [0.5, 1.0]) == [1.0, math.inf], "never settled: the worst, not a nan"
    assert all(math.isnan(q) for q in quantiles([None], [0.5]))


def test_bins_have_equal_counts_or_one_value_each() -> None:
    x = [float(i) for i in range(8)]
    fell = [False] * 6 + [True] * 2
    out = bins(x, fell, [0.1 * i if not f else None for i, f in enumerate(fell)], count=4)
    assert [b.fall.n for b in out] == [2, 2, 2, 2] and [b.fall.k for b in out] == [0, 0, 0, 2]
    assert out[2].worst == pytest.approx(0.5) and math.isnan(out[3].worst), "the worst figure of those up"
    levels = bins([0.0, 0.9, 0.0, 0.9], [False, True, False, False], [0.0] * 4, count=4)
    assert [(b.label, b.fall.k, b.fall.n) for b in levels] == [("0.0", 0, 2), ("0.9", 1, 2)]


SMALL = CAMPAIGN  # test_campaign's 12 cases of 2.5 s: lqr and pid, tilted starts that fall, a bus-off


@pytest.fixture(scope="module")
def small(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 12-case campaign run in this process, its report made by `wiprig campaign` at the end."""
    folder = tmp_path_factory.mktemp("report")
    (folder / "small.toml").write_text(SMALL)
    assert (
        main(["campaign", str(folder / "small.toml"), "--workers", "0", "--out", str(folder / "out"), "--quiet"]) == 0
    )
    return folder / "out"


def test_the_report_names_each_controller_with_its_interval(small: Path) -> None:
    text = (small / "campaign.md").read_text()
    rows = list(csv.DictReader((small / "results.csv").open()))
    assert len(rows) == 12 and any(r["fell"] == "True" for r in rows), "some tilted starts fall"
    for name in ("lqr", "pid"):
        mine = [r for r in rows if r["controller"] == name]
        interval = wilson(sum(r["fell"] == "True" for r in mine), len(mine))
        assert f"**{name}**: P(fall) {interval}" in text, "the finding gives the Wilson interval"
        assert f"| {name} | 6 | {interval.k} | 0 | " in text
    assert "Wilson score interval" in text and "normal approximation" in text, "which interval, and why"
    for key in ("plant.m_body", "plant.mu_static", "plant.alpha_0", "faults"):
        assert f"### `{key}`" in text, f"P(fall) against {key}"
    assert "Matters most: `" in text and "## Worst cases" in text
    fell = next(r for r in rows if r["fell"] == "True")
    assert f"`{fell['case_id']}` fell at" in text and str(small / "runs" / fell["case_id"]) in text, "its record"


def test_the_figure_has_its_panels(small: Path) -> None:
    study = load_study(small)
    labels = {ax.get_label() for ax in draw_study(study).axes if ax.get_visible()}
    keys = ["plant.m_body", "plant.mu_static", "plant.mu_kinetic", "plant.alpha_0", "imu.noise_ratio"]
    assert study.keys == keys, "the numeric keys that varied, in file order"
    assert labels == {
        "p_fall",
        "faults",
        "map:lqr",
        "map:pid",
        *(f"{kind}:{k}" for k in keys for kind in ("p_fall", "worst")),
    }
    assert (small / "campaign.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    top = study.controllers[0].influences
    assert [i.spread for i in top] == sorted((i.spread for i in top), reverse=True), "ranked by spread"


def test_report_only_remakes_it_from_the_folder_and_an_interrupted_one_says_so(
    small: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / "campaign.toml").write_text((small / "campaign.toml").read_text())
    lines = (small / "results.csv").read_text().splitlines(keepends=True)
    (cut / "results.csv").write_text("".join(lines[:8]))  # the header and 7 cases: a campaign stopped part way
    assert main(["campaign", "--report-only", str(cut)]) == 0
    assert f"report: {cut / 'campaign.md'}" in capsys.readouterr().out
    assert (cut / "campaign.md").read_text().startswith("# Campaign `cut`: 7 of 12 cases (the rest did not run)")
    assert (cut / "campaign.png").is_file()
    assert report(small) == small / "campaign.md"
    assert main(["campaign"]) == 2 and "--report-only OUT" in capsys.readouterr().err
    assert main(["campaign", "--report-only", str(tmp_path / "nothing")]) == 2
    assert "not a campaign's folder" in capsys.readouterr().err


def test_the_nominal_model_is_the_base_robots(small: Path) -> None:
    """[campaign] model = "nominal" (the default): a law designs for the scenario's robot and runs
    on the case's; "case" redesigns it for every case."""
    from rig.campaign import cases

    spec = load_campaign(small.parent / "small.toml")
    case = next(c for c in cases(spec) if c.controller == "lqr")
    assert "m_body = 10.0" in case.scenario.split("[controller.params.model]")[1], "believes the base 10 kg"
    assert f"m_body = {case.values['plant.m_body']!r}" in case.scenario.split("[controller")[0], "runs on the case's"
    own = small.parent / "own.toml"
    own.write_text(SMALL.replace("duration = 2.5", 'duration = 2.5\nmodel = "case"'))
    assert "model" not in next(c for c in cases(load_campaign(own)) if c.controller == "lqr").scenario


def test_a_campaign_in_this_process_is_the_cluster_table(small: Path, tmp_path: Path) -> None:
    """workers=0 runs the same cases through the same collection as a cluster: the same rows."""
    result = run_campaign(small.parent / "small.toml", tmp_path / "one", workers=1, progress=False)
    drop = ["wall_time", "worker"]
    assert result.table.drop_columns(drop).equals(pq.read_table(small / "results.parquet").drop_columns(drop))
