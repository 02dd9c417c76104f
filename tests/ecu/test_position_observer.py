"""Position observer details: the clutch lock-up decision."""

from __future__ import annotations

from ecu.model import WU, shared_driveline
from ecu.params import load_params
from ecu.position_observer import BacklashPositionObserver


def _slipping_observer() -> BacklashPositionObserver:
    p = load_params()
    obs = BacklashPositionObserver(p, shared_driveline(p.driveline, p.period_s))
    obs.initialise(10.0, 10.0, 10.0, 1, 0.0065)
    obs.locked = False
    return obs


def test_clutch_locks_when_the_slip_changes_sign_even_between_large_samples() -> None:
    """A fast lock-up: +2 rad/s then -1.9 rad/s one cycle later; the clutch stuck between."""
    n_tot = 6.19
    obs = _slipping_observer()
    obs._clutch_state(10.0 * n_tot + 2.0, 500.0, 600.0, n_tot)
    assert not obs.locked
    obs._clutch_state(10.0 * n_tot - 1.9, 500.0, 600.0, n_tot)
    assert obs.locked
    assert abs(obs.ekf.kf.x[WU] * n_tot - (10.0 * n_tot - 1.9)) < 1e-9  # input side = engine


def test_clutch_still_slips_while_the_slip_creeps_down_slowly() -> None:
    n_tot = 6.19
    obs = _slipping_observer()
    for slip in (1.2, 1.0, 0.8, 0.6, 0.4):
        obs._clutch_state(10.0 * n_tot + slip, 500.0, 600.0, n_tot)
        assert not obs.locked, slip
    obs._clutch_state(10.0 * n_tot + 0.2, 500.0, 600.0, n_tot)
    assert obs.locked
