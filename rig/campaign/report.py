"""campaign.md and campaign.png: which parameter breaks which controller, and where.

Made from a campaign's folder alone (`report(OUT)`): OUT/campaign.toml (the campaign as run)
and OUT/results.csv (every finished case: an interrupted campaign reports what it has). For
each controller:

- P(fall): the share of its cases that fell, among those whose run finished (a run that ended
  with an error is no evidence either way: counted apart), with Wilson's 95 % score interval
  (rig.campaign.stats: it keeps a width at 0 and n falls, where the normal approximation says
  [0, 0]);
- the tracking figures over the cases that stayed up (a fallen robot's tilt is the floor's):
  p50, p95 and max;
- for each varied key, P(fall) in four bins of equal numbers of cases, each with its interval,
  and the worst tilt after the settling time in each bin; the fault drawn is a key too (no fault
  against a fault; and each fault on its own);
- the keys ranked by the spread of their binned P(fall) (highest bin minus lowest), flagged
  "within noise" when the two bins' intervals overlap, and a map of every case over the
  controller's two top keys, coloured by outcome.

The figure is drawn on matplotlib's Agg canvas (no pyplot); each axes is labelled with its
panel's name (`p_fall`, `p_fall:KEY`, `worst:KEY`, `faults`, `map:CONTROLLER`), which is how a
test knows what it holds.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from rig.campaign.results import outcome, read_table
from rig.campaign.spec import CampaignError, CampaignSpec
from rig.campaign.stats import Bin, Influence, Interval, bins, influence, quantiles, ranked, wilson
from rig.loop.run import SETTLING_TIME
from rig.record.files import replace_file
from rig.tools.compare import FIGURES

CONFIDENCE = 0.95
BINS = 4
HEADLINE = "tilt_max_settled"  # the worst figure shown against each key: the largest lean once settled
_COMPARED = {key: (label, fmt) for key, label, fmt in FIGURES}  # compare's labels, one place for both
METRICS = (  # (column, what it is, format): the tracking figures of the cases that stayed up
    ("tilt_max_settled", f"max tilt after {SETTLING_TIME:g} s [rad]", ".4f"),
    ("tilt_rms_settled", f"RMS tilt after {SETTLING_TIME:g} s [rad]", ".4f"),
    ("tilt_max", "max tilt, whole run [rad]", ".3f"),
    ("settling_time", *_COMPARED["tilt_settling"]),
    *((key, *_COMPARED[key]) for key in ("heading_rms", "velocity_rms", "torque_peak", "friction_peak")),
)
FAULTS = "faults"  # the column of the fault drawn, and its name as a key
NO_FAULT = "no fault"
WORST_SHOWN = 5  # worst cases listed per controller


@dataclass
class Controller:
    """One controller's cases and what they say."""

    name: str
    rows: list[dict[str, Any]]
    fall: Interval
    errors: int
    influences: list[Influence]  # ranked, the key that matters most first

    def up(self) -> list[dict[str, Any]]:
        return [r for r in self.rows if outcome(r) == "up"]


@dataclass
class Study:
    """A campaign folder read back: the campaign as run, and its controllers' findings."""

    out: Path
    spec: CampaignSpec
    design: dict[str, Any]
    keys: list[str]  # the numeric varied keys, in file order
    controllers: list[Controller]


def load_study(out: str | Path, confidence: float = CONFIDENCE) -> Study:
    """OUT's campaign.toml and results.csv, per controller: P(fall), errors, ranked keys."""
    out = Path(out)
    manifest, csv = out / "campaign.toml", out / "results.csv"
    if not manifest.is_file() or not csv.is_file():
        raise CampaignError(f"{out}: no campaign.toml and results.csv there: not a campaign's folder")
    doc = tomllib.loads(manifest.read_text())
    spec = CampaignSpec.model_validate({k: doc[k] for k in ("campaign", "vary", "faults") if k in doc})
    rows = read_table(csv, spec).to_pylist()
    keys = [k for k, law in spec.vary.items() if law.value_type() in (float, int) and len({r[k] for r in rows}) > 1]
    studied = []
    for name in spec.campaign.controllers:
        mine = [r for r in rows if r["controller"] == name]
        ran = [r for r in mine if outcome(r) != "error"]
        fall = wilson(sum(r["fell"] for r in ran), len(ran), confidence)
        ranking = [influence(k, _bins(ran, k, confidence)) for k in keys]
        if spec.faults and ran:
            ranking.append(influence(FAULTS, _bins(ran, FAULTS, confidence, each_fault=False)))
        studied.append(Controller(name, mine, fall, len(mine) - len(ran), ranked(ranking) if ran else []))
    return Study(out, spec, doc.get("design", {}), keys, studied)


