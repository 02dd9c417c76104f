"""Targets of issues 4 and 5 (and the plant's and bus's), each evaluated on the bench's results.

A :class:`Target` states the target, the measured value, whether it is met,
and — when it is missed — a diagnosis computed from the results (which
situation is worst and by how much). The page adds the engineering reading.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from hil.bench.aggregate import manoeuvre_values, paired_ratios, select, stat
from hil.bench.runner import (
    RECONVERGE_WITHIN,
    SIZE_AFTER_REVERSALS,
    SIZE_TOLERANCE,
    RunResult,
)
from hil.bench.suite import WORN_REVERSALS
from hil.bench.sweep import size_sweep_beats_baseline
from hil.bench.system import Figure

ACCEPTANCE_GROUPS = ("gears", "mass")  # issue 4: tip-in/out, >= 3 gears, >= 2 masses
OBSERVER_GROUPS = ("gears", "mismatch", "noise")  # default scenarios, noise, ±10 % mismatch
OBSERVER_MISMATCH_LABELS = ("stiffness", "inertia")  # the ±10 % mismatch situations


@dataclass(frozen=True)
class Target:
    key: str
    source: str
    target: str
    measured: str
    met: bool | None
    diagnosis: str = ""


def _worst_situation(
    results: Sequence[RunResult], key: str, num: str, den: str, groups: Sequence[str]
) -> tuple[str, float]:
    worst, name = -math.inf, ""
    by: dict[tuple[str, str], dict[str, RunResult]] = {}
    for r in select(results, groups=groups):
        by.setdefault((r.case.group, r.case.situation), {})[r.case.controller] = r
    for (_, sit), pair in by.items():
        if num in pair and den in pair:
            a = pair[num].manoeuvres[0].get(key, math.nan)
            b = pair[den].manoeuvres[0].get(key, math.nan)
            if math.isfinite(a) and math.isfinite(b) and b > 0 and a / b > worst:
                worst, name = a / b, sit
    return name, worst


def _observer_reversal_runs(results: Sequence[RunResult], situation: str) -> list[RunResult]:
    """The observer controller's runs of one load-reversal situation."""
    return [
        r
        for r in select(results, controller="observer", groups=["reversals"])
        if r.case.situation == situation
    ]


def _observer_runs(results: Sequence[RunResult]) -> list[RunResult]:
    out = []
    for r in select(results, controller="observer", groups=OBSERVER_GROUPS):
        if r.case.group == "mismatch" and not any(
            w in r.case.situation for w in OBSERVER_MISMATCH_LABELS
        ):
            continue
        out.append(r)
    return out


def control_targets(results: Sequence[RunResult]) -> list[Target]:
    out: list[Target] = []
    g = ACCEPTANCE_GROUPS
    pp = stat(paired_ratios(results, "pp_torque_nm", "observer", "baseline", g))
    name, _ = _worst_situation(results, "pp_torque_nm", "observer", "baseline", g)
    met = pp.n > 0 and pp.worst <= 0.4
    out.append(
        Target(
            "pp_cut",
            "issue 4",
            "observer cuts p-p post-contact shaft-torque oscillation by >= 60 % vs baseline "
            "(tip-in and tip-out, 5 gears, 15/40/60 t)",
            f"cut {100 * (1 - pp.median):.0f} % median, {100 * (1 - pp.worst):.0f} % worst "
            f"(n = {pp.n})",
            met,
            "" if met else f"worst situation: {name}",
        )
    )
    t90 = stat(paired_ratios(results, "t90_s", "observer", "baseline", g))
    name, _ = _worst_situation(results, "t90_s", "observer", "baseline", g)
    met = t90.n > 0 and t90.worst <= 1.10
    out.append(
        Target(
            "t90",
            "issue 4",
            "observer t90 no more than 10 % longer than the baseline's",
            f"{100 * (t90.median - 1):+.0f} % median, {100 * (t90.worst - 1):+.0f} % worst "
            f"(n = {t90.n}, {t90.missing} without t90)",
            met,
            "" if met else f"worst situation: {name}",
        )
    )
    beats, worst = size_sweep_beats_baseline(results)
    out.append(
        Target(
            "size_robust",
            "issue 4",
            "with the size estimate off by ±30 % the observer still beats the baseline "
            "(p-p torque, every swept situation)",
            f"worst observer/baseline p-p ratio within ±30 %: {worst:.2f}",
            beats,
            "",
        )
    )
    orc = stat(paired_ratios(results, "pp_torque_nm", "observer", "oracle", g))
    name, _ = _worst_situation(results, "pp_torque_nm", "observer", "oracle", g)
    met = orc.n > 0 and orc.median <= 1.25
    out.append(
        Target(
            "oracle",
            "issue 4",
            "observer within 25 % of the oracle (p-p torque, median over situations)",
            f"observer/oracle {orc.median:.2f} median, {orc.worst:.2f} worst (n = {orc.n})",
            met,
            "" if met else f"worst situation: {name}",
        )
    )
    return out


