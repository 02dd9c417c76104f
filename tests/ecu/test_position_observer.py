"""Position observer details: the clutch lock-up decision, the slip direction and the
upstream speed's process noise."""

from __future__ import annotations

import pytest

from ecu.model import ANGLE, GB_TWIST, TWIST, WU, adapted_driveline, shared_driveline
from ecu.params import load_params
from ecu.position_observer import BacklashPositionObserver


def _slipping_observer() -> BacklashPositionObserver:
    p = load_params()
    obs = BacklashPositionObserver(p, shared_driveline(p.driveline, p.period_s))
    obs.initialise(10.0, 10.0, 10.0, 1, 0.0065)
    obs.locked = False
    return obs


#: what "far beyond the speed noise" is for the measured slip in these tests, rad/s
EVIDENCE = 1.0


def _slip_state(
    obs: BacklashPositionObserver, slip: float, n_tot: float, measured: float | None = None
) -> None:
    """One clutch-state decision at 10 rad/s on the input side with this model slip; the
    speeds show the same slip unless ``measured`` says otherwise."""
    w_e = 10.0 * n_tot + slip
    obs._clutch_state(w_e, 500.0, 600.0, n_tot, slip if measured is None else measured, EVIDENCE)


def test_clutch_locks_when_the_slip_changes_sign_even_between_large_samples() -> None:
    """A fast lock-up: +2 rad/s then -1.9 rad/s one cycle later; the clutch stuck between."""
    n_tot = 6.19
    obs = _slipping_observer()
    _slip_state(obs, 2.0, n_tot)
    assert not obs.locked
    _slip_state(obs, -1.9, n_tot)
    assert obs.locked
    assert abs(obs.ekf.kf.x[WU] * n_tot - (10.0 * n_tot - 1.9)) < 1e-9  # input side = engine


@pytest.mark.parametrize("measured", [-6.0, 6.0])
def test_a_slip_sign_change_the_speeds_do_not_show_near_zero_does_not_lock(
    measured: float,
) -> None:
    """The model's slip goes +2 -> -1.9 rad/s, but the speeds show 6 rad/s of slip, beyond
    the 4 rad/s unlock bound: the clutch went through zero slip without sticking (-6: it
    slips on the other way) or the model's slip crossed on its own error (+6: on the same
    way). It stays slipping, on the side the speeds show (it locked, and a gear 7
    tip-out's gap opened at the wrong time: 28 % of the gap off)."""
    n_tot = 6.19
    obs = _slipping_observer()
    obs._slip_side = 1  # the engine ahead of the input side
    _slip_state(obs, 2.0, n_tot)
    _slip_state(obs, -1.9, n_tot, measured=measured)
    assert not obs.locked
    assert obs._slip_side == (1 if measured > 0.0 else -1)


def test_a_model_slip_at_zero_the_speeds_contradict_does_not_lock() -> None:
    """Just broken away on the torque test, the model's input side is still at the
    engine's speed (0.1 rad/s of slip), while the speeds show 5.5 rad/s: the clutch slips
    (it locked, and a gear 6 tip-out's unloading ran a cycle with the engine's inertia on
    the shafts: the gap opened late, 31 % of the gap off)."""
    n_tot = 6.19
    obs = _slipping_observer()
    obs._slip_side = 1
    _slip_state(obs, 0.1, n_tot, measured=5.5)
    assert not obs.locked
    assert obs._slip_side == 1
    _slip_state(obs, 0.1, n_tot, measured=0.5)  # the speeds agree: the usual lock-up
    assert obs.locked


def test_a_fast_lock_up_locks_though_the_measured_slip_lags_it() -> None:
    """A coast lock-up closing 6.5 rad/s in a cycle (-6.05 -> +0.5): the measured slip,
    the engine sample against the output shaft's window mean, still reads -4.7 rad/s,
    within the cycle's change: the clutch stuck (kept slipping, the model's slip ran to
    +8 rad/s against a locked truck after a lost ETC1 frame)."""
    n_tot = 6.19
    obs = _slipping_observer()
    obs._slip_side = -1
    _slip_state(obs, -6.05, n_tot)
    _slip_state(obs, 0.5, n_tot, measured=-4.7)
    assert obs.locked


