"""Engine inertia from the engine's acceleration while the clutch slips (ecu/inertia.py)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from ecu.core import Ecu
from ecu.inertia import EngineInertiaEstimator
from ecu.params import EngineInertiaParams, load_params
from ecu.signals import EcuInputs

PERIOD = 0.01
NOMINAL = 3.8
LOSS = 0.02
NOISE = 0.05


def _estimator(**changes: float) -> EngineInertiaEstimator:
    return EngineInertiaEstimator(
        replace(EngineInertiaParams(), **changes), NOMINAL, LOSS, NOISE, PERIOD
    )


def _flare(
    est: EngineInertiaEstimator, j_true: float, cycles: int, seed: int = 0, w0: float = 150.0
) -> float:
    """An engine of inertia ``j_true`` flaring against a slipping clutch: 1300 Nm of engine
    torque, the clutch torque rising 20 Nm a cycle from 300 Nm; noisy speed samples."""
    rng = np.random.default_rng(seed)
    w = w0
    for k in range(cycles):
        t_c = 300.0 + 20.0 * k
        w += (1300.0 - t_c - LOSS * w) / j_true * PERIOD
        est.update(w + rng.normal(0.0, NOISE), 1300.0, t_c)
    return w


def test_a_flare_against_a_slipping_clutch_measures_the_engine_inertia() -> None:
    est = _estimator()
    assert est.scale == 1.0 and est.std_fraction == pytest.approx(0.2)
    _flare(est, 4.2, 40)
    assert est.scale == pytest.approx(4.2 / NOMINAL, rel=0.02)
    assert est.std_fraction < 0.02
    assert est.samples >= 35 and est.rejects == 0


def test_a_stored_value_is_where_it_starts() -> None:
    est = _estimator(initial_scale=0.9, initial_std_fraction=0.01)
    assert est.value_kgm2 == pytest.approx(0.9 * NOMINAL)
    assert est.std_fraction == pytest.approx(0.01)


def test_slow_speed_changes_and_slip_reversals_give_no_sample() -> None:
    est = _estimator()
    for k in range(20):  # 10 rad/s² of acceleration: under the 30 rad/s² floor
        est.update(150.0 + 0.1 * k, 400.0, 362.0)
    assert est.samples == 0
    est.update(150.0, 1300.0, 300.0)
    est.update(153.0, 1300.0, -300.0)  # the slip reversed between the two samples
    assert est.samples == 0
    est.interrupt()  # the clutch locked: two slipping cycles are needed again
    est.update(156.0, 1300.0, 300.0)
    assert est.samples == 0
    est.update(158.5, 1300.0, 300.0)
    assert est.samples == 1


def test_an_outlier_is_rejected_and_leaves_the_estimate() -> None:
    est = _estimator()
    w = _flare(est, NOMINAL, 30)
    before = est.value_kgm2
    est.update(w + 100.0, 1300.0, 900.0)  # 10 000 rad/s²: no engine does that on 400 Nm
    assert est.rejects == 1
    assert est.value_kgm2 == before


def test_non_finite_inputs_give_no_sample() -> None:
    est = _estimator()
    est.update(150.0, 1300.0, 300.0)
    est.update(153.0, math.nan, 300.0)
    est.update(156.0, 1300.0, 300.0)
    assert est.samples == 0 and math.isfinite(est.value_kgm2)


def test_an_engine_half_again_as_heavy_as_nominal_is_learned_not_gated_out() -> None:
    """2.5 sigma off the initial 20 % at the first samples: inside the 4 sigma gate."""
    est = _estimator()
    _flare(est, 1.5 * NOMINAL, 40)
    assert est.rejects == 0
    assert est.scale == pytest.approx(1.5, rel=0.03)


def test_the_viscous_loss_at_the_mean_speed_is_taken_off_the_torque() -> None:
    """A lossy engine (2 Nm per rad/s: 300 Nm at 150 rad/s) measured with its loss known."""
    loss = 2.0
    est = EngineInertiaEstimator(EngineInertiaParams(), NOMINAL, loss, NOISE, PERIOD)
    w = 150.0
    for k in range(40):
        t_c = 300.0 + 10.0 * k
        w_next = w + (1300.0 - t_c - loss * w) / 4.2 * PERIOD
        # the loss stepped at the start speed, the estimator takes it at the mean speed
        est.update(w_next, 1300.0 + loss * 0.5 * (w_next - w), t_c)
        w = w_next
    assert est.samples >= 35
    assert est.scale == pytest.approx(4.2 / NOMINAL, rel=0.02)


def test_a_clutch_that_carries_no_torque_gives_no_sample() -> None:
    est = _estimator()
    for k in range(5):
        est.update(150.0 + 3.0 * k, 1300.0, 0.0)
    assert est.samples == 0 and est.rejects == 0


def _inputs() -> EcuInputs:
    return EcuInputs(
        engine_speed_rad_s=150.0,
        output_shaft_speed_rad_s=150.0 / 2.01,
        wheel_speed_left_rad_s=150.0 / 2.01 / 3.08,
        wheel_speed_right_rad_s=150.0 / 2.01 / 3.08,
        engine_torque_nm=300.0,
        demand_torque_nm=300.0,
        gear=10.0,
    )


@pytest.mark.parametrize(("std", "adopted"), [(0.01, True), (0.1, False)])
def test_a_stored_engine_inertia_runs_the_position_observer_from_the_first_step(
    std: float, adopted: bool
) -> None:
    """Known to the adoption threshold, a stored value is the position observer's engine
    inertia from the start (its model prewarmed when the ECU is built); a vague one is not."""
    p = load_params()
    p = replace(
        p, engine_inertia=replace(p.engine_inertia, initial_scale=0.9, initial_std_fraction=std)
    )
    ecu = Ecu(p)
    ecu.step(_inputs(), 0)
    j_e = ecu.position.model.nominal.engine_inertia_kgm2
    expected = 0.9 * p.driveline.engine_inertia_kgm2 if adopted else p.driveline.engine_inertia_kgm2
    assert j_e == pytest.approx(expected)
    assert ecu.position._j_e == pytest.approx(expected)
    assert ecu.model.nominal.engine_inertia_kgm2 == p.driveline.engine_inertia_kgm2  # shared one
