"""`rig_campaign`: a campaign as a pytest test, its requirements statistical ones.

    def test_lqr_rarely_falls(rig_campaign):
        result = rig_campaign("robustness.toml", workers=2)
        result.p_fall("lqr").is_below(0.02, confidence=0.95)            # the upper Wilson bound
        result.metric("lqr", "tilt_rms_settled").quantile(0.95).is_below(0.05)  # p95 of the tilt RMS after 2 s

A requirement on P(fall) is met when the upper bound of its Wilson interval at `confidence` is
below the bound (rig.campaign.stats): the campaign must show the controller falls that rarely,
not merely fail to catch it falling, so 0 falls in 20 cases (upper bound 16 %) does not show
"below 2 %"; the message says how many fall-free cases would. A requirement on a quantile of a
figure (a column of the campaign's table: `tilt_max_settled`, `tilt_rms`, `heading_rms`,
`torque_peak`, ...) counts every case that ran, a fall with its own (large) figures: falling
does not meet a tracking requirement. Runs that ended with an error are counted in neither and
named in the message.

A failing requirement names the interval or the quantile, the worst cases (case ids and their
varied values) and their records, kept under `--rig-records` (a case without a kept record,
such as one that stayed up, is run again there: runs are deterministic).
"""

from __future__ import annotations

import re
import shutil
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

from rig.errors import WiprigError
from rig.testing.assertions import RequirementError

if TYPE_CHECKING:
    from rig.campaign import CampaignResult, Keep

WORST = 5  # cases named in a failure message


class CampaignRun:
    """A finished campaign as a test sees it: its table's rows, and requirements on them."""

    def __init__(self, result: CampaignResult, records: Path) -> None:
        """`records`: where a failing requirement keeps the records of the cases it names."""
        self.result = result
        self.rows: list[dict[str, Any]] = result.table.to_pylist()
        self.records = records
        self.varied = list(result.cases[0].values) if result.cases else []  # the varied keys, in file order

    def _rows(self, controller: str) -> list[dict[str, Any]]:
        rows = [r for r in self.rows if r["controller"] == controller]
        if not rows:
            raise KeyError(
                f"no controller {controller!r} in the campaign; it ran {sorted({r['controller'] for r in self.rows})}"
            )
        return rows

    def p_fall(self, controller: str) -> FallRequirement:
        return FallRequirement(self, controller)

    def metric(self, controller: str, column: str) -> MetricRequirement:
        if self.rows and column not in self.rows[0]:
            raise KeyError(f"no figure {column!r} in the campaign's table; it has {sorted(self.rows[0])}")
        return MetricRequirement(self, controller, column)

    def fail(
        self, controller: str, what: str, worst: list[dict[str, Any]], describe: Callable[[dict[str, Any]], str]
    ) -> RequirementError:
        """The error of a failed requirement on `controller`: `what`, then each worst case and its
        record, then the controller's cases whose runs ended with an error."""
        lines = [what, "worst cases:" if worst else "no case to show"]
        lines += [
            f"  {r['case_id']}: {describe(r)} ({self._values(r)}); record: {self._record(r['case_id'])}" for r in worst
        ]
        rows = self._rows(controller)
        errors = sorted({r["case_id"] for r in rows} - {r["case_id"] for r in _ran(rows)})
        if errors:
            lines.append(f"not counted, their runs ended with an error: {', '.join(errors)}")
        return RequirementError("\n".join(lines))

    def _values(self, row: dict[str, Any]) -> str:
        values = [f"{k}={row[k]:.4g}" if isinstance(row[k], float) else f"{k}={row[k]}" for k in self.varied]
        return ", ".join([*values, f"faults: {row['faults'] or 'none'}"])

    def _record(self, case_id: str) -> Path:
        """The case's record under `records`: copied from the campaign's kept ones, or run again."""
        from rig.campaign import run_case

        target = self.records / "runs" / case_id
        kept = self.result.out / "runs" / case_id
        if kept.is_dir():
            shutil.copytree(kept, target, dirs_exist_ok=True)
        elif not target.is_dir():
            (case,) = [c for c in self.result.cases if c.case_id == case_id]
            run_case(case, self.records, keep="all")
        return target


