"""The size observer's contact/wait logic (ecu.size_observer.BacklashSizeObserver._mode_logic):
when a reversal starts and ends, and that every new contact forgets a little."""

from __future__ import annotations

from dataclasses import replace

import pytest

from ecu.model import shared_driveline
from ecu.params import EcuParams, load_params
from ecu.size_observer import NEGATIVE, O_NEG, POSITIVE, WAITING, BacklashSizeObserver

PARAMS = load_params()
SP = PARAMS.size_observer
HYST = SP.sign_hysteresis_nm
MIN_WAIT = PARAMS.cycles(SP.wait_time_s)
MAX_WAIT = PARAMS.cycles(SP.max_wait_time_s)
HALF_WHEEL = PARAMS.driveline.fd_half_gap_rad / PARAMS.driveline.final_drive_ratio


def _observer(params: EcuParams = PARAMS) -> BacklashSizeObserver:
    obs = BacklashSizeObserver(params, shared_driveline(params.driveline, params.period_s))
    obs.initialise(10.0, 10.0, 1, HALF_WHEEL)
    assert obs.mode == POSITIVE
    return obs


def test_a_reversal_starts_once_the_torque_is_beyond_the_hysteresis() -> None:
    obs = _observer()
    obs._mode_logic(-(HYST - 1.0), 0, 0.0)
    assert obs.mode == POSITIVE
    obs._mode_logic(-(HYST + 1.0), 0, 0.0)
    assert obs.mode == WAITING and obs.target == NEGATIVE


def test_the_wait_ends_at_the_position_observers_contact_after_the_minimum_wait() -> None:
    """In the gap (position side 0) the wait goes on past the minimum; the contact on the
    target side ends it, and counts a reversal; without one, the maximum wait does."""
    assert MIN_WAIT + 2 < MAX_WAIT
    obs = _observer()
    obs._mode_logic(-500.0, 0, 0.0)
    for _ in range(MIN_WAIT + 1):
        obs._mode_logic(-500.0, 0, 0.0)
    assert obs.mode == WAITING and obs.reversals == 0
    obs._mode_logic(-500.0, NEGATIVE, 0.0)
    assert obs.mode == NEGATIVE and obs.reversals == 1
    obs = _observer()
    obs._mode_logic(-500.0, 0, 0.0)
    for _ in range(MAX_WAIT):
        obs._mode_logic(-500.0, 0, 0.0)
    assert obs.mode == NEGATIVE and obs.reversals == 1


def test_a_torque_turned_back_in_the_wait_waits_for_the_side_it_left() -> None:
    obs = _observer()
    obs._mode_logic(-500.0, 0, 0.0)
    assert obs.target == NEGATIVE
    obs._mode_logic(500.0, 0, 0.0)
    assert obs.mode == WAITING and obs.target == POSITIVE
    for _ in range(MIN_WAIT - 1):  # the contact reported at once: still the minimum wait
        obs._mode_logic(500.0, POSITIVE, 0.0)
        assert obs.mode == WAITING
    obs._mode_logic(500.0, POSITIVE, 0.0)
    assert obs.mode == POSITIVE


def test_every_new_contact_forgets_a_little_of_its_offset() -> None:
    """So a size change (wear) is followed: the offset's variance grows by
    (offset_forgetting_fraction x nominal half-gap)² at the contact (0 in the default
    calibration, where the first-innovation change detection does it)."""
    fraction = 0.05
    obs = _observer(replace(PARAMS, size_observer=replace(SP, offset_forgetting_fraction=fraction)))
    before = float(obs.ekf.kf.P[O_NEG, O_NEG])
    obs._mode_logic(-500.0, 0, 0.0)
    for _ in range(MAX_WAIT):
        obs._mode_logic(-500.0, 0, 0.0)
    assert obs.mode == NEGATIVE
    forget = (fraction * HALF_WHEEL) ** 2
    assert float(obs.ekf.kf.P[O_NEG, O_NEG]) == pytest.approx(before + forget, rel=1e-9)
