"""t90 in a run that reverses its demand again (hil.metrics.manoeuvre_metrics)."""

from __future__ import annotations

from dataclasses import replace

import pytest

from hil.closed_loop import run_closed_loop
from hil.metrics import demand_step_time_s, manoeuvre_metrics, next_demand_change_s
from plant_sim.scenario import Timeline, load_scenario


@pytest.mark.parametrize("controller", ["observer", "baseline"])
def test_t90_of_the_first_reversal_is_not_taken_from_the_next_one(controller: str) -> None:
    """load_reversals tips in at 1.0 s and out again at 2.5 s. Its requested steady
    acceleration must be the tip-in's (the window ends before 2.5 s), so t90 is the one
    the same tip-in held to the end gives: the runs are identical up to 2.5 s. Taken
    2 s after the step, past the tip-out, it read 0.001 s."""
    reversals = load_scenario("load_reversals")
    held = replace(
        reversals,
        demand=Timeline((0.0, 1.0, 1.0), (-150.0, -150.0, 1200.0)),
        duration_s=4.0,
    )
    run = run_closed_loop(reversals, controller)
    t_step, _ = demand_step_time_s(run)
    t_next = next_demand_change_s(run, t_step)
    assert (t_step, t_next) == pytest.approx((1.0, 2.5), abs=2e-3)
    t90 = manoeuvre_metrics(run).t90_s
    assert 0.05 < t90 < t_next - t_step
    held_t90 = manoeuvre_metrics(run_closed_loop(held, controller)).t90_s
    assert t90 == pytest.approx(held_t90, abs=0.02)


def test_a_single_step_has_no_next_demand_change() -> None:
    run = run_closed_loop(load_scenario("tip_in_coast"), "observer")
    t_step, _ = demand_step_time_s(run)
    assert next_demand_change_s(run, t_step) == float("inf")


def test_a_run_cut_before_its_step_has_no_manoeuvre_figures_and_no_warnings() -> None:
    """`hil rehearse --duration-s 0.3` ends before tip_in_coast's step at 1 s: its figures
    are NaN ("-" in the print-out), not numpy's empty-slice warnings and a t90 of 0."""
    import math
    import warnings

    run = run_closed_loop(replace(load_scenario("tip_in_coast"), duration_s=0.3), "observer")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m = manoeuvre_metrics(run)
    assert all(
        math.isnan(v) for v in (m.time_to_contact_s, m.impact_speed_rad_s, m.pp_torque_nm, m.t90_s)
    )


def test_a_run_of_one_sample_has_no_figures_rather_than_an_index_error() -> None:
    """`hil rehearse --duration-s 0.001` recorded a trace of one sample: the metrics are
    NaN ("-"), the contacts none."""
    import math

    from hil.metrics import contacts

    run = run_closed_loop(replace(load_scenario("tip_in_coast"), duration_s=0.001), "observer")
    run.trace.data = run.trace.data[:1]
    assert contacts(run) == []
    assert math.isnan(manoeuvre_metrics(run).t90_s)
