"""The design: a campaign file turned into its cases, every one checked before any runs.

A design point is a row of coordinates in [0, 1], one per varied key (a `ratio_of` key's
coordinate draws its factor); each key's distribution maps its coordinate to a value
(`Distribution.at`). The points come from, by `method`:

- `sobol`: scipy.stats.qmc's scrambled Sobol' sequence, seeded from the campaign seed. It covers
  the space evenly with far fewer cases than random draws; `samples` a power of two keeps its
  balance properties (other counts take the first `samples` points).
- `lhs`: scipy.stats.qmc's Latin hypercube: each key's range cut into `samples` equal-probability
  strata, one case in each; good for a few cases over many keys, and for normals.
- `random`: numpy's Generator, seeded from the campaign seed: the plain Monte Carlo baseline.
- `grid`: every combination of evenly spaced levels (`grid_levels`): for plots over one or two
  keys. `samples` is its upper bound.

Each point is run by every controller: the same values, faults and seed, so the controllers
are compared case by case. The seed of case i is drawn from `SeedSequence([campaign seed, i])`
(numpy's way to derive independent streams from a base seed and an index) and is the run's
rig.seed (sensor noise) and fault_seed. The fault entry of case i is drawn by weight from a
stream spawned from the same sequence. All of it is computed here, before any worker is asked,
so the same file gives the same cases whatever the number of workers or the order they finish in.

Every case's scenario is resolved here (`load_scenario` with the case's values as overrides,
then `with_controller`, the way `wiprig compare` runs a law on a scenario; with `[campaign] model
= "nominal"`, the law's `model` keeps the base scenario's value of every varied plant key, so it
designs for the robot on paper and runs on the varied one) and shipped with the case as TOML
text: the scenario layer and the FMU check every case before the first run, and a
worker on another machine needs the package, not the campaign's files. Then each key is tried at
both ends of its range and each pair of keys at the four corners of theirs, so that a file whose
ranges allow a case the FMU refuses (mu_kinetic above mu_static) is refused even when this
sample happens to miss it: another seed or more samples must not turn a valid file invalid.
"""

from __future__ import annotations

import hashlib
import itertools
import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import tomli_w

from can_dbc.bus import INPROC, in_process
from rig.campaign.spec import CampaignError, CampaignSpec, Distribution, Value
from rig.errors import ScenarioError, WiprigError
from rig.scenario import Scenario, load_scenario, scenario_to_toml, scenario_warnings, with_faults
from rig.tools.compare import with_controller


@dataclass(frozen=True)
class Case:
    """One run of a campaign: a controller on one design point.

    `values` are the varied keys' values (a ratio_of key's resolved value, not its factor),
    `faults` the --fault texts drawn for it, `seed` its rig.seed and fault_seed, `scenario` the
    resolved scenario (TOML text, everything but the bus channel, which the run derives from
    `key`), and `key` a hash of that scenario and the seed: what `--resume` matches a row by."""

    case_id: str
    controller: str
    index: int
    values: dict[str, Value]
    faults: list[str]
    seed: int
    key: str
    scenario: str


def case_seed(campaign_seed: int, index: int) -> int:
    """The seed of design point `index`: the same for every controller."""
    return int(np.random.SeedSequence([campaign_seed, index]).generate_state(1)[0])


def grid_levels(spec: CampaignSpec) -> dict[str, int]:
    """Levels per key for a grid: a choice keeps all its values; the other keys share what is
    left of `samples` evenly (floor of its k-th root each), then, in file order, a key gets one
    more level while the product stays within `samples`. A single level is the range's middle."""
    choices = {key: len(law.choice) for key, law in spec.vary.items() if law.choice is not None}
    budget = spec.campaign.samples // math.prod(choices.values())
    if budget < 1:
        raise CampaignError(
            f"{spec.where}: grid: the choices alone make {math.prod(choices.values())} combinations, more "
            f"than samples = {spec.campaign.samples}: raise samples, or use sobol, lhs or random"
        )
    ranges = [key for key in spec.vary if key not in choices]
    each = math.floor(budget ** (1 / len(ranges)) + 1e-9) if ranges else 1
    levels = {key: choices.get(key, each) for key in spec.vary}
    for key in ranges:
        if math.prod(levels.values()) // levels[key] * (levels[key] + 1) <= spec.campaign.samples:
            levels[key] += 1
    return levels


