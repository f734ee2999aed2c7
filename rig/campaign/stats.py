"""The statistics a campaign's report and requirements rest on: a proportion's confidence
interval, quantiles, and P(fall) binned along a varied key.

A campaign estimates P(fall) from a few hundred cases, and the interesting controllers fall
rarely: 0, 1 or 2 falls in 128 cases. The interval is therefore Wilson's score interval
(Wilson 1927; recommended over the others by Brown, Cai & DasGupta 2001 and Newcombe 1998),
not the textbook normal approximation p +/- z sqrt(p (1 - p) / n): at 0 falls (or n) that one
has zero width ([0, 0]: "never falls", from any number of cases) and elsewhere near 0 it
reaches below 0 and covers the true value far less often than it says. Wilson's interval is the
set of p a score test does not reject; it stays within [0, 1] and keeps a width at 0 and n
(0 of 128 is [0, 2.9 %], 0 of 20 is [0, 16.1 %]), so "below 2 % at 95 %" is a claim that
needs enough cases to be made.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtri


@dataclass(frozen=True)
class Interval:
    """k events in n trials: the estimate k/n and its two-sided Wilson interval [low, high]."""

    k: int
    n: int
    low: float
    high: float
    confidence: float

    @property
    def p(self) -> float:
        """k/n; nan for no trials."""
        return self.k / self.n if self.n else math.nan

    def __str__(self) -> str:
        """`3/128 = 2.3 % [0.8, 6.7] %`, the interval at its confidence."""
        if not self.n:
            return "0/0 (no cases)"
        return f"{self.k}/{self.n} = {100 * self.p:.1f} % [{100 * self.low:.1f}, {100 * self.high:.1f}] %"


def wilson(k: int, n: int, confidence: float = 0.95) -> Interval:
    """Wilson's score interval for k successes in n trials, two-sided at `confidence`:
    centre (p + z^2 / 2n) / (1 + z^2 / n), half-width z / (1 + z^2 / n) sqrt(p (1 - p) / n +
    z^2 / 4n^2), with z the normal quantile at 1 - (1 - confidence) / 2. It keeps a width at
    k = 0 and k = n, where the normal approximation collapses to a point (module docstring).
    No trials: [0, 1], nothing known."""
    if not 0 <= k <= n:
        raise ValueError(f"{k} events in {n} trials: need 0 <= k <= n")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence {confidence}: must be between 0 and 1")
    if n == 0:
        return Interval(0, 0, 0.0, 1.0, confidence)
    z = z_score(confidence)
    p, z2 = k / n, z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    low, high = max(0.0, centre - half), min(1.0, centre + half)
    return Interval(k, n, 0.0 if k == 0 else low, 1.0 if k == n else high, confidence)  # exact ends, no round-off


def z_score(confidence: float) -> float:
    """The normal quantile of a two-sided interval at `confidence` (1.96 at 95 %)."""
    return float(ndtri(1 - (1 - confidence) / 2))


def cases_to_show(bound: float, confidence: float = 0.95) -> int:
    """The fewest cases that, none falling, put the upper Wilson bound below `bound`: at k = 0 the
    bound is z^2 / (n + z^2), below `bound` once n > z^2 (1 - bound) / bound (189 for 2 % at 95 %)."""
    z = z_score(confidence)
    return math.floor(z * z * (1 - bound) / bound) + 1


def quantiles(values: Sequence[float | None], qs: Sequence[float] = (0.5, 0.95, 1.0)) -> list[float]:
    """The qs-quantiles of the values that are there (None and nan left out; nan each when none
    is): the smallest value with at least a share q of the values at or below it (numpy's
    "inverted_cdf"), so that every quantile is one case's value, a case whose record can be
    looked at, and an infinite value (a tilt that never settled) is a worst case, not a nan of
    interpolation."""
    x = np.asarray([v for v in values if v is not None and not math.isnan(v)], dtype=float)
    if not len(x):
        return [math.nan] * len(qs)
    return [float(np.quantile(x, q, method="inverted_cdf")) for q in qs]


@dataclass(frozen=True)
class Bin:
    """The cases whose value of a key is in [low, high] (or equals `level`, for a key of a few
    values): their P(fall) and the worst value of a metric among those that stayed up."""

    label: str
    low: float
    high: float
    fall: Interval
    worst: float


def bins(
    values: Sequence[float | str],
    fell: Sequence[bool],
    metric: Sequence[float | None],
    count: int = 4,
    confidence: float = 0.95,
) -> list[Bin]:
    """The cases in `count` bins of equal numbers of cases (quantile edges: each bin's interval is
    as narrow as the others', where equal widths would leave some nearly empty). A key of at
    most `count` distinct values (a choice, the fault drawn) gets a bin per value. `metric[i]`
    is None for a case whose figure does not count (it fell)."""
    distinct = sorted(set(values), key=str)
    if len(distinct) <= count or not all(isinstance(v, int | float) for v in distinct):
        groups = [
            (
                str(v),
                *(2 * [float(v) if isinstance(v, int | float) else math.nan]),
                [i for i, x in enumerate(values) if x == v],
            )
            for v in distinct
        ]
    else:
        x = np.asarray(values, dtype=float)
        edges = np.quantile(x, np.linspace(0, 1, count + 1))
        which = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, count - 1)
        groups = [
            (
                f"{edges[j]:.3g} .. {edges[j + 1]:.3g}",
                float(edges[j]),
                float(edges[j + 1]),
                list(np.flatnonzero(which == j)),
            )
            for j in range(count)
        ]
    out = []
    for label, low, high, members in groups:
        falls = sum(bool(fell[i]) for i in members)
        figures = [metric[i] for i in members if metric[i] is not None]
        out.append(Bin(label, low, high, wilson(falls, len(members), confidence), max(figures, default=math.nan)))
    return out


@dataclass(frozen=True)
class Influence:
    """How much a key moves P(fall): the spread (highest minus lowest binned P(fall)), the bins
    at both ends, and whether their intervals overlap (then the spread may be the sample's)."""

    key: str
    spread: float
    worst: Bin
    best: Bin
    bins: list[Bin]

    @property
    def within_noise(self) -> bool:
        return self.worst.fall.low <= self.best.fall.high


def influence(key: str, key_bins: list[Bin]) -> Influence:
    """A key's spread of binned P(fall) over its bins that hold cases."""
    held = [b for b in key_bins if b.fall.n]
    worst = max(held, key=lambda b: b.fall.p)
    best = min(held, key=lambda b: b.fall.p)
    return Influence(key, worst.fall.p - best.fall.p, worst, best, key_bins)


def ranked(influences: list[Influence]) -> list[Influence]:
    """The keys that matter most first: by spread, then (a tie, often all 0) by the worst bin's
    upper bound, then by name."""
    return sorted(influences, key=lambda i: (-i.spread, -i.worst.fall.high, i.key))