def _bins(rows: list[dict[str, Any]], key: str, confidence: float, each_fault: bool = True) -> list[Bin]:
    """P(fall) and the worst headline figure binned along `key`; the fault drawn is one bin per
    entry (`each_fault`) or two: no fault, a fault."""
    if key == FAULTS and each_fault:
        values = [r[FAULTS] or NO_FAULT for r in rows]
    elif key == FAULTS:
        values = ["a fault" if r[FAULTS] else NO_FAULT for r in rows]
    else:
        values = [r[key] for r in rows]
    worst = [None if r["fell"] else r[HEADLINE] for r in rows]
    count = len(rows) if key == FAULTS else BINS
    return bins(values, [r["fell"] for r in rows], worst, count, confidence)


def report(out: str | Path, confidence: float = CONFIDENCE) -> Path:
    """Write OUT/campaign.md and OUT/campaign.png from OUT's table (see the module docstring);
    the path of campaign.md."""
    study = load_study(out, confidence)
    md, png = study.out / "campaign.md", study.out / "campaign.png"
    replace_file(md, lambda p: p.write_text(markdown(study)))
    figure = draw_study(study)
    replace_file(png, lambda p: figure.savefig(p, dpi=90, format="png"))
    return md


# -- campaign.md ------------------------------------------------------------------------------------


