"""Aggregation of run results: medians, worst cases, NaN/inf handling, paired ratios, tables."""

from __future__ import annotations

import math

import pytest

from hil.bench.aggregate import (
    METRICS,
    comparison_table,
    group_table,
    paired_ratios,
    per_controller,
    stat,
)
from hil.bench.runner import RunResult
from hil.bench.suite import Case, Manoeuvre


def result(group: str, situation: str, controller: str, **metrics: float) -> RunResult:
    full = {m.key: math.nan for m in METRICS}
    full.update(metrics)
    case = Case(group, situation, Manoeuvre("tip_in"), controller)
    return RunResult(case, (full,), (), (), math.nan, math.nan, 0.0)


def test_stat_median_and_worst() -> None:
    s = stat([3.0, 1.0, 2.0, 10.0])
    assert s.median == 2.5
    assert s.worst == 10.0
    assert (s.n, s.missing) == (4, 0)


def test_stat_leaves_out_nan_and_counts_it() -> None:
    s = stat([1.0, math.nan, 3.0])
    assert s.median == 2.0
    assert (s.n, s.missing) == (2, 1)
    empty = stat([math.nan])
    assert math.isnan(empty.median) and empty.n == 0 and empty.missing == 1


def test_stat_infinity_is_the_worst_case() -> None:
    s = stat([1.0, 2.0, math.inf])
    assert s.worst == math.inf
    assert s.median == 2.0


def test_stat_lower_is_worse() -> None:
    assert stat([1.0, 5.0, 3.0], higher_is_worse=False).worst == 1.0


def test_per_controller_over_selected_groups() -> None:
    rs = [
        result("gears", "a", "baseline", pp_torque_nm=10.0),
        result("gears", "b", "baseline", pp_torque_nm=30.0),
        result("gears", "a", "observer", pp_torque_nm=2.0),
        result("gears", "b", "observer", pp_torque_nm=4.0),
        result("noise", "c", "observer", pp_torque_nm=100.0),
    ]
    agg = per_controller(rs, ["gears"])
    assert agg["baseline"]["pp_torque_nm"].median == 20.0
    assert agg["baseline"]["pp_torque_nm"].worst == 30.0
    assert agg["observer"]["pp_torque_nm"].worst == 4.0
    assert "oracle" not in agg
    assert per_controller(rs)["observer"]["pp_torque_nm"].worst == 100.0


def test_paired_ratios_match_situations_not_positions() -> None:
    rs = [
        result("gears", "b", "observer", pp_torque_nm=4.0),
        result("gears", "a", "baseline", pp_torque_nm=10.0),
        result("gears", "a", "observer", pp_torque_nm=2.0),
        result("gears", "b", "baseline", pp_torque_nm=8.0),
        result("gears", "c", "observer", pp_torque_nm=1.0),  # no baseline: not paired
    ]
    assert sorted(paired_ratios(rs, "pp_torque_nm", "observer", "baseline")) == [0.2, 0.5]


def test_tables_are_fixed_decimal_markdown() -> None:
    rs = [
        result("gears", "a", "baseline", pp_torque_nm=12345.0, t90_s=0.2),
        result("gears", "a", "observer", pp_torque_nm=4321.0, t90_s=0.25),
    ]
    table = comparison_table(rs)
    assert "| p-p shaft torque osc. [kNm] | 12.3 / 12.3 | 4.3 / 4.3 |" in table
    assert "| t90 [ms] | 200 / 200 | 250 / 250 |" in table
    assert "–" in table  # metrics that are NaN everywhere
    g = group_table(rs, "t90_s")
    assert g.splitlines()[2].startswith("| gears | 200 / 200 | 250 / 250 | – / – |")


@pytest.mark.parametrize("value, text", [(math.nan, "–"), (math.inf, "∞"), (1.0, "1.00")])
def test_format_of_special_values(value: float, text: str) -> None:
    from hil.bench.aggregate import fmt

    assert fmt(value) == text


def test_position_reading_blames_the_half_gap_in_use_not_the_later_size_estimate() -> None:
    """The size estimate after the first contact (here 20 % off) is not what the position
    observer used in the crossing before it (nominal until the size is valid, here 2 %)."""
    from hil.bench.readings import position_rms
    from hil.bench.runner import CrossingRecord
    from hil.bench.targets import OBSERVER_GROUPS

    def run(in_use: float) -> RunResult:
        full = {m.key: math.nan for m in METRICS}
        full["position_rms_fraction"] = 0.12
        case = Case(OBSERVER_GROUPS[0], "s", Manoeuvre("tip_in"), "observer")
        crossing = CrossingRecord(1, 0.05, 2.0, 0.5, 100.0, 0.03, 0.04, True, 0.5, 300.0, in_use)
        return RunResult(case, (full,), (crossing,), (0.20,), math.nan, math.nan, 0.0)

    assert "The size is not the cause" in position_rms([run(0.02)])
    assert "α̂ in use is off by 30 %" in position_rms([run(0.30)])


def test_position_reading_quotes_the_model_bank_runs_against_the_same_situations_off() -> None:
    """The ``bank`` group (the ±10 % mismatch situations with the model bank on) is read
    against the ``mismatch`` group's stiffness and inertia runs, never mixed into them."""
    from hil.bench.readings import position_rms

    def run(group: str, situation: str, rms: float) -> RunResult:
        full = {m.key: math.nan for m in METRICS}
        full["position_rms_fraction"] = rms
        case = Case(group, situation, Manoeuvre("tip_out", 10), "observer")
        return RunResult(case, (full,), (), (), math.nan, math.nan, 0.0)

    off = [run("mismatch", "tip_out g10 stiffness -10 %", 0.25), run("mismatch", "x inertia", 0.01)]
    on = [
        run("bank", "tip_out g10 stiffness -10 %, model bank on", 0.03),
        run("bank", "tip_out g10 inertia +10 %, model bank on", 0.01),
    ]
    text = position_rms(off + on)
    assert "With the model bank on" in text
    assert "2.0 % median, 3.0 % worst (tip_out g10 stiffness -10 %)" in text
    assert "against 13.0 / 25.0 % with it off" in text
    assert "With the model bank on" not in position_rms(off)  # no bank runs, no sentence
    assert "25 %" in text.split("With the model bank")[0]  # the worst quoted is the bank-off run