def _ran(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows of runs that finished: completed, or ended by a fall."""
    from rig.campaign.results import outcome

    return [r for r in rows if outcome(r) != "error"]


@dataclass(frozen=True)
class FallRequirement:
    run: CampaignRun
    controller: str

    def is_below(self, bound: float, confidence: float = 0.95) -> None:
        """P(fall) < bound at `confidence`: the upper bound of its Wilson interval is below `bound`."""
        from rig.campaign.stats import cases_to_show, wilson

        ran = _ran(self.run._rows(self.controller))
        falls = [r for r in ran if r["fell"]]
        interval = wilson(len(falls), len(ran), confidence)
        if interval.high < bound:
            return
        what = (
            f"P(fall) of {self.controller} must be below {100 * bound:g} % at {100 * confidence:g} % confidence "
            f"(the upper bound of its Wilson interval), but it is {interval}"
        )
        what += (
            f": {len(falls)} fall(s)"
            if falls
            else f": no fall, but {len(ran)} cases cannot show it; "
            f"{cases_to_show(bound, confidence)} without a fall would"
        )
        worst = sorted(falls, key=lambda r: r["fall_time"])[:WORST]
        raise self.run.fail(self.controller, what, worst, lambda r: f"fell at {r['fall_time']:.2f} s")


@dataclass(frozen=True)
class MetricRequirement:
    run: CampaignRun
    controller: str
    column: str

    def quantile(self, q: float) -> QuantileRequirement:
        if not 0 < q <= 1:
            raise ValueError(f"quantile {q}: must be in (0, 1]")
        return QuantileRequirement(self, q)


@dataclass(frozen=True)
class QuantileRequirement:
    figure: MetricRequirement
    q: float

    def is_below(self, bound: float) -> None:
        """The q-quantile of the figure over the controller's cases that ran (a case's own value:
        rig.campaign.stats.quantiles) is below `bound`."""
        from rig.campaign.stats import quantiles

        f = self.figure
        measured = [r for r in _ran(f.run._rows(f.controller)) if r[f.column] is not None]
        (value,) = quantiles([r[f.column] for r in measured], [self.q])
        if value < bound:
            return
        name = "max" if self.q == 1 else f"p{100 * self.q:g}"
        what = (
            f"{name} of {f.column} of {f.controller} must be below {bound:g}, but it is {value:.6g} "
            f"over {len(measured)} cases ({sum(r[f.column] >= bound for r in measured)} at or above {bound:g})"
        )
        worst = sorted((r for r in measured if r[f.column] >= bound), key=lambda r: -r[f.column])[:WORST]
        raise f.run.fail(
            f.controller, what, worst, lambda r: f"{f.column} {r[f.column]:.6g}" + (" (fell)" if r["fell"] else "")
        )


@pytest.fixture
def rig_campaign(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Callable[..., CampaignRun]]:
    """rig_campaign(file, workers=None, scheduler=None, keep="failed") -> CampaignRun: runs the
    campaign file (relative: to the test file's folder) into a temporary folder, as `wiprig
    campaign` does (workers: one per core; 0, this process), and gives its requirements. A file
    the campaign refuses fails the test with its one-line message."""
    keep_root = Path(request.config.getoption("--rig-records")).resolve() / re.sub(
        r"[^\w.-]+", "_", request.node.nodeid
    )
    runs: list[CampaignRun] = []

    def run(
        file: str | Path, *, workers: int | None = None, scheduler: str | None = None, keep: Keep = "failed"
    ) -> CampaignRun:
        from rig.campaign import report, run_campaign

        path = Path(file) if Path(file).is_absolute() else request.path.parent / file
        out = tmp_path / f"campaign{len(runs)}"
        try:
            result = run_campaign(path, out, workers=workers, scheduler=scheduler, keep=keep, progress=False)
        except WiprigError as e:
            pytest.fail(f"campaign refused: {e}", pytrace=False)
        report(out)
        runs.append(CampaignRun(result, keep_root / f"campaign{len(runs)}"))
        request.node.user_properties.append((f"rig_campaign{len(runs) - 1}", str(out)))
        return runs[-1]

    yield run
    report_call = getattr(request.node, "rig_report_call", None)
    if report_call is not None and report_call.failed:  # the report and table beside the records the message names
        for i, campaign in enumerate(runs):
            for name in ("campaign.md", "campaign.png", "results.csv"):
                campaign.records.mkdir(parents=True, exist_ok=True)
                shutil.copy2(campaign.result.out / name, campaign.records / name)
            request.node.user_properties.append((f"rig_campaign{i}_kept", str(campaign.records)))