def markdown(study: Study) -> str:
    c = study.spec.campaign
    n = sum(len(x.rows) for x in study.controllers)
    planned = study.design.get("cases", n)
    conf = f"{100 * study.controllers[0].fall.confidence:g} %" if study.controllers else "95 %"
    varied = ", ".join(f"`{k}` {_law(v)}" for k, v in study.spec.vary.items()) or "nothing"
    lines = [
        f"# Campaign `{study.out.name}`: {n} of {planned} cases" + ("" if n == planned else " (the rest did not run)"),
        "",
        f"Scenario `{c.scenario}`; {', '.join(c.controllers)} on the same design points ({c.method}, seed {c.seed}"
        + (f", {c.duration:g} s each" if c.duration else "")
        + f"); the laws' model: `{c.model}` "
        + (
            "(each law designs for the base scenario's robot and runs on the varied one)."
            if c.model == "nominal"
            else "(each law designs for its case's own robot)."
        )
        + f" Varied: {varied}."
        + (f" Faults: {len(study.spec.faults)} entries drawn by weight." if study.spec.faults else ""),
        "",
        (
            "P(fall) is the share of a controller's cases that fell among those whose run finished (a run that ended "
            f"with an error is counted apart, as no evidence either way). Intervals are {conf} Wilson score intervals: "
            "unlike the normal approximation p +/- z sqrt(p(1-p)/n), which at 0 falls (or all) collapses to a point "
            "and near 0 reaches below it, Wilson's stays within [0, 1] and keeps a width, so 0 falls in n cases reads "
            "as an upper bound, not as never. Tracking figures are over the cases that stayed up."
        ),
        "",
        "## Findings",
        "",
        *(f"- {_finding(x)}" for x in study.controllers),
        "",
        "## P(fall) per controller",
        "",
        "| controller | cases | fell | errors | P(fall) | interval | the key that matters most |",
        "|---|---|---|---|---|---|---|",
    ]
    for x in study.controllers:
        top = x.influences[0] if x.influences and x.influences[0].spread > 0 else None  # none moves it: no key
        lines.append(
            f"| {x.name} | {len(x.rows)} | {x.fall.k} | {x.errors} | {_pct(x.fall.p)} | "
            f"[{_pct(x.fall.low)}, {_pct(x.fall.high)}] | {_spread(top) if top else 'none'} |"
        )
    lines += [
        "",
        "## Tracking over the cases that stayed up: p50 / p95 / max",
        "",
        "| controller | up | " + " | ".join(h for _, h, _ in METRICS) + " |",
        "|---|---|" + "---|" * len(METRICS),
    ]
    for x in study.controllers:
        up = x.up()
        cells = [" / ".join(_num(q, fmt) for q in quantiles([r[col] for r in up])) for col, _, fmt in METRICS]
        lines.append(f"| {x.name} | {len(up)} | " + " | ".join(cells) + " |")
    ranks = len(study.keys) + bool(study.spec.faults)
    lines += [
        "",
        "## The keys ranked: spread of the binned P(fall)",
        "",
        (
            f"Each key's cases in {BINS} bins of equal counts (the fault drawn: none against one); the spread is "
            "the highest bin's P(fall) minus the lowest's, *within noise* when their intervals overlap."
        ),
        "",
        "| controller | " + " | ".join(f"#{i + 1}" for i in range(ranks)) + " |",
        "|---|" + "---|" * ranks,
    ]
    for x in study.controllers:
        lines.append(f"| {x.name} | " + " | ".join(_spread(i) for i in x.influences) + " |")
    lines += [
        "",
        f"## P(fall) and the worst {HEADLINE} against each key",
        "",
        (
            f"Per bin: P(fall) with its interval; then `w` the largest {METRICS[0][1]} among the bin's cases "
            "that stayed up."
        ),
        "",
    ]
    for key in [*study.keys, *([FAULTS] if study.spec.faults else [])]:
        lines += [*_key_table(study, key), ""]
    lines += [
        "## Worst cases",
        "",
        (
            f"Per controller: its falls first (earliest first), then its largest {HEADLINE}; "
            f"records of falls and errors are kept under `{study.out / 'runs'}`."
        ),
        "",
    ]
    for x in study.controllers:
        lines += [f"- **{x.name}**: " + ("; ".join(_case(study, r) for r in worst_cases(x.rows)) or "none")]
    lines += [
        "",
        (
            "campaign.png: P(fall) per controller; per key its binned P(fall) and worst tilt; P(fall) per "
            "fault; per controller a map of its cases over its two top keys (green up, red fell, grey error; a "
            "cross for a case with a fault)."
        ),
    ]
    return "\n".join(lines) + "\n"


def worst_cases(
    rows: Sequence[dict[str, Any]], count: int = WORST_SHOWN, metric: str = HEADLINE
) -> list[dict[str, Any]]:
    """The worst `count` rows: falls (earliest first), then errors, then the largest `metric`."""

    def badness(r: dict[str, Any]) -> tuple[int, float]:
        value = r[metric]
        if outcome(r) == "fell":
            return (0, r["fall_time"] if r["fall_time"] is not None else 0.0)
        return (1, 0.0) if outcome(r) == "error" else (2, -(value if value is not None else -math.inf))

    return sorted(rows, key=badness)[:count]


def _finding(x: Controller) -> str:
    """One line: the controller's P(fall), its top key and where along it, the faults it falls with."""
    text = f"**{x.name}**: P(fall) {x.fall}" + (f", and {x.errors} run(s) ended with an error" if x.errors else "")
    numeric = [i for i in x.influences if i.key != FAULTS]
    if numeric and numeric[0].spread > 0:
        top = numeric[0]
        text += (
            f". Matters most: `{top.key}`, P(fall) {top.worst.fall} at {top.worst.label} against "
            f"{top.best.fall} at {top.best.label}" + (" (within noise)" if top.within_noise else "")
        )
    elif numeric:
        text += ". No varied key moves its P(fall)"
    by_fault = [
        b
        for b in _bins([r for r in x.rows if outcome(r) != "error"], FAULTS, x.fall.confidence)
        if b.fall.k and b.label != NO_FAULT
    ]
    if by_fault:
        by_fault.sort(key=lambda b: -b.fall.p)
        text += ". Falls with the faults " + ", ".join(f"`{b.label}` ({b.fall.k}/{b.fall.n})" for b in by_fault)
    return text + "."


