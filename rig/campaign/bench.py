"""`wiprig bench --campaign`: how fast the campaign engine runs cases, side by side in one run.

The same batch of cases (the default scenario by LQR, its body mass varied, no fault) is run,
in each repeat, four ways:

    G0 bare        run_scenario on each case's scenario in this process: the rig's own cost
    G1 engine      the engine's task (`run_case`: the run, compare's scoring, the row) in this
                   process, through the RunMap a cluster would use (`runner(0)`)
    G2 1 worker    the engine's task on a LocalCluster of one worker (Dask's submit, transfer, collect)
    G3 2 workers   the batch on a LocalCluster of two

Both clusters are started once, before the first repeat, and warmed by one untimed batch each
(a fresh worker imports the rig on its first case), as this process is by one untimed case; the
clusters' start-up is reported apart, as it is paid once per campaign. Every figure is a ratio
of times measured in the same repeat (the median of the repeats): the engine's overhead per case
over a bare run (G1/G0 - 1: scoring the record and making the row; G2/G0 - 1: that and Dask's
submit, transfer and collect, which G2/G1 - 1 isolates), from each case run G0, G1 and G2 in turn
(one case at a time on the worker: Dask's latency per case is counted, not hidden behind the
next case as in a campaign), and the speed-up of two workers over one (the whole batch on each).
It lives here, not in rig.tools.bench, as it measures this package (tools sit below it);
`rig.cli.bench` runs it for `--campaign`.
"""

from __future__ import annotations

import os
import shutil
import statistics
import tempfile
import time
import tomllib
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path
from typing import Any

from rig.campaign.design import Case, cases
from rig.campaign.engine import run_case, runner
from rig.campaign.results import result_row
from rig.campaign.spec import CampaignSpec
from rig.loop.run import run_scenario
from rig.scenario import Scenario
from rig.tools.bench import machine, spread, target_lines
from rig.tools.compare import on_own_bus


@dataclass(frozen=True)
class CampaignPlan:
    repeats: int
    cases: int  # in each batch: an even number, so two workers share it evenly
    sim_s: float  # simulated seconds of each case


CAMPAIGN_FULL = CampaignPlan(repeats=3, cases=8, sim_s=6.0)
CAMPAIGN_QUICK = CampaignPlan(repeats=2, cases=4, sim_s=2.0)
WORKERS = (1, 2)


def batch(plan: CampaignPlan) -> list[Case]:
    """The cases every way runs: LQR on the default scenario, m_body from 8 to 12 kg."""
    spec = CampaignSpec.model_validate(
        {
            "campaign": {
                "scenario": "default",
                "controllers": ["lqr"],
                "samples": plan.cases,
                "method": "random",
                "seed": 1,
                "duration": plan.sim_s,
            },
            "vary": {"plant.m_body": {"uniform": [8.0, 12.0]}},
        }
    )
    return cases(spec)


def bare(case: Case, out: Path) -> None:
    """G0: the case's run alone, recorded as the engine records it (no report.png), then deleted."""
    scenario = on_own_bus(Scenario.model_validate(tomllib.loads(case.scenario)), f"bench-{case.key}")
    run_scenario(scenario, controller=case.controller, out=out / case.case_id, report=False)
    shutil.rmtree(out / case.case_id)