def test_a_slip_sign_change_with_the_speeds_within_the_unlock_bound_still_locks() -> None:
    """3.9 rad/s of measured slip is beyond the noise but inside the 4 rad/s bound (the
    output shaft's window mean lags an accelerating engine by ~2 rad/s in gear 1): a
    fast lock-up, as before."""
    n_tot = 6.19
    obs = _slipping_observer()
    _slip_state(obs, 2.0, n_tot)
    _slip_state(obs, -1.9, n_tot, measured=3.9)
    assert obs.locked


def test_clutch_still_slips_while_the_slip_creeps_down_slowly() -> None:
    n_tot = 6.19
    obs = _slipping_observer()
    for slip in (1.2, 1.0, 0.8, 0.6, 0.4):
        _slip_state(obs, slip, n_tot)
        assert not obs.locked, slip
    _slip_state(obs, 0.2, n_tot)
    assert obs.locked


N_TOT_GEAR_7 = 4.57 * 3.08


def _wound_up_observer() -> BacklashPositionObserver:
    """Locked in gear 7 with the gearbox mesh wound up: the locked pair needs ~675 Nm at
    the clutch while the engine gives 350 Nm."""
    p = load_params()
    obs = BacklashPositionObserver(p, shared_driveline(p.driveline, p.period_s))
    obs.initialise(10.0, 10.0, 10.0, 1, 0.0065)
    obs.ekf.kf.x[GB_TWIST] = 2.0e-4
    return obs


def _broken_away_observer() -> tuple[BacklashPositionObserver, float, int]:
    """Locked in gear 7 until the torque test breaks it away: (observer, n_tot, slip side)."""
    obs, n_tot = _wound_up_observer(), N_TOT_GEAR_7
    # the capacity is down to 600 Nm: the locked pair cannot be held
    obs._clutch_state(10.0 * n_tot, 350.0, 600.0, n_tot, 0.0, EVIDENCE)
    assert not obs.locked
    assert obs._slip_side != 0
    return obs, n_tot, obs._slip_side


def test_a_clutch_that_breaks_away_slips_the_way_the_torque_pushed_it() -> None:
    """Unlocked by torque: the model's clutch torque has the needed torque's sign even
    when the measured slip is still noise of the other sign (a tip-out's first cycle)."""
    obs, n_tot, side = _broken_away_observer()
    # one cycle later the measured slip reads slightly the other way (noise)
    obs.step(10.0, 10.0, 1e-6, 1e-6, 10.0 * n_tot - 0.8 * side, 0.05**2, 350.0, 600.0,
             4.57, 40000.0, 0.0065)  # fmt: skip
    assert obs.source_torque_nm == side * 600.0


def test_a_break_away_side_the_speeds_clearly_contradict_is_corrected() -> None:
    """The torque test can take the wrong side when the model's torque lags the truck (a
    softer model): a measured slip far beyond the speed noise the other way wins, when
    the output shaft moves the way the other side's clutch torque pushes it."""
    obs, n_tot, side = _broken_away_observer()
    # the clutch braked the input side (output shaft 0.1 rad/s down at the wheel) and the
    # engine runs 3 rad/s the other way from it (noise: ~0.05 rad/s)
    w1 = 10.0 - 0.1 * side
    obs.step(w1, 10.0, 1e-6, 1e-6, w1 * n_tot - 3.0 * side, 0.05**2, 350.0, 600.0,
             4.57, 40000.0, 0.0065)  # fmt: skip
    assert not obs.locked
    assert obs.source_torque_nm == -side * 600.0


@pytest.mark.parametrize("spike", [0.16, 1.0])
def test_an_output_shaft_spike_does_not_flip_the_slip_side(spike: float) -> None:
    """One output-shaft sample high (0.5 and 3 rad/s at the shaft) reads, through the gear
    ratio, as a slip far the other way; but the sample moved the way this side's clutch
    torque pushes the output shaft, not the other side's: the side is kept (it flipped,
    and a gear 4 tip-out went to the baseline fallback: 50 % RMS)."""
    obs, n_tot, side = _broken_away_observer()
    w1 = 10.0 + spike * side
    w_e = 10.0 * n_tot + 1.0 * side  # the engine 1 rad/s ahead of the input side, this side
    obs.step(w1, 10.0, 1e-6, 1e-6, w_e, 0.05**2, 350.0, 600.0,
             4.57, 40000.0, 0.0065)  # fmt: skip
    assert (w_e - w1 * n_tot) * side < -EVIDENCE  # the measured slip says the other side
    assert not obs.locked
    assert obs.source_torque_nm == side * 600.0