def _key_table(study: Study, key: str) -> list[str]:
    """A key's bins (rows) by controller (columns); per fault entry for the faults."""
    per = {
        x.name: _bins([r for r in x.rows if outcome(r) != "error"], key, x.fall.confidence) for x in study.controllers
    }
    labels = list(dict.fromkeys(b.label for bs in per.values() for b in bs))
    lines = [
        f"### `{key}`" + (" (each entry; a few cases each: read the interval)" if key == FAULTS else ""),
        "",
        "| bin | " + " | ".join(per) + " |",
        "|---|" + "---|" * len(per),
    ]
    for label in labels:
        cells = []
        for bs in per.values():
            b = next((b for b in bs if b.label == label), None)
            cells.append("-" if b is None else f"{b.fall} w {_num(b.worst, '.3g')}")
        lines.append(f"| {'`' + label + '`' if key == FAULTS else label} | " + " | ".join(cells) + " |")
    return lines


def _case(study: Study, r: dict[str, Any]) -> str:
    values = ", ".join(f"{k.split('.')[-1]} {r[k]:.3g}" for k in study.keys)
    how = outcome(r)
    if how == "fell":
        what = f"fell at {r['fall_time']:.2f} s"
    else:
        what = f"{r['status']}: {r['error']}" if how == "error" else f"{HEADLINE} {_num(r[HEADLINE], '.4f')}"
    record = study.out / "runs" / r["case_id"]
    kept = f" ({record})" if record.is_dir() else ""
    return f"`{r['case_id']}` {what} ({values}{'; ' + r[FAULTS] if r[FAULTS] else ''}){kept}"


def _law(law: Any) -> str:
    for name in ("uniform", "normal", "choice"):
        if getattr(law, name) is not None:
            return f"{name} {getattr(law, name)}" + (f" x `{law.ratio_of}`" if law.ratio_of else "")
    return ""


def _spread(i: Influence) -> str:
    return f"`{i.key}` {_pct(i.spread)}" + (" (within noise)" if i.within_noise else "")


def _pct(p: float) -> str:
    return "-" if math.isnan(p) else f"{100 * p:.1f} %"


def _num(value: float | None, fmt: str) -> str:
    if value is None or math.isnan(value):
        return "-"
    return "never" if math.isinf(value) else format(value, fmt)


# -- campaign.png ------------------------------------------------------------------------------------

COLOURS = {"up": "tab:green", "fell": "tab:red", "error": "tab:gray"}


def draw_study(study: Study) -> Figure:
    """The panels named in the module docstring, three to a row."""
    names = ["p_fall", *(f"{kind}:{k}" for k in study.keys for kind in ("p_fall", "worst"))]
    names += ["faults"] if study.spec.faults else []
    names += [f"map:{x.name}" for x in study.controllers if len(study.keys) >= 2]
    rows = math.ceil(len(names) / 3)
    fig = Figure(figsize=(15, 3.4 * rows), layout="constrained")
    FigureCanvasAgg(fig)
    fig.suptitle(f"campaign {study.out.name}: P(fall) with {100 * CONFIDENCE:g} % Wilson intervals")
    axes = fig.subplots(rows, 3, squeeze=False).ravel()
    for ax, name in zip(axes, names, strict=False):  # the grid's last row may have more axes
        ax.set_label(name)
        kind, _, what = name.partition(":")
        if name == "p_fall":
            _draw_p_fall(ax, study)
        elif kind in ("p_fall", "worst"):
            _draw_against(ax, study, what, kind)
        elif name == "faults":
            _draw_faults(ax, study)
        else:
            _draw_map(ax, study, next(x for x in study.controllers if x.name == what))
    for ax in axes[len(names) :]:
        ax.set_visible(False)
    return fig


def _errorbar(interval: Interval) -> list[list[float]]:
    return [[interval.p - interval.low], [interval.high - interval.p]]


