"""Robustness sweeps and the Monte Carlo over truck parameters.

Sweeps (one variable at a time, the rest nominal, tip-in and tip-out):

* ``size``: the half-gap the observer controller uses, deliberately biased
  by -50..+50 % through ``ecu.evaluation.Evaluation.size_scale`` (baseline
  and oracle do not use it and run once per situation as references);
* ``stiffness``: plant propshaft and drive-shaft stiffness x 0.7..1.3 while
  the ECU keeps its nominal model;
* ``inertia``: plant gap-side inertias (gearbox input and output, pinion)
  x 0.7..1.3, ECU nominal;
* ``noise``: all speed-sensor noise x 0..8 of the truck's nominal levels.

Monte Carlo: trucks drawn from one seeded generator (mass 15-60 t, final-drive
and gearbox gaps ±50 %, stiffness and damping, gap-side inertias, gear and
direction); all three controllers on every truck. The case list is a pure
function of (n, seed), and results are put back in case order
(:func:`hil.bench.runner.run_cases`), so the same commit gives the same table.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hil.bench.aggregate import fmt, markdown_table, stat
from hil.bench.runner import RunResult
from hil.bench.suite import (
    CONTROLLERS,
    STIFFNESS_FIELDS,
    UPSTREAM_INERTIA_FIELDS,
    Case,
    Manoeuvre,
    for_controllers,
)

SIZE_ERRORS = tuple(round(x, 2) for x in np.linspace(-0.5, 0.5, 11))
MISMATCH_FACTORS = (0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3)
NOISE_SCALES = (0.0, 1.0, 2.0, 4.0, 8.0)
SWEEP_GEARS = (4, 10)
MC_GEARS = (4, 7, 10, 13)


@dataclass(frozen=True)
class SweepSpec:
    name: str
    variable: str  # tag name on the cases
    label: str  # x-axis label


SWEEPS = {
    "size": SweepSpec("size", "size_error", "size estimate error used by the controller [%]"),
    "stiffness": SweepSpec("stiffness", "factor", "plant shaft stiffness / ECU nominal"),
    "inertia": SweepSpec("inertia", "factor", "plant gap-side inertia / ECU nominal"),
    "noise": SweepSpec("noise", "noise_scale", "sensor noise / nominal"),
}


def tip_manoeuvres(gears: Sequence[int]) -> list[tuple[str, Manoeuvre]]:
    """Tip-in (-150 -> 1500 Nm) and tip-out (1200 -> -150 Nm) per gear, labelled."""
    out = []
    for gear in gears:
        out.append((f"tip_in g{gear}", Manoeuvre("tip_in", gear, drive_nm=1500.0)))
        out.append((f"tip_out g{gear}", Manoeuvre("tip_out", gear, drive_nm=1200.0)))
    return out


def sweep_cases(
    gears: Sequence[int] = SWEEP_GEARS,
    size_errors: Sequence[float] = SIZE_ERRORS,
    factors: Sequence[float] = MISMATCH_FACTORS,
    noise_scales: Sequence[float] = NOISE_SCALES,
) -> list[Case]:
    cases: list[Case] = []
    for label, m in tip_manoeuvres(gears):
        cases += for_controllers(
            "sweep:size", f"{label} reference", ("baseline", "oracle"), manoeuvre=m
        )
        for err in size_errors:
            cases.append(
                Case(
                    "sweep:size",
                    f"{label} size {err:+.0%}",
                    m,
                    "observer",
                    size_scale=1.0 + err,
                    tags=(("size_error", err),),
                )
            )
    for name, fields in (("stiffness", STIFFNESS_FIELDS), ("inertia", UPSTREAM_INERTIA_FIELDS)):
        for label, m in tip_manoeuvres(gears[-1:]):
            for f in factors:
                cases += for_controllers(
                    f"sweep:{name}",
                    f"{label} {name} x{f:g}",
                    manoeuvre=m,
                    truck_scale=tuple((p, f) for p in fields),
                    tags=(("factor", f),),
                )
    for label, m in tip_manoeuvres(gears[-1:]):
        for s in noise_scales:
            cases += for_controllers(
                "sweep:noise",
                f"{label} noise x{s:g}",
                manoeuvre=m,
                noise_scale=s,
                tags=(("noise_scale", s),),
            )
    return cases


def monte_carlo_cases(n: int, seed: int = 2017) -> list[Case]:
    """``n`` random trucks x the three controllers (a pure function of n and seed)."""
    rng = np.random.default_rng(seed)
    cases: list[Case] = []
    for i in range(n):
        mass = float(rng.uniform(15000.0, 60000.0))
        fd_gap = float(rng.uniform(0.5, 1.5)) * 0.02
        gb_gap = float(rng.uniform(0.5, 1.5)) * 0.01
        k = float(rng.uniform(0.8, 1.2))
        c = float(rng.uniform(0.7, 1.3))
        j = float(rng.uniform(0.85, 1.15))
        gear = int(rng.choice(MC_GEARS))
        kind = "tip_in" if rng.random() < 0.5 else "tip_out"
        sets = (
            ("vehicle.mass_kg", round(mass, 1)),
            ("final_drive.backlash_half_gap_rad", round(fd_gap, 6)),
            ("gearbox.backlash_half_gap_rad", round(gb_gap, 6)),
        )
        scale = (
            *((p, round(k, 4)) for p in STIFFNESS_FIELDS),
            ("propshaft.damping_nms_per_rad", round(c, 4)),
            ("driveshafts.damping_nms_per_rad", round(c, 4)),
            *((p, round(j, 4)) for p in UPSTREAM_INERTIA_FIELDS),
        )
        tags = (
            ("mass_t", round(mass / 1000.0, 3)),
            ("fd_gap_factor", round(fd_gap / 0.02, 4)),
            ("stiffness_factor", round(k, 4)),
            ("inertia_factor", round(j, 4)),
            ("gear", float(gear)),
        )
        drive = 1500.0 if kind == "tip_in" else 1200.0
        cases += for_controllers(
            "montecarlo",
            f"truck {i:03d} {kind} g{gear}",
            manoeuvre=Manoeuvre(kind, gear, drive_nm=drive),
            truck_set=sets,
            truck_scale=scale,
            tags=tags,
        )
    return cases


def curve(
    results: Sequence[RunResult], group: str, variable: str, controller: str, key: str
) -> tuple[list[float], list[float], list[float]]:
    """(x, median, worst) of a metric over the situations at each sweep value."""
    by_x: dict[float, list[float]] = {}
    for r in results:
        if r.case.group != group or r.case.controller != controller:
            continue
        x = r.case.tag(variable)
        if math.isnan(x):
            continue
        by_x.setdefault(x, []).extend(m.get(key, math.nan) for m in r.manoeuvres)
    xs = sorted(by_x)
    stats = [stat(by_x[x]) for x in xs]
    return xs, [s.median for s in stats], [s.worst for s in stats]


def reference(results: Sequence[RunResult], group: str, controller: str, key: str) -> float:
    """Median of a metric of a controller's reference runs in a sweep group."""
    vals = [
        m.get(key, math.nan)
        for r in results
        if r.case.group == group and r.case.controller == controller
        for m in r.manoeuvres
    ]
    return stat(vals).median