def test_a_locked_pair_a_hair_over_the_capacity_does_not_break_away() -> None:
    """The model's clutch torque is only as good as its shaft torque: a falling capacity
    met within a few percent is not a break-away (a softer model's lagging torque read
    2 Nm over 660 Nm in a gear 10 tip-out the truck's clutch held through)."""
    n_tot = N_TOT_GEAR_7
    for over, breaks in ((1.02, False), (1.10, True)):
        obs = _wound_up_observer()
        needed = obs._locked_clutch_torque_nm(obs.ekf.kf.x, 350.0, n_tot)
        obs._clutch_state(10.0 * n_tot, 350.0, needed / over, n_tot, 0.0, EVIDENCE)
        assert obs.locked is not breaks, over


def test_a_break_away_the_speeds_never_show_is_undone() -> None:
    """Broken away by the torque test, the model's slip runs to -2 rad/s while the engine
    and the output shaft agree within their noise: the truck's clutch held, so the model's
    locks again (else the filter diverges with its speed innovations gated out)."""
    obs, n_tot, _side = _broken_away_observer()
    _slip_state(obs, -1.2, n_tot, measured=-0.2)  # within the noise both ways: no decision
    assert not obs.locked
    _slip_state(obs, -2.0, n_tot, measured=0.1)
    assert obs.locked
    assert abs(obs.ekf.kf.x[WU] * n_tot - (10.0 * n_tot - 2.0)) < 1e-9  # input side = engine


def test_a_slip_the_speeds_have_shown_is_not_undone_by_them_reading_near_zero() -> None:
    """Once the speeds have shown the break-away's slip, a measured slip near zero is the
    lock-up approaching (which the model's own slip decides), not a clutch that held."""
    obs, n_tot, _side = _broken_away_observer()
    _slip_state(obs, -3.0, n_tot, measured=-2.5)  # the truck slips as well
    _slip_state(obs, -2.0, n_tot, measured=-0.5)
    assert not obs.locked


def test_adopting_a_compliance_keeps_the_shaft_torque_and_scales_the_twist() -> None:
    """In contact under load, switching to a model 10 % more compliant must not step the
    torque the observer believes the shafts carry: the twist grows by the same 10 %."""
    p = load_params()
    obs = BacklashPositionObserver(p, shared_driveline(p.driveline, p.period_s))
    obs.initialise(10.0, 10.0, 10.0, 1, 0.0065, 0.02)
    torque, twist = obs.shaft_torque_nm, obs.twist_rad
    var = float(obs.ekf.kf.P[TWIST, TWIST])
    obs.adopt_model(adapted_driveline(p.driveline, p.period_s, 1.1), 1.1)
    assert obs.compliance_scale == 1.1
    assert obs.twist_rad == pytest.approx(1.1 * twist, rel=1e-12)
    assert obs.shaft_torque_nm == pytest.approx(torque, rel=1e-12)
    assert float(obs.ekf.kf.P[TWIST, TWIST]) == pytest.approx(1.21 * var, rel=1e-12)
    # and back: relative to the scale in use, not to nominal
    obs.adopt_model(shared_driveline(p.driveline, p.period_s), 1.0)
    assert obs.twist_rad == pytest.approx(twist, rel=1e-12)


@pytest.mark.parametrize("side", [-1, 1])
def test_half_the_overtravel_at_a_contact_winds_the_shaft(side: int) -> None:
    """The gap model ran 0.2 α̂ past the flank in the cycle the teeth met: the contact is
    pinned at α̂ and half of that travel is the shaft's wind-up since the impact (on
    either flank)."""
    p = load_params()
    obs = BacklashPositionObserver(p, shared_driveline(p.driveline, p.period_s))
    alpha = 0.0065
    obs.initialise(10.0, 10.0, 10.0, -side, alpha)
    obs.mode = 0  # in the final-drive gap
    x = obs.ekf.kf.x
    x[ANGLE], x[TWIST] = side * 1.2 * alpha, 0.0
    obs._switch(alpha)
    assert obs.mode == side
    assert x[ANGLE] == pytest.approx(side * alpha)
    assert x[TWIST] == pytest.approx(side * 0.1 * alpha)


