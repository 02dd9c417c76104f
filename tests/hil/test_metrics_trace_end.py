"""Metrics of a run that ends inside its post-contact window (hil.metrics)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from hil.closed_loop import run_closed_loop
from hil.metrics import manoeuvre_metrics, whole_window
from plant_sim.scenario import load_scenario


def test_a_run_cut_after_its_contact_reads_no_edge_artefacts() -> None:
    """`hil rehearse --duration-s 1.5` ends tip_in_coast 0.5 s after its step at 1 s. The
    runs are identical up to there, so what the short one shows of the window is a part
    of what the whole run shows: its jerk and oscillations can be no larger. The trace's
    end used to read as a fall of the acceleration to zero (max jerk 13.7 against the
    whole run's 3.1 m/s^3) and the wheel speed's ramp, against an average cut short, as
    a 0.058 rad/s oscillation (0.013 over the whole run)."""
    scenario = load_scenario("tip_in_coast")
    whole = manoeuvre_metrics(run_closed_loop(scenario, "observer"))
    short = manoeuvre_metrics(run_closed_loop(replace(scenario, duration_s=1.5), "observer"))
    assert short.time_to_contact_s == whole.time_to_contact_s
    assert short.t90_s == whole.t90_s
    assert 0.0 < short.max_jerk_m_s3 <= whole.max_jerk_m_s3
    assert 0.0 < short.pp_wheel_speed_rad_s <= whole.pp_wheel_speed_rad_s
    assert 0.0 < short.pp_torque_nm <= whole.pp_torque_nm


@pytest.mark.parametrize(("n", "margin"), [(1, 0), (4, 0), (5, 0), (5, 2), (50, 20)])
def test_whole_window_keeps_the_samples_whose_window_fits(n: int, margin: int) -> None:
    samples = 200
    kept = np.flatnonzero(whole_window(samples, n, margin))
    lo = kept - n // 2
    assert lo.min() == margin and lo.max() + n == samples - margin
    assert np.all(np.diff(kept) == 1)


def test_json_figures_that_are_not_finite_are_null_at_every_depth() -> None:
    import json

    from hil.metrics import jsonable

    value = {"a": math.inf, 3: [1.5, -math.inf, (math.nan, 2)], "n": None, "i": 7}
    text = json.dumps(jsonable(value), allow_nan=False)
    assert json.loads(text) == {"a": None, "3": [1.5, None, [None, 2]], "n": None, "i": 7}
