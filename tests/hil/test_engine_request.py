"""The engine torque request study input (a TSC1 torque request's plant side) in closed loop,
and the figure docs/ecu.md quotes from bench/engine_torque_shapes.py."""

from __future__ import annotations

from collections.abc import Callable
from types import ModuleType

import numpy as np
import pytest

from hil.closed_loop import acceptance_case, run_closed_loop
from hil.metrics import first_mode_period_s, manoeuvre_metrics
from plant_sim.scenario import load_scenario


def test_a_request_of_none_changes_nothing_and_a_request_drives_the_engine() -> None:
    sc = load_scenario("high_gear_tip_in")
    plain = run_closed_loop(sc, "observer")
    none = run_closed_loop(sc, "observer", engine_request=lambda t: None)
    assert np.array_equal(plain.trace.data, none.trace.data)
    t_step = sc.demand.times_s[1]
    held = run_closed_loop(sc, "observer", engine_request=lambda t: 0.0 if t >= t_step else None)
    t = held.trace["t_s"]
    late = t > t_step + 0.3  # six engine torque lags after the step
    assert np.max(np.abs(held.trace["engine_torque_nm"][late])) < 5.0
    assert np.min(plain.trace["engine_torque_nm"][late]) > 1000.0
    # the driver's demand the ECU reads is still the driver's
    assert np.array_equal(held.trace["demand_nm"], plain.trace["demand_nm"])


def test_shape_levels_run_from_the_old_demand_to_the_new_one(
    bench_script: Callable[[str], ModuleType],
) -> None:
    mod = bench_script("engine_torque_shapes")
    req = mod.request_function(1.0, -150.0, 2000.0, 0.1, [(1.0, 0.5, 1.0), (0.0, 0.0, 0.5)])
    assert req(0.999) is None
    assert req(1.0) == pytest.approx(-150.0)
    assert req(1.05) == pytest.approx(2000.0 + 0.75 * (-2150.0))
    assert req(1.12) == pytest.approx(2000.0)
    assert req(1.151) is None  # after the last segment: the driver's demand again


@pytest.mark.slow
def test_an_engine_ramp_over_one_mode_period_lifts_the_gear_13_tip_in_cut(
    bench_script: Callable[[str], ModuleType],
) -> None:
    # docs/ecu.md, "An engine torque request": 5 % -> 47 %, t90 0.54x -> 0.78x, from one
    # ECU cycle after the demand step, measured before the drive hand-back's clutch-rate
    # cap; with it 18 % -> 43 %, t90 0.96x -> 0.99x; since the high-gear tip-in crossing
    # torque 28 % -> 45 %, t90 0.97x -> 1.04x. The clutch law is unchanged
    mod = bench_script("engine_torque_shapes")
    case = acceptance_case("tip_in g13 40t")
    sc = case.scenario
    base = manoeuvre_metrics(run_closed_loop(sc, "baseline", truck=case.truck))
    period = first_mode_period_s(case.truck, sc.gear)
    hook = mod.request_function(
        sc.demand.times_s[1] + 0.01,
        sc.demand.values[0],
        sc.demand.values[-1],
        period,
        [(1.0, 0.0, 1.0)],
    )
    plain = manoeuvre_metrics(run_closed_loop(sc, "observer", truck=case.truck))
    shaped_run = run_closed_loop(sc, "observer", truck=case.truck, engine_request=hook)
    shaped = manoeuvre_metrics(shaped_run)
    assert 1.0 - plain.pp_torque_nm / base.pp_torque_nm < 0.35
    assert 1.0 - shaped.pp_torque_nm / base.pp_torque_nm > 0.40
    assert shaped.t90_s < 1.1 * base.t90_s