@pytest.mark.parametrize(
    ("start", "end", "flag"),
    [
        (0.6, 0.9, 1),  # 0.1 α̂ left, a third of the last cycle's 0.3 α̂: due
        (0.5, 0.8, 0),  # 0.2 α̂ left, two thirds of it: the next sample is nearer
        (-0.6, -0.95, -1),  # the coast flank alike
        (0.99, 0.95, 0),  # moving away from the flank it is next to
        (0.9, 1.02, 0),  # past α̂ (overtravel): the measurements' call
    ],
)
def test_a_contact_due_within_half_a_cycle_is_flagged_and_nothing_is_pinned(
    start: float, end: float, flag: int
) -> None:
    """In the gap the ECU's contact flag is the flank the estimate reaches within half
    the next cycle at the last cycle's travel; mode and position stay the filter's."""
    p = load_params()
    obs = BacklashPositionObserver(p, shared_driveline(p.driveline, p.period_s))
    alpha = 0.0065
    obs.initialise(10.0, 10.0, 10.0, 1, alpha)
    obs.mode = 0
    obs._x_keep[ANGLE] = start * alpha
    obs.ekf.kf.x[ANGLE] = end * alpha
    obs.contact_due = obs._contact_due(alpha)
    assert obs.contact_side == flag
    assert obs.mode == 0
    assert obs.ekf.kf.x[ANGLE] == end * alpha
    obs.mode = 1  # in contact the flag is the mode's
    assert obs.contact_side == 1


def _locked_in_gear_7(gb_side: int) -> tuple[BacklashPositionObserver, float]:
    """Locked in gear 7, the gearbox mesh closed on ``gb_side``, a capacity well above what
    the locked pair needs (no break-away by torque)."""
    p = load_params()
    obs = BacklashPositionObserver(p, shared_driveline(p.driveline, p.period_s))
    obs.initialise(10.0, 10.0, 10.0, gb_side, 0.0065)
    assert obs.locked and obs.gb_mode == gb_side
    return obs, N_TOT_GEAR_7


def _locked_state(obs: BacklashPositionObserver, n_tot: float, measured: float) -> None:
    obs._clutch_state(10.0 * n_tot, 350.0, 2500.0, n_tot, measured, EVIDENCE)


@pytest.mark.parametrize("side", [1, -1])
def test_a_locked_model_unlocks_when_the_speeds_show_a_slip_no_mesh_opening_explains(
    side: int,
) -> None:
    """The model locked at a slip reversal while the truck's clutch went on slipping (the
    input side rebounding off a coast impact past the engine, inertia +10 %): with the
    engine as the input side's measurement it explained the output shaft by chattering its
    gearbox gap every cycle (53 % RMS on the gear 4 tip-out). A measured slip far beyond
    its noise that pushes the closed mesh further into its flank is a slipping clutch."""
    obs, n_tot = _locked_in_gear_7(side)
    _locked_state(obs, n_tot, 2.0 * side)  # beyond the noise, not beyond the 4 rad/s floor
    assert obs.locked
    _locked_state(obs, n_tot, 6.0 * side)
    assert not obs.locked
    assert obs._slip_side == side


@pytest.mark.parametrize("side", [1, -1])
def test_a_slip_a_gearbox_gap_opening_explains_needs_three_cycles_to_unlock(side: int) -> None:
    """With the clutch locked, the output shaft leaving the flank the mesh closed on (a
    gearbox gap opening the model has not seen yet) separates the engine and the output
    shaft the same way for a cycle or two: only a slip that lasts is the clutch's."""
    obs, n_tot = _locked_in_gear_7(side)
    for _ in range(2):
        _locked_state(obs, n_tot, -6.0 * side)
        assert obs.locked
    _locked_state(obs, n_tot, 0.0)  # the mesh closed again: the count starts over
    for _ in range(2):
        _locked_state(obs, n_tot, -6.0 * side)
        assert obs.locked
    _locked_state(obs, n_tot, -6.0 * side)
    assert not obs.locked
    assert obs._slip_side == -side


