"""Every state x event of the controller-mode state machine (ecu/supervisor.py table)."""

from __future__ import annotations

import pytest

from ecu.signals import ControllerMode as M
from ecu.supervisor import Supervisor

R = 3  # recovery cycles in these tests

# events: (baseline_inputs_ok, observer_inputs_ok, observers_ok, controller_in_contact,
# controller_in_handback)
EVENTS = {
    "all_good": (True, True, True, True, False),
    "all_good_mid_crossing": (True, True, True, False, False),
    "observer_inputs_lost": (True, False, True, True, False),
    "observer_invalid": (True, True, False, True, False),
    "observer_invalid_mid_crossing": (True, True, False, False, False),
    "observer_invalid_in_handback": (True, True, False, False, True),
    "observer_inputs_lost_in_handback": (True, False, True, False, True),
    "baseline_inputs_lost": (False, True, True, True, False),
    "baseline_inputs_lost_in_handback": (False, True, False, False, True),
    "everything_lost": (False, False, False, True, False),
}


def _in_state(state: M, preferred: M = M.OBSERVER) -> Supervisor:
    sup = Supervisor(preferred, R)
    sup.mode = state
    return sup


# expected next state after ONE event from each state (preferred = OBSERVER)
ONE_STEP = {
    (M.OBSERVER, "all_good"): M.OBSERVER,
    (M.OBSERVER, "all_good_mid_crossing"): M.OBSERVER,
    (M.OBSERVER, "observer_inputs_lost"): M.BASELINE,
    (M.OBSERVER, "observer_invalid"): M.BASELINE,
    (M.OBSERVER, "observer_invalid_mid_crossing"): M.BASELINE,
    # the hand-back uses neither estimate: a bad observer waits for it to end
    (M.OBSERVER, "observer_invalid_in_handback"): M.OBSERVER,
    (M.OBSERVER, "observer_inputs_lost_in_handback"): M.BASELINE,
    (M.OBSERVER, "baseline_inputs_lost"): M.PASS_THROUGH,
    (M.OBSERVER, "baseline_inputs_lost_in_handback"): M.PASS_THROUGH,
    (M.OBSERVER, "everything_lost"): M.PASS_THROUGH,
    (M.BASELINE, "all_good"): M.BASELINE,  # needs R good cycles first
    (M.BASELINE, "all_good_mid_crossing"): M.BASELINE,
    (M.BASELINE, "observer_inputs_lost"): M.BASELINE,
    (M.BASELINE, "observer_invalid"): M.BASELINE,
    (M.BASELINE, "observer_invalid_mid_crossing"): M.BASELINE,
    (M.BASELINE, "observer_invalid_in_handback"): M.BASELINE,
    (M.BASELINE, "observer_inputs_lost_in_handback"): M.BASELINE,
    (M.BASELINE, "baseline_inputs_lost"): M.PASS_THROUGH,
    (M.BASELINE, "baseline_inputs_lost_in_handback"): M.PASS_THROUGH,
    (M.BASELINE, "everything_lost"): M.PASS_THROUGH,
    (M.PASS_THROUGH, "all_good"): M.PASS_THROUGH,  # needs R good cycles first
    (M.PASS_THROUGH, "all_good_mid_crossing"): M.PASS_THROUGH,
    (M.PASS_THROUGH, "observer_inputs_lost"): M.PASS_THROUGH,
    (M.PASS_THROUGH, "observer_invalid"): M.PASS_THROUGH,
    (M.PASS_THROUGH, "observer_invalid_mid_crossing"): M.PASS_THROUGH,
    (M.PASS_THROUGH, "observer_invalid_in_handback"): M.PASS_THROUGH,
    (M.PASS_THROUGH, "observer_inputs_lost_in_handback"): M.PASS_THROUGH,
    (M.PASS_THROUGH, "baseline_inputs_lost"): M.PASS_THROUGH,
    (M.PASS_THROUGH, "baseline_inputs_lost_in_handback"): M.PASS_THROUGH,
    (M.PASS_THROUGH, "everything_lost"): M.PASS_THROUGH,
}

# expected state after the event repeated R times
REPEATED = dict(ONE_STEP)
REPEATED[(M.BASELINE, "all_good")] = M.OBSERVER
REPEATED[(M.PASS_THROUGH, "all_good")] = M.BASELINE
REPEATED[(M.PASS_THROUGH, "all_good_mid_crossing")] = M.BASELINE
REPEATED[(M.PASS_THROUGH, "observer_inputs_lost")] = M.BASELINE
REPEATED[(M.PASS_THROUGH, "observer_invalid")] = M.BASELINE
REPEATED[(M.PASS_THROUGH, "observer_invalid_mid_crossing")] = M.BASELINE
REPEATED[(M.PASS_THROUGH, "observer_invalid_in_handback")] = M.BASELINE
REPEATED[(M.PASS_THROUGH, "observer_inputs_lost_in_handback")] = M.BASELINE