def _draw_p_fall(ax: Any, study: Study) -> None:
    for i, x in enumerate(study.controllers):
        if x.fall.n:
            ax.bar(i, x.fall.p, color=f"C{i}")
            ax.errorbar(i, x.fall.p, yerr=_errorbar(x.fall), color="k", capsize=4)
    ax.set_xticks(range(len(study.controllers)), [x.name for x in study.controllers])
    ax.set_ylim(0, 1.05)
    ax.set_title("P(fall) per controller", fontsize=9)


def _draw_against(ax: Any, study: Study, key: str, kind: str) -> None:
    """P(fall) (or the worst headline figure) at each bin's middle, one line per controller, each
    shifted a little sideways so that the intervals of equal values stay apart."""
    values = [r[key] for x in study.controllers for r in x.rows]
    span = (max(values) - min(values)) if values else 1.0
    for i, x in enumerate(study.controllers):
        bs = [b for b in _bins([r for r in x.rows if outcome(r) != "error"], key, x.fall.confidence) if b.fall.n]
        shift = (i - (len(study.controllers) - 1) / 2) * 0.015 * span
        mid = [(b.low + b.high) / 2 + shift for b in bs]
        if kind == "p_fall":
            y = [b.fall.p for b in bs]
            yerr = np.array([[b.fall.p - b.fall.low, b.fall.high - b.fall.p] for b in bs]).T.reshape(2, -1)
            ax.errorbar(mid, y, yerr=yerr, color=f"C{i}", marker="o", capsize=3, label=x.name)
        else:
            ax.plot(mid, [b.worst for b in bs], color=f"C{i}", marker="o", label=x.name)
    if kind == "p_fall":
        ax.set_ylim(-0.02, 1.05)
        ax.set_title(f"P(fall) against {key}", fontsize=9)
    else:
        if any(line.get_ydata().size and np.nanmin(line.get_ydata()) > 0 for line in ax.lines):
            ax.set_yscale("log")
        ax.set_title(f"worst {HEADLINE} (stayed up) against {key}", fontsize=9)
    ax.set_xlabel(key, fontsize=8)
    ax.legend(fontsize=7)


def _draw_faults(ax: Any, study: Study) -> None:
    """P(fall) per fault entry (rows) and controller (columns), each cell its k/n."""
    per = [_bins([r for r in x.rows if outcome(r) != "error"], FAULTS, x.fall.confidence) for x in study.controllers]
    labels = sorted({b.label for bs in per for b in bs}, key=lambda s: (s != NO_FAULT, s))
    grid = np.full((len(labels), len(per)), np.nan)
    for j, bs in enumerate(per):
        for b in bs:
            i = labels.index(b.label)
            grid[i, j] = b.fall.p
            ax.text(j, i, f"{b.fall.k}/{b.fall.n}", ha="center", va="center", fontsize=6)
    ax.imshow(grid, aspect="auto", cmap="Reds", vmin=0, vmax=1)
    ax.set_xticks(range(len(per)), [x.name for x in study.controllers], fontsize=7)
    ax.set_yticks(range(len(labels)), [s.split(":")[0] for s in labels], fontsize=6)
    ax.set_title("P(fall) per fault drawn (falls/cases)", fontsize=9)


def _draw_map(ax: Any, study: Study, x: Controller) -> None:
    """Every case of `x` over its two top numeric keys, coloured by outcome."""
    first, second = [i.key for i in x.influences if i.key != FAULTS][:2] or study.keys[:2]
    for how, colour in COLOURS.items():
        for faulted, marker in ((False, "o"), (True, "x")):
            mine = [r for r in x.rows if outcome(r) == how and bool(r[FAULTS]) == faulted]
            if mine:
                ax.scatter(
                    [r[first] for r in mine],
                    [r[second] for r in mine],
                    c=colour,
                    marker=marker,
                    s=14,
                    label=f"{how}{' (fault)' if faulted else ''}",
                )
    ax.set_xlabel(first, fontsize=8)
    ax.set_ylabel(second, fontsize=8)
    ax.set_title(f"{x.name}: its cases over its two top keys", fontsize=9)
    ax.legend(fontsize=6)
