"""The hand-back trade-off sweep: its cases, the ECU calibration they carry, the frontier."""

from __future__ import annotations

import math

import pytest

from ecu.errors import ConfigError
from hil.bench import tradeoff
from hil.bench.aggregate import METRICS
from hil.bench.runner import RunResult, simulate
from hil.bench.suite import Case, Manoeuvre, build_params


def fake_run(case: Case, pp_obs: float, t90_obs: float) -> RunResult:
    m = {s.key: math.nan for s in METRICS}
    if case.controller == "baseline":
        m["pp_torque_nm"], m["t90_s"] = 10000.0, 0.200
    else:
        m["pp_torque_nm"], m["t90_s"] = pp_obs, t90_obs
    return RunResult(case, (m,), (), (), math.nan, math.nan, 0.0)


def test_cases_pair_every_rate_with_one_baseline_reference() -> None:
    cases = tradeoff.tradeoff_cases(gears=(4,), rates=(1e5, 2e5))
    assert len({c.key for c in cases}) == len(cases) - 2  # observer keys repeat per rate
    for situation in ("tip_in g4", "tip_out g4"):
        mine = [c for c in cases if c.situation == situation]
        assert [c.controller for c in mine] == ["baseline", "observer", "observer"]
        assert [c.ecu_set for c in mine[1:]] == [
            ((tradeoff.RATE_FIELD, 1e5), tradeoff.SHAPE_OFF, tradeoff.CLUTCH_CAP_OFF),
            ((tradeoff.RATE_FIELD, 2e5), tradeoff.SHAPE_OFF, tradeoff.CLUTCH_CAP_OFF),
        ]
        assert mine[0].ecu_set == ()


def test_case_calibration_reaches_the_ecu_and_bad_values_are_refused() -> None:
    m = Manoeuvre("tip_in", 10)
    p = build_params(Case("g", "s", m, "observer", ecu_set=((tradeoff.RATE_FIELD, 250e3),)))
    assert p.observer_controller.handback_rate_wheel_nm_per_s == 250e3
    assert build_params(Case("g", "s", m, "observer")).observer_controller == (
        build_params(Case("g", "s", m, "baseline")).observer_controller
    )
    with pytest.raises(ConfigError, match="handback_rate_wheel_nm_per_s"):
        build_params(Case("g", "s", m, "observer", ecu_set=((tradeoff.RATE_FIELD, -1.0),)))


def test_rate_changes_the_closed_loop_hand_back() -> None:
    """A faster ramp hand-back locks up sooner in gear 4: t90 falls (the sweep measures
    something; the shaped hand-back, gear 4's default, is off in the sweep)."""
    from hil.metrics import manoeuvre_metrics

    m = Manoeuvre("tip_in", 4, drive_nm=1500.0)
    t90 = []
    for rate in (120e3, 480e3):
        ecu_set = ((tradeoff.RATE_FIELD, rate), tradeoff.SHAPE_OFF)
        c = Case(tradeoff.GROUP, "tip_in g4", m, "observer", ecu_set=ecu_set)
        t90.append(manoeuvre_metrics(simulate(c)).t90_s)
    assert t90[1] < 0.9 * t90[0]


def test_frontier_and_target_box() -> None:
    cases = tradeoff.tradeoff_cases(gears=(10,), rates=(1e5, 2e5))
    # tip-in: the slow rate cuts 70 % but takes 1.5x; the fast one cuts 65 % at 1.05x
    numbers = {1e5: (3000.0, 0.300), 2e5: (3500.0, 0.210)}
    results = [
        fake_run(c, *numbers.get(c.tag("handback_rate"), (0.0, 0.0)))
        if c.situation == "tip_in g10"
        else fake_run(c, 9000.0, 0.200)
        for c in cases
    ]
    front = tradeoff.frontier(results)
    assert front["tip_in g10"] == [
        (1e5, pytest.approx(0.70), pytest.approx(1.5)),
        (2e5, pytest.approx(0.65), pytest.approx(1.05)),
    ]
    yes, no = tradeoff.situations_in_box(results)
    assert yes == ["tip_in g10"] and no == ["tip_out g10"]
    table = tradeoff.tradeoff_table(results, calibrated_rate=1e5)
    assert "100 kNm/s (cal.)" in table
    assert "65 % / 1.05× ✅" in table and "70 % / 1.50×" in table and "70 % / 1.50× ✅" not in table


def test_situations_the_rate_does_not_move_are_named() -> None:
    cases = tradeoff.tradeoff_cases(gears=(10,), rates=(1e5, 2e5))
    results = [
        fake_run(c, 3000.0 + 1000.0 * (c.tag("handback_rate") == 2e5), 0.2)
        if c.situation == "tip_in g10"
        else fake_run(c, 9000.0, 0.2)
        for c in cases
    ]
    assert tradeoff.insensitive(results) == ["tip_out g10"]