def observer_targets(results: Sequence[RunResult]) -> list[Target]:
    out: list[Target] = []
    runs = _observer_runs(results)
    rms = stat(manoeuvre_values(runs, "position_rms_fraction"))
    worst_run = max(
        runs,
        key=lambda r: (
            r.manoeuvres[0].get("position_rms_fraction", -1.0)
            if math.isfinite(r.manoeuvres[0].get("position_rms_fraction", math.nan))
            else -1.0
        ),
        default=None,
    )
    out.append(
        Target(
            "position_rms",
            "issue 4",
            "position observer RMS error during crossings <= 10 % of the gap "
            "(default manoeuvres, noise on, ±10 % stiffness/inertia mismatch)",
            f"{100 * rms.median:.1f} % median, {100 * rms.worst:.1f} % worst (n = {rms.n})",
            rms.n > 0 and rms.worst <= 0.10,
            "" if rms.worst <= 0.10 or worst_run is None else f"worst: {worst_run.case.situation}",
        )
    )
    delay = stat(manoeuvre_values(runs, "contact_delay_cycles"))
    out.append(
        Target(
            "contact_delay",
            "issue 4",
            "contact detected within one ECU cycle of the true contact",
            f"{delay.median:.1f} cycles median, {delay.worst:.1f} worst (n = {delay.n})",
            delay.n > 0 and delay.worst <= 1.0,
            "",
        )
    )
    rev = _observer_reversal_runs(results, "load_reversals")
    err = rev[0].size_error_after_n if rev else math.nan
    out.append(
        Target(
            "size_after_5",
            "issue 4",
            f"size observer within {100 * SIZE_TOLERANCE:.0f} % of the true gap after "
            f"{SIZE_AFTER_REVERSALS} load reversals",
            f"{100 * err:.1f} % (load_reversals, observer controller)" if rev else "not run",
            math.isfinite(err) and err <= SIZE_TOLERANCE,
            "",
        )
    )
    worn = _observer_reversal_runs(results, WORN_REVERSALS)
    err = worn[0].size_error_after_n if worn else math.nan
    out.append(
        Target(
            "size_wrong_start",
            "this project",
            f"size observer learns a gap it was not told: +50 % gaps, nominal start, within "
            f"{100 * SIZE_TOLERANCE:.0f} % after {SIZE_AFTER_REVERSALS} reversals",
            f"{100 * err:.1f} % (load_reversals on worn_backlash)" if worn else "not run",
            math.isfinite(err) and err <= SIZE_TOLERANCE,
            "",
        )
    )
    wear = _observer_reversal_runs(results, "wear_step")
    n = wear[0].reconverge_reversals if wear else math.nan
    out.append(
        Target(
            "size_reconverge",
            "issue 4",
            f"after a +30 % step in the true gap, back within {100 * SIZE_TOLERANCE:.0f} % within "
            f"{RECONVERGE_WITHIN} reversals",
            (f"{n:.0f} reversals" if math.isfinite(n) else "never within the run")
            if wear
            else "not run",
            math.isfinite(n) and n <= RECONVERGE_WITHIN,
            "",
        )
    )
    return out


def system_targets(figures: Sequence[Figure]) -> list[Target]:
    out = []
    for f in figures:
        if f.target.startswith("none"):
            continue
        vals = "; ".join(
            f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
            for k, v in f.values.items()
            if k not in ("bus",)
        )
        src = f.target[f.target.rfind("(") + 1 : -1] if f.target.endswith(")") else ""
        text = f.target[: f.target.rfind("(")].strip() if src else f.target
        out.append(
            Target(
                f.name,
                src,
                f"{f.name}: {text}",
                vals or (f.error or "not measured"),
                f.meets,
                f.error or "",
            )
        )
    return out


def runtime_target(wall_s: float) -> Target:
    return Target(
        "bench_runtime",
        "issue 6",
        "`hil bench` regenerates the page in under 15 minutes here",
        f"{wall_s / 60:.1f} min",
        wall_s < 15 * 60,
        "",
    )
