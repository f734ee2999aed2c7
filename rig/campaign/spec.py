"""A campaign file: which scenario, which controllers, which keys vary and how, which faults.

    [campaign]                      # the base scenario, the controllers, the design
    scenario = "default"
    controllers = ["lqr", "pid"]
    samples = 64
    method = "sobol"                # random | sobol | lhs | grid
    seed = 1
    duration = 8.0
    model = "nominal"               # the laws design for the base scenario's robot (or "case": for each case's)
    [vary]                          # dotted scenario keys, as --set writes them
    "plant.m_body" = { uniform = [8.0, 14.0] }
    "plant.mu_kinetic" = { ratio_of = "plant.mu_static", uniform = [0.6, 0.95] }
    [[faults]]                      # each case draws one entry, by weight
    weight = 1
    faults = ["bus_off:t=3+0.3"]

Validation is as strict as a scenario's (pydantic, unknown and ill-typed fields are errors that
name them) for the same reason: a misspelt key silently ignored makes a study of the wrong
robot. What the file alone can decide is checked here (ranges, types, controllers, fault texts,
which method fits which distribution); what needs the scenario (its keys, the fault texts, the
FMU's rules across keys) is checked by `rig.campaign.design.cases`, on every case, before anything runs.

A key that must stay consistent with another (the FMU takes mu_kinetic <= mu_static only) is
varied `ratio_of` the other: its value is the sampled factor times the other key's value. A
value is never clipped to make a case valid: a clipped study piles its cases on a boundary
nobody chose, so an inconsistent file is refused instead.
"""

from __future__ import annotations

import hashlib
import math
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    NonNegativeInt,
    PositiveFloat,
    PositiveInt,
    PrivateAttr,
    ValidationError,
    model_validator,
)
from scipy.special import ndtr, ndtri

from controllers.laws import law_class
from rig.errors import WiprigError

Value = float | int | str | bool
"""A varied key's value: plain, so that a row, a CSV cell and a TOML override all hold it as is."""

NEGLIGIBLE = 1e-9  # a normal with less of its probability than this between min and max is a mistake

Pair = Annotated[list[float], Field(min_length=2, max_length=2)]

OWNED = {
    "rig.seed": "the case seeds derive from [campaign] seed",
    "fault_seed": "the case seeds derive from [campaign] seed",
    "rig.telemetry": "campaign runs publish nothing (no Zenoh session, no multicast)",
    "rig.mode": "campaign runs are lockstep (deterministic, as fast as the worker goes)",
    "bus.interface": "each case runs on its own in-process bus",
    "bus.channel": "each case runs on its own in-process bus",
    "controller.name": "[campaign] controllers names them",
}
"""Scenario keys the campaign sets itself, and why a file may not vary them."""


class CampaignError(WiprigError, ValueError):
    """A campaign that cannot be run; the message is one line naming the file, the case or the key."""