def design_points(spec: CampaignSpec) -> np.ndarray:
    """The design's points, one row each, one column per varied key (in file order), in [0, 1]."""
    n, d, seed = spec.campaign.samples, len(spec.vary), spec.campaign.seed
    method = spec.campaign.method
    if d == 0:  # nothing varies, whatever the method: `samples` cases that differ by their seeds and faults alone
        return np.empty((n, 0))
    if method == "grid":
        levels = grid_levels(spec).values()
        axes = [_grid_axis(law, n_levels) for law, n_levels in zip(spec.vary.values(), levels, strict=True)]
        return np.array(list(itertools.product(*axes)), dtype=float)
    if method == "random":
        return np.random.default_rng(seed).random((n, d))
    from scipy.stats import qmc  # here, not at the top: a worker imports this module for Case, never samples (1 s)

    if method == "lhs":
        return qmc.LatinHypercube(d, seed=seed).random(n)
    with warnings.catch_warnings():  # "balance properties require n to be a power of 2": said in the docs
        warnings.simplefilter("ignore", UserWarning)
        return qmc.Sobol(d, scramble=True, seed=seed).random(n)


def _grid_axis(law: Distribution, levels: int) -> list[float]:
    """A grid key's coordinates: each choice's own share, or `levels` evenly from end to end."""
    if law.choice is not None:
        return [(i + 0.5) / levels for i in range(levels)]
    return [0.5] if levels == 1 else [i / (levels - 1) for i in range(levels)]


def cases(spec: CampaignSpec) -> list[Case]:
    """Every case of the campaign, controller by controller, each resolved and checked (see the
    module docstring); a case the scenario or the FMU refuses is a CampaignError naming it."""
    points = design_points(spec)
    base = _base_document(spec)
    out = []
    for controller in spec.campaign.controllers:
        for index, point in enumerate(points):
            values = point_values(spec, point, base)
            faults = _fault_entry(spec, index)
            seed = case_seed(spec.campaign.seed, index)
            try:
                text = scenario_to_toml(_resolve(spec, controller, values, faults, seed, base))
            except WiprigError as e:
                raise CampaignError(f"{spec.where}: case {index} (controller {controller}): {e}") from None
            key = hashlib.sha256(f"{text}\nseed = {seed}\n".encode()).hexdigest()[:16]
            out.append(Case(f"{controller}/{index:04d}", controller, index, values, faults, seed, key, text))
    _check_ranges(spec, points, base)
    return out


def point_values(spec: CampaignSpec, point: np.ndarray, base: dict[str, Any]) -> dict[str, Value]:
    """The varied keys' values at a design point (in file order); a ratio_of key is its factor
    times the other key's value: that key's value at the point, or the base scenario's."""
    column = {key: j for j, key in enumerate(spec.vary)}
    values: dict[str, Value] = {}
    for key in spec.ordered_keys():
        law = spec.vary[key]
        value = law.at(float(point[column[key]]))
        if law.ratio_of is not None:
            other = values[law.ratio_of] if law.ratio_of in spec.vary else _base_value(spec, base, law.ratio_of, key)
            value = float(value) * float(other)
        values[key] = value
    return {key: values[key] for key in spec.vary}


def _resolve(
    spec: CampaignSpec, controller: str, values: dict[str, Value], faults: list[str], seed: int, base: dict[str, Any]
) -> Scenario:
    """The scenario a case runs: the base scenario with the values as --set overrides, the
    campaign's own settings, the controller (and its tuning, as `wiprig compare` gives it), what
    it believes of the plant (`[campaign] model`) and the faults. A fault that would start after
    the run's end is refused: it never acts. The bus is in-process: the base scenario's own
    when it is one (either gives the same record), else the rig's."""
    interface = base["bus"]["interface"] if in_process(base["bus"]["interface"]) else INPROC
    overrides = [f"{key}={_toml_value(value)}" for key, value in values.items()]
    overrides += [f"rig.seed={seed}", f"fault_seed={seed}", "rig.mode='lockstep'", f"bus.interface={interface!r}"]
    scenario = with_controller(load_scenario(spec.campaign.scenario, overrides), controller, spec.campaign.duration)
    if spec.campaign.model == "nominal":
        scenario = _believing_the_base(scenario, values, base)
    scenario = with_faults(scenario, faults)
    for warning in scenario_warnings(scenario):
        raise ScenarioError(warning)
    return scenario


def _believing_the_base(scenario: Scenario, values: dict[str, Value], base: dict[str, Any]) -> Scenario:
    """`scenario` with its law's `model` holding the base scenario's value of every varied plant
    key: a law designs from its model (controllers.laws.make_law), which is otherwise the plant it
    runs on, so a law given the varied plant would be redesigned for every case. A `model` the
    controller's params give already (a deliberate mismatch in the base scenario) stays as given."""
    nominal = {
        key.removeprefix("plant."): base["plant"][key.removeprefix("plant.")]
        for key in values
        if key.startswith("plant.")
    }
    if not nominal:
        return scenario
    doc = scenario.model_dump()
    params = doc["controller"]["params"]
    params["model"] = {**nominal, **params.get("model", {})}
    return Scenario.model_validate(doc)


