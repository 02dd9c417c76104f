"""Aggregate run results per controller: medians, worst cases, paired ratios, tables.

Every figure here is a pure function of the results *in case order*, and
formatting uses fixed decimals, so the same results give byte-identical
tables. NaN (a metric that does not apply to a run, e.g. no contact found)
is left out of medians and counted; +inf (e.g. a contact the observer never
flagged) counts as the worst case.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from hil.bench.runner import RunResult
from hil.bench.suite import CONTROLLERS


@dataclass(frozen=True)
class MetricSpec:
    """A per-manoeuvre metric of hil/metrics.py: key, label, unit, display scale, decimals."""

    key: str
    label: str
    unit: str
    scale: float = 1.0
    decimals: int = 2
    higher_is_worse: bool = True


METRICS: tuple[MetricSpec, ...] = (
    MetricSpec("time_to_contact_s", "time to contact", "ms", 1e3, 0),
    MetricSpec("impact_speed_rad_s", "impact speed (pinion)", "rad/s", 1.0, 2),
    MetricSpec("pp_torque_nm", "p-p shaft torque osc.", "kNm", 1e-3, 1),
    MetricSpec("pp_wheel_speed_rad_s", "p-p wheel speed osc.", "rad/s", 1.0, 3),
    MetricSpec("t90_s", "t90", "ms", 1e3, 0),
    MetricSpec("max_jerk_m_s3", "max jerk", "m/s³", 1.0, 1),
    MetricSpec("position_rms_fraction", "position RMS err / gap", "%", 100.0, 1),
    MetricSpec("contact_delay_cycles", "contact delay (worst)", "cycles", 1.0, 1),
    # not a DESIGN.md metric: how long an observer/oracle ECU ran on its baseline fallback
    MetricSpec("baseline_mode_s", "time in baseline fallback", "s", 1.0, 2),
)
METRIC_BY_KEY = {m.key: m for m in METRICS}


@dataclass(frozen=True)
class Stat:
    """Median and worst of a metric over a set of manoeuvres; ``n`` finite-or-inf values."""

    median: float
    worst: float
    n: int
    missing: int

    def format(self, spec: MetricSpec) -> str:
        return f"{fmt(self.median, spec)} / {fmt(self.worst, spec)}"


def fmt(value: float, spec: MetricSpec | None = None, decimals: int | None = None) -> str:
    if spec is not None:
        value = value * spec.scale if math.isfinite(value) else value
        decimals = spec.decimals if decimals is None else decimals
    if math.isnan(value):
        return "–"
    if math.isinf(value):
        return "∞" if value > 0 else "-∞"
    return f"{value:.{2 if decimals is None else decimals}f}"


def stat(values: Iterable[float], higher_is_worse: bool = True) -> Stat:
    vals = list(values)
    usable = [v for v in vals if not math.isnan(v)]
    missing = len(vals) - len(usable)
    if not usable:
        return Stat(math.nan, math.nan, 0, missing)
    # infinities count on their side of the median (they are real outcomes: "never")
    med = statistics.median(sorted(usable))
    worst = max(usable) if higher_is_worse else min(usable)
    return Stat(float(med), float(worst), len(usable), missing)


def manoeuvre_values(results: Iterable[RunResult], key: str) -> list[float]:
    return [m.get(key, math.nan) for r in results for m in r.manoeuvres]


def select(
    results: Sequence[RunResult],
    *,
    controller: str | None = None,
    groups: Iterable[str] | None = None,
) -> list[RunResult]:
    gs = set(groups) if groups is not None else None
    return [
        r
        for r in results
        if (controller is None or r.case.controller == controller)
        and (gs is None or r.case.group in gs)
    ]


def per_controller(
    results: Sequence[RunResult],
    groups: Iterable[str] | None = None,
    metrics: Sequence[MetricSpec] = METRICS,
) -> dict[str, dict[str, Stat]]:
    """{controller: {metric key: Stat}} over every manoeuvre of the selected groups."""
    groups = list(groups) if groups is not None else None
    out: dict[str, dict[str, Stat]] = {}
    for c in CONTROLLERS:
        rs = select(results, controller=c, groups=groups)
        if not rs:
            continue
        out[c] = {m.key: stat(manoeuvre_values(rs, m.key), m.higher_is_worse) for m in metrics}
    return out


def paired_ratios(
    results: Sequence[RunResult],
    key: str,
    num: str,
    den: str,
    groups: Iterable[str] | None = None,
) -> list[float]:
    """Per situation and manoeuvre: metric(num controller) / metric(den controller)."""
    groups = list(groups) if groups is not None else None
    by_situation: dict[tuple[str, str], dict[str, RunResult]] = {}
    order: list[tuple[str, str]] = []
    for r in select(results, groups=groups):
        sk = (r.case.group, r.case.situation)
        if sk not in by_situation:
            by_situation[sk] = {}
            order.append(sk)
        by_situation[sk][r.case.controller] = r
    out = []
    for sk in order:
        pair = by_situation[sk]
        if num not in pair or den not in pair:
            continue
        for ma, mb in zip(pair[num].manoeuvres, pair[den].manoeuvres, strict=False):
            a, b = ma.get(key, math.nan), mb.get(key, math.nan)
            out.append(a / b if (math.isfinite(a) and math.isfinite(b) and b != 0) else math.nan)
    return out


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]], align: str = "") -> str:
    align = align or "l" + "r" * (len(header) - 1)
    sep = ["---:" if a == "r" else ":---" for a in align]
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join(sep) + " |"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def comparison_table(
    results: Sequence[RunResult],
    groups: Iterable[str] | None = None,
    metrics: Sequence[MetricSpec] = METRICS,
) -> str:
    """Markdown: one row per metric, one column per controller, "median / worst"."""
    agg = per_controller(results, groups, metrics)
    ctrls = [c for c in CONTROLLERS if c in agg]
    header = ["metric (median / worst)", *ctrls]
    rows = []
    for m in metrics:
        rows.append([f"{m.label} [{m.unit}]"] + [agg[c][m.key].format(m) for c in ctrls])
    n = [
        str(sum(len(r.manoeuvres) for r in select(results, controller=c, groups=groups)))
        for c in ctrls
    ]
    rows.append(["manoeuvres", *n])
    return markdown_table(header, rows)


def group_table(results: Sequence[RunResult], key: str) -> str:
    """Markdown: median of one metric per group (rows) and controller (columns)."""
    spec = METRIC_BY_KEY[key]
    groups: list[str] = []
    for r in results:
        if r.case.group not in groups:
            groups.append(r.case.group)
    header = ["group", *CONTROLLERS]
    rows = []
    for g in groups:
        row = [g]
        for c in CONTROLLERS:
            s = stat(manoeuvre_values(select(results, controller=c, groups=[g]), key))
            row.append(s.format(spec))
        rows.append(row)
    return markdown_table(header, rows)