def run_campaign_bench(plan: CampaignPlan, log: Callable[[str], None] = lambda m: None) -> dict[str, Any]:
    """Every measurement of `plan`: the `--json` object of `wiprig bench --campaign`."""
    out: dict[str, Any] = {"plan": asdict(plan), "machine": machine()}
    todo = batch(plan)
    runs: dict[str, list[float]] = {}

    def clock(work: Callable[[], object]) -> float:
        started = time.perf_counter()
        work()
        return time.perf_counter() - started

    def timed(key: str, work: Callable[[], object]) -> float:
        runs.setdefault(key, []).append(clock(work))
        return runs[key][-1]

    def failed(case: Case, why: str) -> dict[str, Any]:
        return result_row(case, "error", error=why)

    with tempfile.TemporaryDirectory(prefix="wiprig-bench-campaign-") as d, ExitStack() as clusters:
        task = partial(run_case, out=d, keep="none")
        maps = {}
        for n in WORKERS:
            log(f"G{n + 1}: starting a LocalCluster of {n} worker(s), then one untimed batch")
            started = time.perf_counter()
            maps[n] = clusters.enter_context(runner(n))
            runs[f"cluster_start_{n}_s"] = [time.perf_counter() - started]
            list(maps[n](task, todo, failed))
        with runner(0) as here:
            bare(todo[0], Path(d))  # this process's first run pays for the imports and the FMU's unpacking
            list(here(task, todo[:1], failed))
            for i in range(plan.repeats):
                log(
                    f"repeat {i + 1}/{plan.repeats}: {len(todo)} cases of {plan.sim_s:g} s, G0 bare, G1 engine, "
                    f"G2 1 worker, G3 2 workers"
                )
                # The overheads: each case three ways in turn, so that a change in the machine's load
                # between two batches falls on all three ways alike and not on one of them; which way
                # goes first rotates from case to case (the one after another run pays for its garbage).
                ways = (
                    lambda c: bare(c, Path(d)),
                    lambda c: list(here(task, [c], failed)),
                    lambda c: list(maps[1](task, [c], failed)),
                )
                each = [[0.0] * len(ways) for _ in todo]
                for k, case in enumerate(todo):
                    for w in ((k + j) % len(ways) for j in range(len(ways))):
                        each[k][w] = clock(partial(ways[w], case))
                g0, g1, g1_dask = (sum(way) for way in zip(*each, strict=True))
                for key, value in (("bare_s", g0), ("engine_s", g1), ("engine_on_dask_s", g1_dask)):
                    runs.setdefault(key, []).append(value)
                g2 = timed("one_worker_s", lambda: list(maps[1](task, todo, failed)))
                g3 = timed("two_workers_s", lambda: list(maps[2](task, todo, failed)))
                runs.setdefault("overhead_in_process", []).append(g1 / g0 - 1)
                runs.setdefault("overhead_one_worker", []).append(g1_dask / g0 - 1)
                runs.setdefault("overhead_of_dask", []).append(g1_dask / g1 - 1)
                runs.setdefault("two_vs_one", []).append(g2 / g3)
    med = {key: statistics.median(values) for key, values in runs.items()}
    out |= {
        "cases": len(todo),
        "bare_case_s": med["bare_s"] / len(todo),
        "engine_case_s": med["engine_s"] / len(todo),
        "one_worker_cases_per_s": len(todo) / med["one_worker_s"],
        "two_workers_cases_per_s": len(todo) / med["two_workers_s"],
        "two_vs_one": med["two_vs_one"],
        "overhead_in_process": med["overhead_in_process"],
        "overhead_one_worker": med["overhead_one_worker"],
        "overhead_of_dask": med["overhead_of_dask"],
        "cluster_start_s": {str(n): med[f"cluster_start_{n}_s"] for n in WORKERS},
        "spread": {key: spread(values) for key, values in runs.items()},
    }
    out["machine"]["load_average_end"] = list(os.getloadavg())
    out["targets"] = [
        {
            "name": "G3/G2 two workers vs one",
            "value": out["two_vs_one"],
            "target": ">= 1.7",
            "pass": out["two_vs_one"] >= 1.7,
        },
        {
            "name": "G2/G1 - 1 Dask's part of it",
            "value": out["overhead_of_dask"],
            "target": "< 0.05",
            "pass": out["overhead_of_dask"] < 0.05,
        },
        {
            "name": "G2/G0 - 1 engine overhead per case",
            "value": out["overhead_one_worker"],
            "target": "< 0.05",
            "pass": out["overhead_one_worker"] < 0.05,
        },
    ]
    return out


def campaign_table(r: dict[str, Any]) -> str:
    """The figures a person reads, then the targets."""
    sp, plan = r["spread"], r["plan"]
    over, two = sp["overhead_one_worker"], sp["two_vs_one"]
    starts = ", ".join(f"{n} worker(s) {s:.1f} s" for n, s in r["cluster_start_s"].items())
    lines = [
        f"machine: {r['machine']}",
        f"plan: {plan}",
        "",
        f"  {r['cases']} cases of {plan['sim_s']:g} s simulated per batch, medians of {plan['repeats']} repeats:",
        f"  G0 bare run per case        {r['bare_case_s']:8.3f} s",
        f"  G1 engine per case, here    {r['engine_case_s']:8.3f} s        overhead {100 * r['overhead_in_process']:+.1f} %",
        (
            f"  G2 1 worker                 {r['one_worker_cases_per_s']:8.3f} cases/s  overhead "
            f"{100 * r['overhead_one_worker']:+.1f} % [{100 * over['min']:+.1f} .. {100 * over['max']:+.1f}]"
        ),
        f"  G2/G1 - 1: Dask's part of the overhead            {100 * r['overhead_of_dask']:+.1f} %",
        (
            f"  G3 2 workers                {r['two_workers_cases_per_s']:8.3f} cases/s  x{r['two_vs_one']:.2f} of one "
            f"[{two['min']:.2f} .. {two['max']:.2f}]"
        ),
        f"  cluster start (once a campaign): {starts}",
    ]
    return "\n".join(lines + target_lines(r["targets"]))