class _Strict(BaseModel):
    """A campaign table: unknown keys are errors, no silent coercion ("1" is not 1)."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class Distribution(_Strict):
    """How one key varies: exactly one of `uniform = [low, high]`, `normal = [mean, sd]` (cut
    to [min, max] when given: a truncated normal, whose cases keep the normal's shape inside
    the bounds rather than piling up on them) or `choice = [values...]` (equally likely). With
    `ratio_of = "other.key"`, the drawn number is a factor on the other key's value."""

    uniform: Pair | None = None
    normal: Pair | None = None
    choice: list[Any] | None = Field(None, min_length=1)  # its types are checked below, for one clear message
    min: float | None = None
    max: float | None = None
    ratio_of: str | None = None

    @model_validator(mode="after")
    def _one_consistent_law(self) -> Distribution:
        given = [name for name in ("uniform", "normal", "choice") if getattr(self, name) is not None]
        if len(given) != 1:
            raise ValueError(f"give exactly one of uniform, normal or choice, not {given or 'none'}")
        if self.uniform is not None and self.uniform[0] > self.uniform[1]:
            raise ValueError(f"uniform = {self.uniform}: the low end is above the high end")
        if (self.min is not None or self.max is not None) and self.normal is None:
            raise ValueError("min and max bound a normal; a uniform's range is its own, a choice's its values")
        if self.min is not None and self.max is not None and self.min > self.max:
            raise ValueError(f"min = {self.min:g} is above max = {self.max:g}")
        if self.normal is not None:
            if not self.normal[1] >= 0:
                raise ValueError(f"normal = {self.normal}: the standard deviation (the second number) must be >= 0")
            if self._normal_share() < NEGLIGIBLE:
                raise ValueError(f"normal = {self.normal} has next to nothing between min and max: widen them")
        if self.choice is not None:
            kind = self._choice_kind()  # one kind of value, or the error that says so
            if self.ratio_of is not None and kind not in (float, int):
                raise ValueError(f"choice = {self.choice}: a ratio_of factor must be a number")
        return self

    @property
    def bounded(self) -> bool:
        """Whether the range has two finite ends (a normal only with min and max)."""
        return self.normal is None or (self.min is not None and self.max is not None)

    def value_type(self) -> type:
        """The column's type: a choice's kind of value; float for the others (a ratio_of key's
        value is a factor times another value, whatever the factors are)."""
        return self._choice_kind() if self.choice is not None and self.ratio_of is None else float

    def _choice_kind(self) -> type:
        """The one kind of value the choice holds: int (whole numbers only), float, str or bool."""
        assert self.choice is not None
        kinds = {bool if isinstance(v, bool) else float if isinstance(v, int | float) else type(v) for v in self.choice}
        if not kinds <= {bool, float, str} or len(kinds) != 1:
            raise ValueError(f"choice = {self.choice}: the values must all be numbers, all strings or all booleans")
        if kinds == {float} and all(isinstance(v, int) for v in self.choice):
            return int
        return kinds.pop()

    def at(self, u: float) -> Value:
        """The value at coordinate u in [0, 1]: where a design point (a Sobol', LHS, random or
        grid coordinate) lands. A uniform's affine map; a normal's inverse distribution function,
        over [min, max] only when given; a choice's u-th share of its values."""
        if self.uniform is not None:
            low, high = self.uniform
            return low + u * (high - low)
        if self.normal is not None:
            mean, sd = self.normal
            if sd == 0:
                return mean
            low, high = self._normal_cdf_bounds()
            value = float(mean + sd * ndtri(low + u * (high - low)))
            # ndtri(ndtr(x)) is x within round-off, which may put it a hair outside [min, max]
            low_end, high_end = -math.inf if self.min is None else self.min, math.inf if self.max is None else self.max
            return min(max(value, low_end), high_end)
        assert self.choice is not None
        value = self.choice[min(int(u * len(self.choice)), len(self.choice) - 1)]
        return float(value) if self.value_type() is float else value

    def _normal_cdf_bounds(self) -> tuple[float, float]:
        """The normal's distribution function at min and at max (0 and 1 without them)."""
        assert self.normal is not None
        mean, sd = self.normal
        return (
            0.0 if self.min is None else float(ndtr((self.min - mean) / sd)),
            1.0 if self.max is None else float(ndtr((self.max - mean) / sd)),
        )

    def _normal_share(self) -> float:
        """The normal's probability between min and max (for sd 0: 1 if the mean is inside, else 0)."""
        assert self.normal is not None
        mean, sd = self.normal
        if sd == 0:
            return float((self.min is None or self.min <= mean) and (self.max is None or mean <= self.max))
        low, high = self._normal_cdf_bounds()
        return high - low


class CampaignTable(_Strict):
    scenario: str = Field("default", min_length=1)  # a shipped scenario's name, or a file (beside the campaign file)
    controllers: list[str] = Field(min_length=1)
    samples: PositiveInt
    method: Literal["random", "sobol", "lhs", "grid"] = "sobol"
    seed: NonNegativeInt = 0
    duration: PositiveFloat | None = None  # rig.duration of every run; default: the scenario's
    # What the controllers believe of the plant: "nominal", the base scenario's robot (a law designs
    # for the robot on paper and runs on the varied one: what robustness means), or "case", each
    # case's own varied plant (a law that knows its robot exactly: a study of the design, not of
    # its robustness). A law takes its model from the scenario's [plant] unless told otherwise.
    model: Literal["nominal", "case"] = "nominal"

    @model_validator(mode="after")
    def _known_controllers(self) -> CampaignTable:
        for name in self.controllers:
            if name == "external":
                raise ValueError("controllers: 'external' serves a node on the bus; a campaign runs laws in process")
            law_class(name)  # ControllerError (a ValueError): unknown, with the names there are
        if len(set(self.controllers)) != len(self.controllers):
            raise ValueError(f"controllers: {self.controllers} names a controller twice")
        return self