def size_sweep_beats_baseline(
    results: Sequence[RunResult], key: str = "pp_torque_nm", bound: float = 0.3
) -> tuple[bool, float]:
    """Within ±bound size error, does the observer beat the baseline in every situation?

    Returns (all beat, worst observer/baseline ratio) over paired situations.
    """
    base: dict[str, float] = {}
    for r in results:
        if r.case.group == "sweep:size" and r.case.controller == "baseline":
            base[r.case.situation.replace(" reference", "")] = r.manoeuvres[0].get(key, math.nan)
    worst = 0.0
    for r in results:
        if r.case.group != "sweep:size" or r.case.controller != "observer":
            continue
        if abs(r.case.tag("size_error")) > bound + 1e-9:
            continue
        sit = r.case.situation.rsplit(" size", 1)[0]
        b = base.get(sit, math.nan)
        v = r.manoeuvres[0].get(key, math.nan)
        ratio = v / b if math.isfinite(v) and math.isfinite(b) and b > 0 else math.inf
        worst = max(worst, ratio)
    return worst < 1.0, worst


def monte_carlo_table(results: Sequence[RunResult]) -> str:
    """Markdown: per controller, median / 90th percentile / worst of the key metrics."""
    mc = [r for r in results if r.case.group == "montecarlo"]
    keys = (
        ("pp_torque_nm", "p-p shaft torque osc. [kNm]", 1e-3, 1),
        ("impact_speed_rad_s", "impact speed [rad/s]", 1.0, 2),
        ("t90_s", "t90 [ms]", 1e3, 0),
    )
    header = ["controller", *[f"{label} median / p90 / worst" for _, label, _, _ in keys]]
    rows = []
    for c in CONTROLLERS:
        rs = [r for r in mc if r.case.controller == c]
        if not rs:
            continue
        row = [c]
        for key, _, scale, dec in keys:
            vals = np.array([m.get(key, math.nan) for r in rs for m in r.manoeuvres]) * scale
            ok = vals[~np.isnan(vals)]
            if len(ok) == 0:
                row.append("–")
                continue
            med, p90, worst = np.median(ok), np.percentile(ok, 90), np.max(ok)
            row.append(
                f"{fmt(med, decimals=dec)} / {fmt(p90, decimals=dec)} / {fmt(worst, decimals=dec)}"
            )
        rows.append(row)
    return markdown_table(header, rows)


def monte_carlo_wins(results: Sequence[RunResult], key: str = "pp_torque_nm") -> tuple[int, int]:
    """(trucks where the observer's metric is below the baseline's, trucks compared)."""
    by: dict[str, dict[str, float]] = {}
    for r in results:
        if r.case.group == "montecarlo" and r.manoeuvres:
            by.setdefault(r.case.situation, {})[r.case.controller] = r.manoeuvres[0].get(
                key, math.nan
            )
    wins = total = 0
    for v in by.values():
        a, b = v.get("observer", math.nan), v.get("baseline", math.nan)
        if math.isfinite(a) and math.isfinite(b):
            total += 1
            wins += int(a < b)
    return wins, total