def _toml_value(value: Value) -> str:
    """A value as the override parser reads it back exactly (0.1, 3, true, "text")."""
    return tomli_w.dumps({"v": value}).partition("=")[2].strip()


def _fault_entry(spec: CampaignSpec, index: int) -> list[str]:
    """The fault texts design point `index` draws (by weight), the same for every controller."""
    if not spec.faults:
        return []
    stream = np.random.SeedSequence([spec.campaign.seed, index]).spawn(1)[0]
    weights = np.array([entry.weight for entry in spec.faults])
    return list(spec.faults[int(np.random.default_rng(stream).choice(len(weights), p=weights / weights.sum()))].faults)


def _base_document(spec: CampaignSpec) -> dict[str, Any]:
    """The base scenario's values, once its every [[faults]] entry is known to parse (also those
    no case happens to draw: a file is checked whole)."""
    try:
        base = load_scenario(spec.campaign.scenario)
    except WiprigError as e:
        raise CampaignError(f"{spec.where}: [campaign] scenario: {e}") from None
    for i, entry in enumerate(spec.faults):
        try:
            with_faults(base, entry.faults)
        except WiprigError as e:
            raise CampaignError(f"{spec.where}: [[faults]] {i}: {e}") from None
    return base.model_dump()


def _base_value(spec: CampaignSpec, base: dict[str, Any], dotted: str, key: str) -> float:
    """The base scenario's value of `dotted`, which `key` is a ratio of."""
    node: Any = base
    for part in dotted.split("."):
        if isinstance(node, list) and part.isdigit() and int(part) < len(node):
            node = node[int(part)]
        elif isinstance(node, dict) and part in node:
            node = node[part]
        else:
            raise CampaignError(f"{spec.where}: vary: {key} is a ratio of {dotted}, which is not a scenario key")
    if isinstance(node, bool) or not isinstance(node, int | float):
        raise CampaignError(f"{spec.where}: vary: {key} is a ratio of {dotted}, which is {node!r}, not a number")
    return float(node)


def _check_ranges(spec: CampaignSpec, points: np.ndarray, base: dict[str, Any]) -> None:
    """Each key at both ends of its range, then each pair at its four corners, the other keys
    at the middle of theirs. The ends are a bounded range's own; a normal without min and max
    has none, so its most extreme sampled values stand in. Pairs, not every corner: the FMU's
    rules relate two parameters at most (mu_kinetic <= mu_static), and 2^k corners of k keys
    would be more runs than the campaign; every case is checked itself besides."""
    keys = list(spec.vary)
    ends = [_ends(spec.vary[key], points[:, j]) for j, key in enumerate(keys)]
    middle = np.full(len(keys), 0.5)
    trials = [((j,), (u,)) for j in range(len(keys)) for u in ends[j]]
    pairs = itertools.combinations(range(len(keys)), 2)
    trials += [((i, j), (a, b)) for i, j in pairs for a in ends[i] for b in ends[j]]
    for columns, coordinates in trials:
        point = middle.copy()
        point[list(columns)] = coordinates
        values = point_values(spec, point, base)
        try:
            _resolve(spec, spec.campaign.controllers[0], values, [], 0, base)
        except WiprigError as e:
            named = " with ".join(f"{keys[j]} = {values[keys[j]]!r}" for j in columns)
            if len(columns) == 1:
                raise CampaignError(f"{spec.where}: {named} (an end of its range): {e}") from None
            raise CampaignError(
                f"{spec.where}: {named} (ends of their ranges, which the cases may reach): {e}; "
                "vary one ratio_of the other, or narrow the ranges"
            ) from None


def _ends(law: Distribution, column: np.ndarray) -> tuple[float, float]:
    """The coordinates of a key's two ends: a choice's smallest and largest value (its first and
    last when they are not numbers), a bounded range's ends, or a normal's most extreme cases."""
    if law.choice is not None:
        share = [(i + 0.5) / len(law.choice) for i in range(len(law.choice))]
        if law.value_type() in (float, int):
            order = np.argsort(law.choice)
            return share[order[0]], share[order[-1]]
        return share[0], share[-1]
    if law.bounded:
        return 0.0, 1.0
    return float(column.min()), float(column.max())
