"""Robustness campaigns: many rig runs over sampled scenario variations, on a Dask cluster.

A campaign file (TOML) names a base scenario, the controllers, the scenario keys that vary
and how (uniform, normal, choice; `ratio_of` another key), the faults a case may draw and the
design (sobol, lhs, random, grid). Each controller runs the same cases; each case is one rig
run, scored as `wiprig compare` scores a run, and one row of OUT/results.csv and
OUT/results.parquet.

- `spec.py`: the file (`load_campaign`, `CampaignSpec`, `Distribution`), validated strictly;
- `design.py`: the cases (`cases`, `Case`), their seeds and keys, every case resolved and
  checked by the scenario layer and the FMU before any runs;
- `engine.py`: the runs on Dask (`run_campaign`, `run_case`), why Dask and how it is set up;
- `preload.py`: what each worker runs as it starts (python-can without MF4 until a case asks);
- `results.py`: the table (`columns`, `read_table`), streamed as the cases finish;
- `stats.py`: Wilson's interval for P(fall), quantiles, P(fall) binned along a key;
- `report.py`: OUT/campaign.md and OUT/campaign.png (`report`): which parameter breaks which
  controller, and where.

The engine's `runner` also carries out `wiprig compare` and `wiprig fault-matrix` (a fixed list
of runs) when they are given --workers or --scheduler.

Only `rig.cli` and `rig.testing` import this package.
"""

from rig.campaign.design import Case, case_seed, cases, design_points, grid_levels
from rig.campaign.engine import CampaignResult, Keep, Tally, run_campaign, run_case, runner
from rig.campaign.report import report
from rig.campaign.results import columns, read_table
from rig.campaign.spec import CampaignError, CampaignSpec, Distribution, load_campaign
from rig.campaign.stats import Interval, wilson

__all__ = [
    "CampaignError",
    "CampaignResult",
    "CampaignSpec",
    "Case",
    "Distribution",
    "Interval",
    "Keep",
    "Tally",
    "case_seed",
    "cases",
    "columns",
    "design_points",
    "grid_levels",
    "load_campaign",
    "read_table",
    "report",
    "run_campaign",
    "run_case",
    "runner",
    "wilson",
]