class FaultEntry(_Strict):
    """One entry a case may draw: a list of --fault texts (none: a fault-free case), by weight.
    The texts are parsed with the base scenario (`rig.campaign.design`), as `--fault` is."""

    weight: PositiveFloat = 1.0
    faults: list[str] = []


class CampaignSpec(_Strict):
    """A validated campaign file. `source` and `sha256` say which file it came from (a resumed
    campaign must be the same file: the cases already run are only valid for it)."""

    campaign: CampaignTable
    vary: dict[str, Distribution] = {}
    faults: list[FaultEntry] = []

    _source: Path | None = PrivateAttr(None)
    _sha256: str = PrivateAttr("")

    @model_validator(mode="after")
    def _keys_the_campaign_may_vary(self) -> CampaignSpec:
        for key, law in self.vary.items():
            if not all(key.split(".")):
                raise ValueError(f"vary: {key!r} is not a scenario key: a part between its dots is empty")
            if key in OWNED:
                raise ValueError(f"vary: {key} cannot be varied: {OWNED[key]}")
            if key == "rig.duration" and self.campaign.duration is not None:
                raise ValueError("vary: rig.duration is varied and [campaign] duration fixes it: give one of them")
            if self.campaign.method == "grid" and law.normal is not None:
                raise ValueError(
                    f"vary: {key} is a normal, and a grid spaces levels evenly over a range: a normal has "
                    "no even levels (its quantiles would be a stratified sample, not a grid); vary it "
                    "uniform for a grid, or use method lhs for a stratified normal"
                )
        self.ordered_keys()  # no ratio_of cycle
        return self

    def ordered_keys(self) -> list[str]:
        """The varied keys in file order, each after the key it is a ratio of (resolved first)."""
        order: list[str] = []

        def visit(key: str, chain: tuple[str, ...]) -> None:
            if key in chain:
                raise ValueError(f"vary: ratio_of goes round in a circle: {' -> '.join([*chain, key])}")
            target = self.vary[key].ratio_of
            if target == key:
                raise ValueError(f"vary: {key} is a ratio of itself")
            if target in self.vary:
                if self.vary[target].value_type() not in (float, int):
                    raise ValueError(f"vary: {key} is a ratio of {target}, which is not a number")
                visit(target, (*chain, key))
            if key not in order:
                order.append(key)

        for key in self.vary:
            visit(key, ())
        return order

    @property
    def source(self) -> Path | None:
        return self._source

    @property
    def sha256(self) -> str:
        return self._sha256

    @property
    def where(self) -> str:
        """How errors name it: `campaign FILE`."""
        return f"campaign {self._source}" if self._source else "campaign"


def load_campaign(path: str | Path) -> CampaignSpec:
    """The campaign file at `path`, validated; a scenario given as a relative file is found beside it."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise CampaignError(f"campaign {path}: cannot be read: {e.strerror or e}") from None
    try:
        doc = tomllib.loads(data.decode())
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise CampaignError(f"campaign {path}: not valid TOML: {e}") from None
    scenario = doc.get("campaign", {}).get("scenario") if isinstance(doc.get("campaign"), dict) else None
    if isinstance(scenario, str) and ("/" in scenario or scenario.endswith(".toml")):  # a file, not a shipped name
        doc["campaign"]["scenario"] = str(path.parent / scenario)  # an absolute one stays as it is
    try:
        spec = CampaignSpec.model_validate(doc)
    except ValidationError as e:
        raise CampaignError(f"campaign {path}: " + "; ".join(_describe(err) for err in e.errors())) from None
    spec._source = path
    spec._sha256 = hashlib.sha256(data).hexdigest()
    return spec


def _describe(error: Any) -> str:
    """One pydantic error as `field vary."plant.m_body".uniform: ...`, on one line."""
    loc = ".".join(f'"{part}"' if "." in str(part) else str(part) for part in error["loc"])
    if error["type"] == "extra_forbidden":
        return f"unknown field {loc}"
    message = str(error["ctx"]["error"]) if error["type"] == "value_error" else error["msg"]
    return f"{loc}: {message}" if loc else message