def test_a_locked_model_with_its_gearbox_gap_open_is_not_unlocked_by_the_speeds() -> None:
    """In the model's gearbox gap the output shaft does not measure the input side."""
    obs, n_tot = _locked_in_gear_7(1)
    obs.gb_mode = 0
    for _ in range(4):
        _locked_state(obs, n_tot, 6.0)
    assert obs.locked


def test_a_start_with_the_clutch_slipping_puts_the_input_side_on_the_output_shaft() -> None:
    """A restart inside a slipping hand-back (after a dropout, or neutral): the input side
    turns with the output shaft through the closed mesh, the engine 3 rad/s ahead of it.
    Started at the engine's speed, the stiff mesh took the slip as a twist rate and the
    filter diverged and reset for 50 cycles (tests/ecu/test_core.py, neutral)."""
    p = load_params()
    obs = BacklashPositionObserver(p, shared_driveline(p.driveline, p.period_s))
    w1, n_tot = 17.36, 2.01 * 3.08
    obs.initialise(w1, w1, (w1 * n_tot + 2.9) / n_tot, 1, 0.0065, 0.05, slip_side=1)
    assert not obs.locked and obs.ekf.kf.x[WU] == w1
    locked = BacklashPositionObserver(p, shared_driveline(p.driveline, p.period_s))
    locked.initialise(w1, w1, w1 + 0.01, 1, 0.0065, 0.05)
    assert locked.locked and locked.ekf.kf.x[WU] == w1 + 0.01  # locked: the engine's speed


def test_a_reset_while_slipping_puts_the_input_side_on_the_output_shaft() -> None:
    obs = _slipping_observer()
    obs.ekf.kf.x[TWIST] = float("nan")  # diverged: the next step resets it
    obs.step(10.0, 10.0, 1e-4, 1e-4, 10.0 * 6.19 + 3.0, 1e-2, 500.0, 600.0, 2.01, 40000.0, 0.0065)
    assert obs.ekf.resets == 1
    assert abs(obs.ekf.kf.x[WU] - obs.ekf.kf.x[0]) < 0.05  # not the engine's 10.48 rad/s


def _locked_observer() -> BacklashPositionObserver:
    p = load_params()
    obs = BacklashPositionObserver(p, shared_driveline(p.driveline, p.period_s))
    obs.initialise(10.0, 10.0, 10.0, 1, 0.0065)
    assert obs.locked
    return obs


def _upstream_var(obs: BacklashPositionObserver, n_tot: float, mass_kg: float = 40000.0) -> float:
    gear = n_tot / obs.n_fd
    phi, gamma = obs.model.full_matrices(gear, obs.locked, False, False, mass_kg)
    return obs._upstream_speed_var(phi, gamma, 500.0, n_tot)


@pytest.mark.parametrize("gear", [16.41, 9.16, 2.01, 1.0])
def test_the_locked_upstream_speed_noise_is_the_engine_torque_error_at_most_the_speeds(
    gear: float,
) -> None:
    """Locked and settled: σ = σ_T·T/((J_e + J_in)·n_tot) on ω_u (wheel frame) plus the
    engine inertia's uncertainty on the cycle's predicted change, never above the speed
    states' noise, which slipping and the first cycles after a lock-up keep. In gear 1
    that is a ninth of the speeds' 0.02 rad/s (1 rad/s a cycle at the engine, which the
    engine speed then overrode every cycle); in gear 13, the speeds' value."""
    p = load_params()
    po, d = p.position_observer, p.driveline
    obs = _locked_observer()
    n_tot = gear * obs.n_fd
    sigma_t = po.locked_upstream_torque_noise_nm * p.period_s
    sigma_t /= (d.engine_inertia_kgm2 + d.gearbox_input_inertia_kgm2) * n_tot
    speeds = po.speed_process_noise_rad_s**2
    obs.engine_inertia_std_fraction = 0.0
    assert _upstream_var(obs, n_tot) == pytest.approx(min(speeds, sigma_t**2), rel=1e-12)
    if gear == 1.0:
        assert _upstream_var(obs, n_tot) == speeds
    elif gear == 2.01:
        assert _upstream_var(obs, n_tot) < speeds
    else:
        assert _upstream_var(obs, n_tot) < speeds / 10.0
    obs.engine_inertia_std_fraction = 0.2  # a cold ECU's engine inertia: more noise, capped
    assert _upstream_var(obs, n_tot) >= min(speeds, sigma_t**2)
    assert _upstream_var(obs, n_tot) <= speeds
    obs.locked = False
    assert _upstream_var(obs, n_tot) == speeds