@pytest.mark.parametrize(("state", "event"), sorted(ONE_STEP, key=str))
def test_one_event(state: M, event: str) -> None:
    sup = _in_state(state)
    assert sup.step(*EVENTS[event]) == ONE_STEP[(state, event)]


@pytest.mark.parametrize(("state", "event"), sorted(REPEATED, key=str))
def test_event_held_for_recovery_time(state: M, event: str) -> None:
    sup = _in_state(state)
    for _ in range(R):
        mode = sup.step(*EVENTS[event])
    assert mode == REPEATED[(state, event)]


def test_upgrade_waits_for_the_crossing_to_end() -> None:
    sup = _in_state(M.BASELINE)
    for _ in range(2 * R):
        assert sup.step(*EVENTS["all_good_mid_crossing"]) == M.BASELINE
    assert sup.step(*EVENTS["all_good"]) == M.OBSERVER


def test_a_bad_observer_in_a_hand_back_degrades_once_it_ends() -> None:
    """The hand-back runs to its end on the observer law; the cycle it is over (contact, or
    a new crossing), a still-bad observer hands over to the baseline."""
    sup = _in_state(M.OBSERVER)
    for _ in range(2 * R):
        assert sup.step(*EVENTS["observer_invalid_in_handback"]) == M.OBSERVER
    assert sup.step(*EVENTS["observer_invalid"]) == M.BASELINE
    sup = _in_state(M.OBSERVER)
    sup.step(*EVENTS["observer_invalid_in_handback"])
    assert sup.step(*EVENTS["observer_invalid_mid_crossing"]) == M.BASELINE


def test_oracle_keeps_a_hand_back_like_the_observer() -> None:
    sup = _in_state(M.ORACLE, preferred=M.ORACLE)
    assert sup.step(*EVENTS["observer_invalid_in_handback"]) == M.ORACLE
    assert sup.step(*EVENTS["observer_inputs_lost_in_handback"]) == M.BASELINE


def test_baseline_preferred_never_goes_to_observer() -> None:
    sup = _in_state(M.BASELINE, preferred=M.BASELINE)
    for _ in range(5 * R):
        assert sup.step(*EVENTS["all_good"]) == M.BASELINE


def test_oracle_preferred_upgrades_to_oracle_and_degrades_like_observer() -> None:
    sup = _in_state(M.BASELINE, preferred=M.ORACLE)
    for _ in range(R):
        mode = sup.step(*EVENTS["all_good"])
    assert mode == M.ORACLE
    assert sup.step(*EVENTS["observer_inputs_lost"]) == M.BASELINE


def test_power_up_is_pass_through_then_upgrades() -> None:
    sup = Supervisor(M.OBSERVER, R)
    assert sup.mode == M.PASS_THROUGH
    modes = [sup.step(*EVENTS["all_good"]) for _ in range(3 * R)]
    assert modes[R - 1] == M.BASELINE
    assert modes[-1] == M.OBSERVER


def test_pass_through_is_not_a_preferred_mode() -> None:
    with pytest.raises(ValueError):
        Supervisor(M.PASS_THROUGH, R)


def test_recovery_needs_consecutive_good_cycles() -> None:
    """A loss in the middle of the recovery time starts the count again: R - 1 good
    cycles, one lost, R - 1 good again is still PASS_THROUGH (likewise BASELINE ->
    OBSERVER with the observer)."""
    sup = Supervisor(M.OBSERVER, R)
    for _ in range(R - 1):
        assert sup.step(*EVENTS["all_good"]) == M.PASS_THROUGH
    assert sup.step(*EVENTS["baseline_inputs_lost"]) == M.PASS_THROUGH
    for _ in range(R - 1):
        assert sup.step(*EVENTS["all_good"]) == M.PASS_THROUGH
    assert sup.step(*EVENTS["all_good"]) == M.BASELINE
    sup = _in_state(M.BASELINE)
    for _ in range(R - 1):
        assert sup.step(*EVENTS["all_good"]) == M.BASELINE
    assert sup.step(*EVENTS["observer_invalid"]) == M.BASELINE
    for _ in range(R - 1):
        assert sup.step(*EVENTS["all_good"]) == M.BASELINE
    assert sup.step(*EVENTS["all_good"]) == M.OBSERVER