def test_a_lock_up_widens_the_upstream_speed_and_settles_on_the_speeds_noise() -> None:
    """The clutch sticks somewhere inside the cycle: the input side is set to the engine
    speed, known to the engine's change over the cycle (added to its variance), and the
    speeds' process noise holds for lockup_settle_cycles before the locked pair's."""
    p = load_params()
    n_tot = 9.16 * 3.08
    obs = _slipping_observer()
    obs._w_e_last, obs._w_e_now = 10.0 * n_tot, 10.0 * n_tot + 4.0  # 4 rad/s in the cycle
    before = obs.ekf.kf.P[WU, WU]
    obs._relock(10.0 * n_tot + 4.0, n_tot)
    assert obs.locked
    assert obs.ekf.kf.P[WU, WU] == pytest.approx(before + (4.0 / n_tot) ** 2, rel=1e-12)
    obs.engine_inertia_std_fraction = 0.0
    speeds = p.position_observer.speed_process_noise_rad_s**2
    settle = p.position_observer.lockup_settle_cycles
    assert settle > 0
    assert obs._settle_left == settle  # the locked cycles left: step counts them down
    assert _upstream_var(obs, n_tot) == speeds
    obs._settle_left = 1
    assert _upstream_var(obs, n_tot) == speeds
    obs._settle_left = 0
    assert _upstream_var(obs, n_tot) < speeds / 10.0


def test_each_locked_step_counts_towards_the_settled_upstream_noise() -> None:
    """After a lock-up the speeds' noise holds for lockup_settle_cycles locked steps, then
    the locked pair's; a step slipping does not count."""
    p = load_params()
    settle = p.position_observer.lockup_settle_cycles
    obs = _locked_observer()
    obs._relock_state()  # a lock-up
    n_tot, w = 9.16 * 3.08, 10.0
    for k in range(settle + 2):
        assert obs._settle_left == max(0, settle - k)
        obs.step(w, w, 1e-4, 1e-4, w * n_tot, 1e-2, 200.0, 600.0, 9.16, 40000.0, 0.0065)
        assert obs.locked
    obs._relock_state()  # a fresh lock-up, then a slipping step
    obs.locked = False
    before = obs._settle_left
    obs._one_sample = None
    obs.step(w, w, 1e-4, 1e-4, w * n_tot + 20.0, 1e-2, 200.0, 600.0, 9.16, 40000.0, 0.0065)
    assert not obs.locked
    assert obs._settle_left == before == settle


def test_a_filter_diverged_in_its_update_restarts_from_the_measured_speeds() -> None:
    """The speeds jump from 10 to 25 rad/s and stay there (a state the filter cannot
    follow): the update diverges and resets. The reset state is this cycle's measurement,
    on the contact flank, not the state the observer was started with 10 rad/s ago."""
    p = load_params()
    obs = BacklashPositionObserver(p, shared_driveline(p.driveline, p.period_s))
    alpha = 0.0065
    obs.initialise(10.0, 10.0, 10.0, 1, alpha)
    n_tot = 2.01 * 3.08
    for w in [10.0] * 30 + [25.0] * 30:
        obs.step(w, w, 1e-4, 1e-4, w * n_tot, 1e-2, 500.0, 3600.0, 2.01, 40000.0, alpha)
        if obs.ekf.resets:
            break
    assert obs.ekf.resets == 1 and not obs.valid
    assert "filter reset" in obs.events
    x = obs.ekf.kf.x
    assert (x[0], x[1], x[WU]) == (25.0, 25.0, 25.0)
    assert obs.mode == 1 and x[ANGLE] == pytest.approx(alpha)
