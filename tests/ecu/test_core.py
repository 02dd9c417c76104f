"""The pure step: determinism, fault injection and the output envelope."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ecu.controllers import ControlInputs, ObserverController, Phase
from ecu.core import Ecu
from ecu.evaluation import Evaluation, OracleFeed
from ecu.params import ConfigError, EcuParams, load_params
from ecu.signals import ControllerMode, EcuInputs, EcuOutputs, Fault, RequestMode
from hil.closed_loop import acceptance_case, ecu_inputs_from, with_stored_compliance
from plant_sim.scenario import load_scenario

PARAMS = load_params()
MAX_NM = PARAMS.driveline.max_clutch_torque_nm
RATE_STEP = PARAMS.supervisor.rate_limit_nm_per_s * PARAMS.period_s
HOLD = PARAMS.supervisor.hold_cycles


@pytest.fixture(scope="module")
def recorded() -> list[EcuInputs]:
    """ECU inputs of a closed-loop tip-in (2.5 s), recorded once."""
    sc = replace(load_scenario("tip_in_coast"), duration_s=2.5)
    ecu = Ecu(PARAMS)
    plant = sc.build_plant()
    out: list[EcuInputs] = []
    req = MAX_NM
    for k in range(round(sc.duration_s / plant.dt_s)):
        if k % 10 == 0:
            i = ecu_inputs_from(plant, plant.truck.vehicle.mass_kg)
            out.append(i)
            req = ecu.step(i, k // 10).clutch_request_nm
        sc.apply(plant)
        plant.step(req)
    return out


def _replay(inputs: list[EcuInputs], ecu: Ecu | None = None) -> list[EcuOutputs]:
    ecu = ecu or Ecu(PARAMS)
    return [ecu.step(i, j) for j, i in enumerate(inputs)]


def _in_envelope(outs: list[EcuOutputs]) -> None:
    last = MAX_NM
    for o in outs:
        assert 0.0 <= o.clutch_request_nm <= MAX_NM
        assert abs(o.clutch_request_nm - last) <= RATE_STEP + 1e-9
        last = o.clutch_request_nm


def test_same_inputs_give_bit_identical_outputs(recorded: list[EcuInputs]) -> None:
    a = _replay(recorded)
    b = _replay(recorded)
    assert a == b  # named-tuple equality: every float bit-identical (no NaN in a normal run)
    assert all(o.controller_mode == ControllerMode.OBSERVER for o in a[60:])


def test_normal_run_uses_the_observer_and_crosses(recorded: list[EcuInputs]) -> None:
    outs = _replay(recorded)
    _in_envelope(outs)
    phases = {o.phase for o in outs}
    assert {0, 1, 2} <= phases  # contact, crossing, hand-back
    assert outs[-1].contact_side == 1


def test_the_hand_back_waits_for_the_filters_contact_not_the_early_flag(
    recorded: list[EcuInputs],
) -> None:
    """The reported flag may go up half a cycle before the filter reaches the flank
    (nearest-sample flag); the controller is handed the filter's mode (a hand-back ramped
    up before the teeth meet pushes torque into the impact: the worn reversals' size error
    went 2 -> 4.5 % over seeds when the controller took the flag)."""
    ecu = Ecu(PARAMS)
    _replay(recorded[:100], ecu)
    pos = ecu.position
    pos.mode, pos.contact_due = 0, 1  # in the gap, the drive flank due within half a cycle
    assert pos.contact_side == 1  # what the ECU reports
    inputs = ecu._control_inputs(ecu._half_gap_rad())
    assert inputs is not None and inputs.contact_side == 0  # what the controller acts on


def _corrupt(
    inputs: list[EcuInputs], start: int, stop: int, **fields: float | None
) -> list[EcuInputs]:
    return [replace(i, **fields) if start <= j < stop else i for j, i in enumerate(inputs)]


@pytest.mark.parametrize(
    ("fields", "fallback", "flag"),
    [
        ({"wheel_speed_left_rad_s": None, "wheel_speed_right_rad_s": None},
         ControllerMode.BASELINE, Fault.STALE_INPUT),
        ({"output_shaft_speed_rad_s": math.nan}, ControllerMode.BASELINE, Fault.NAN_INPUT),
        ({"engine_speed_rad_s": math.inf}, ControllerMode.BASELINE, Fault.NAN_INPUT),
        ({"engine_torque_nm": 1.0e9}, ControllerMode.BASELINE, Fault.RANGE_INPUT),
        ({"gear": None}, ControllerMode.BASELINE, Fault.STALE_INPUT),
        ({"gear": 15.0}, ControllerMode.BASELINE, Fault.RANGE_INPUT),  # beyond the 14 gears
        ({"demand_torque_nm": None}, ControllerMode.PASS_THROUGH, Fault.STALE_INPUT),
        ({"demand_torque_nm": math.nan}, ControllerMode.PASS_THROUGH, Fault.NAN_INPUT),
    ],
)  # fmt: skip
def test_fault_injection_gives_the_documented_fallback(
    recorded: list[EcuInputs],
    fields: dict[str, float | None],
    fallback: ControllerMode,
    flag: Fault,
) -> None:
    start, stop = 80, 160  # covers the tip-in at cycle 100
    outs = _replay(_corrupt(recorded, start, stop, **fields))
    _in_envelope(outs)
    during = outs[start + HOLD + 1 : stop]
    assert all(o.controller_mode == fallback for o in during)
    assert all(flag in o.faults for o in during)
    if fallback == ControllerMode.PASS_THROUGH:
        assert all(o.request_mode == RequestMode.NO_REQUEST for o in during)
        reqs = [o.clutch_request_nm for o in during]
        assert reqs == sorted(reqs)  # ramps towards fully engaged
        assert reqs[-1] == MAX_NM
    else:
        assert all(o.request_mode == RequestMode.ACTIVE for o in during)


@pytest.mark.parametrize("gear", [0.0, -1.0], ids=["neutral", "reverse"])
def test_neutral_and_reverse_pause_the_observers_without_a_fault(
    recorded: list[EcuInputs], gear: float
) -> None:
    """ETC2 reports neutral (0) at every shift and reverse (< 0) when backing: driving
    states, not input faults. The observers pause (no path from the engine to the final
    drive, or a ratio the model lacks), the baseline drives, and on a forward gear again
    the observers restart on the engine torque's side with the size estimate kept."""
    start, stop = 150, 180  # after the tip-in's hand-back, in drive contact
    outs = _replay(_corrupt(recorded, start, stop, gear=gear))
    _in_envelope(outs)
    during = outs[start:stop]
    assert all(o.faults == Fault.NONE for o in during)
    assert all(o.controller_mode == ControllerMode.BASELINE for o in during)
    assert all(math.isnan(o.fd_position_rad) and not o.position_valid for o in during)
    back = outs[stop]
    assert back.faults == Fault.NONE and back.position_valid and back.contact_side == 1
    size_before = outs[start - 1].fd_half_gap_estimate_rad
    assert back.fd_half_gap_estimate_rad == pytest.approx(size_before, rel=0.02)
    recovered = [o.controller_mode for o in outs[stop:]]
    assert ControllerMode.OBSERVER in recovered
    first = recovered.index(ControllerMode.OBSERVER)
    assert first == PARAMS.supervisor.recovery_cycles - 1  # the supervisor's recovery
    assert all(m == ControllerMode.OBSERVER for m in recovered[first:])


def test_one_wheel_missing_is_tolerated(recorded: list[EcuInputs]) -> None:
    outs = _replay(_corrupt(recorded, 80, 160, wheel_speed_left_rad_s=None))
    assert all(o.controller_mode == ControllerMode.OBSERVER for o in outs[80:160])
    assert all(Fault.STALE_INPUT in o.faults for o in outs[90:160])


def test_short_gap_is_held_then_stale(recorded: list[EcuInputs]) -> None:
    start = 60
    outs = _replay(_corrupt(recorded, start, start + 20, output_shaft_speed_rad_s=None))
    held = outs[start : start + HOLD]
    assert all(o.controller_mode == ControllerMode.OBSERVER for o in held)
    assert all(Fault.MISSING_INPUT in o.faults and Fault.STALE_INPUT not in o.faults for o in held)
    assert outs[start + HOLD + 1].controller_mode == ControllerMode.BASELINE
    assert Fault.STALE_INPUT in outs[start + HOLD + 1].faults


def test_recovers_to_the_observer_after_the_fault(recorded: list[EcuInputs]) -> None:
    outs = _replay(_corrupt(recorded, 30, 40, output_shaft_speed_rad_s=None))
    assert outs[45].controller_mode == ControllerMode.BASELINE
    assert outs[-1].controller_mode == ControllerMode.OBSERVER


def test_diverged_filter_resets_degrades_and_recovers(recorded: list[EcuInputs]) -> None:
    ecu = Ecu(PARAMS)
    outs = [ecu.step(i, j) for j, i in enumerate(recorded[:60])]
    ecu.position.ekf.kf.P[:] = math.nan  # a diverged filter
    outs += [ecu.step(i, j + 60) for j, i in enumerate(recorded[60:])]
    _in_envelope(outs)
    o = outs[60]
    assert Fault.FILTER_RESET in o.faults
    assert Fault.POSITION_OBSERVER_INVALID in o.faults
    assert o.controller_mode == ControllerMode.BASELINE
    assert math.isfinite(o.fd_position_rad)
    assert outs[-1].controller_mode == ControllerMode.OBSERVER


def test_a_crossing_that_never_completes_restarts_the_observers_and_degrades(
    recorded: list[EcuInputs],
) -> None:
    """The driver tips out but the speeds never show the gap crossed (a missed crossing,
    e.g. a model far off the truck): after ``crossing_timeout_s`` the timeout is flagged,
    both observers restart on the side the engine torque pushes to, the position is
    distrusted (baseline ramps) until it has tracked again, and then the observer is back."""
    steady = replace(recorded[-1], demand_torque_nm=-500.0)
    inputs = recorded + [steady] * 400
    outs = _replay(inputs)
    _in_envelope(outs)
    timeout_cycles = PARAMS.cycles(PARAMS.observer_controller.crossing_timeout_s)
    first = next(j for j, o in enumerate(outs) if Fault.CROSSING_TIMEOUT in o.faults)
    start = max(j for j in range(1, first) if outs[j].phase == 1 and outs[j - 1].phase != 1)
    assert timeout_cycles - 1 <= first - start <= timeout_cycles
    # the timeout's own cycle stops the observers: no position, and none called valid
    assert math.isnan(outs[first].fd_position_rad) and not outs[first].position_valid
    after = outs[first + 2]
    assert not after.position_valid and Fault.POSITION_OBSERVER_INVALID in after.faults
    assert after.controller_mode == ControllerMode.BASELINE
    assert after.contact_side == 1  # restarted on the engine torque's side
    back = next(j for j in range(first + 1, len(outs)) if outs[j].position_valid)
    assert back - first >= PARAMS.guards.recovery_cycles
    assert any(o.controller_mode == ControllerMode.OBSERVER for o in outs[back:])


def _with_engine_offset(inputs: list[EcuInputs], cycle: int, rad_s: float) -> list[EcuInputs]:
    out = list(inputs)
    speed = out[cycle].engine_speed_rad_s
    assert speed is not None
    out[cycle] = replace(out[cycle], engine_speed_rad_s=speed + rad_s)
    return out


def test_an_engine_sample_no_torque_balance_reaches_is_held_for_one_cycle(
    recorded: list[EcuInputs],
) -> None:
    """In the crossing the capacity is low, so the engine's speed change over a cycle is
    pinned by its own torque: a sample 5 rad/s off is held (RANGE_INPUT at that cycle
    only), the good one after it is taken again. The clean replay holds none."""
    ecu = Ecu(PARAMS)
    clean = _replay(recorded, ecu)
    assert ecu.engine_speed_rejects == 0
    assert not any(Fault.RANGE_INPUT in o.faults for o in clean)
    k = next(j for j, o in enumerate(clean) if o.phase == Phase.CROSSING) + 1
    for rad_s in (5.0, -5.0):
        ecu = Ecu(PARAMS)
        outs = _replay(_with_engine_offset(recorded, k, rad_s), ecu)
        assert ecu.engine_speed_rejects == 1
        assert [j for j, o in enumerate(outs) if Fault.RANGE_INPUT in o.faults] == [k]
        _in_envelope(outs)


def test_a_loaded_contact_lets_a_spike_the_engine_torque_could_make_through(
    recorded: list[EcuInputs],
) -> None:
    """Driving at 1500 Nm, locked: the clutch can take the engine torque and its reserve,
    so the engine could gain 5 rad/s in a cycle (the observers' slip logic judges that
    sample) but not lose them, nor move 30. The good sample after the +5 one jumps back
    by as much, reachable from the one before: taken."""
    k = 200  # driving, 1 s after the tip-in
    for rad_s, held in ((5.0, 0), (-5.0, 1), (30.0, 1), (-30.0, 1)):
        ecu = Ecu(PARAMS)
        outs = _replay(_with_engine_offset(recorded[: k + 5], k, rad_s), ecu)
        assert ecu.engine_speed_rejects == held, rad_s
        assert [j for j, o in enumerate(outs) if Fault.RANGE_INPUT in o.faults] == [k] * held


def test_without_an_engine_torque_the_engine_speed_is_not_screened(
    recorded: list[EcuInputs],
) -> None:
    """The torque is what the balance needs: with EEC1's torque missing (stale) the
    speed samples, even one 30 rad/s off, are not judged by it."""
    k = 200
    inputs = [replace(i, engine_torque_nm=None) for i in recorded[: k + 5]]
    ecu = Ecu(PARAMS)
    _replay(_with_engine_offset(inputs, k, 30.0), ecu)
    assert ecu.engine_speed_rejects == 0


def test_a_persistent_contradiction_is_not_the_engine_speeds_to_lose(
    recorded: list[EcuInputs],
) -> None:
    """A frozen frame: 1500 Nm reported, the engine speed constant, while the clutch
    capacity falls into a crossing (no engine does that). The screen holds one sample,
    then takes the next one unreachable too as a contradiction and stays off until the
    samples fit again: never two samples held in a row, and the speed never goes stale.
    The ECU keeps retrying the crossing (observer, timeout or invalid, baseline, back),
    and each retry is a new contradiction: one hold each, tens of cycles apart (3 holds
    in the 400 cycles at 6e5d67a, 4 since the size observer's gross-outlier rule changed
    how soon a retry's size goes invalid)."""
    steady = replace(recorded[-1], demand_torque_nm=-500.0)
    ecu = Ecu(PARAMS)
    outs = _replay(recorded + [steady] * 400, ecu)
    held = [j for j, o in enumerate(outs) if Fault.RANGE_INPUT in o.faults]
    assert 1 <= len(held) == ecu.engine_speed_rejects
    assert all(b - a >= 50 for a, b in itertools.pairwise(held))
    assert not any(Fault.STALE_INPUT in o.faults for o in outs)


def test_a_wrong_gear_in_range_is_caught_by_the_shaft_speeds(recorded: list[EcuInputs]) -> None:
    """ETC2 reporting gear 3 in gear 10 passes every range check; ETC1's input shaft,
    4.6x faster than gear 3's ratio x the output shaft, gives it away: flagged
    RANGE_INPUT after GEAR_CHECK_CYCLES, the observers paused (the baseline drives), and
    plausible again the cycle the right gear is back. Without an input shaft speed there
    is no check, and the observers run on gear 3's ratio."""
    from ecu.core import GEAR_CHECK_CYCLES

    assert all(i.input_shaft_speed_rad_s is not None for i in recorded)
    wrong = [replace(i, gear=3.0) if 100 <= j < 150 else i for j, i in enumerate(recorded)]
    outs = _replay(wrong)
    _in_envelope(outs)
    clean = _replay(recorded)
    assert not any(Fault.RANGE_INPUT in o.faults for o in clean)
    first = next(j for j, o in enumerate(outs) if Fault.RANGE_INPUT in o.faults)
    assert first == 100 + GEAR_CHECK_CYCLES - 1
    assert all(Fault.RANGE_INPUT in o.faults for o in outs[first:150])
    assert all(o.controller_mode != ControllerMode.OBSERVER for o in outs[first:150])
    assert not any(Fault.RANGE_INPUT in o.faults for o in outs[150:])
    unchecked = _replay([replace(i, input_shaft_speed_rad_s=None) for i in wrong])
    assert any(o.controller_mode == ControllerMode.OBSERVER for o in unchecked[first:150])


def test_skipped_cycle_is_flagged(recorded: list[EcuInputs]) -> None:
    ecu = Ecu(PARAMS)
    ecu.step(recorded[0], 0)
    assert Fault.CYCLE_SKIPPED in ecu.step(recorded[1], 5).faults


def test_a_cycle_count_that_goes_back_cannot_make_a_held_engine_speed_fresh(
    locked_gear10: Callable[[float | None], EcuInputs],
) -> None:
    """A caller restarting its count at 0 while the engine-speed screen holds a sample:
    the held sample stays at least a cycle old, and a speed that then stops arriving is
    STALE after the hold, as always (its age went negative before, and it never was)."""
    ecu = Ecu(PARAMS)
    inputs = locked_gear10
    for cycle in range(1000, 1100):
        ecu.step(inputs(103.917), cycle)
    restart = ecu.step(inputs(143.917), 0)  # unreachable from the last sample: held
    assert Fault.RANGE_INPUT in restart.faults and Fault.CYCLE_SKIPPED in restart.faults
    assert ecu.monitor.age["engine_speed_rad_s"] >= 1
    outs = [ecu.step(inputs(None), cycle) for cycle in range(1, 10)]
    hold = PARAMS.supervisor.hold_cycles
    assert all(Fault.STALE_INPUT in o.faults for o in outs[hold:])
    assert all(o.controller_mode != ControllerMode.OBSERVER for o in outs[hold:])


def test_a_cycle_count_must_be_a_whole_number(recorded: list[EcuInputs]) -> None:
    import numpy as np

    ecu = Ecu(PARAMS)
    assert ecu.step(recorded[0], np.int64(0)).cycle == 0  # numpy's integers count too
    for bad in (1.5, math.inf, math.nan, "2"):
        with pytest.raises(TypeError, match="cycle must be a whole number"):
            ecu.step(recorded[1], bad)  # type: ignore[arg-type]


@pytest.mark.parametrize("bad", [10**400, "104", b"1", True, 1j, object()])
def test_a_signal_that_is_no_number_is_flagged_not_raised(
    recorded: list[EcuInputs], bad: object
) -> None:
    """An int beyond a float, a string, bytes, a bool, a complex: NaN, flagged, the step
    goes on (it raised OverflowError or TypeError, or took "104" as 104 rad/s)."""
    ecu = Ecu(PARAMS)
    for j, row in enumerate(recorded[:20]):
        ecu.step(row, j)
    out = ecu.step(replace(recorded[20], engine_speed_rad_s=bad), 20)  # type: ignore[arg-type]
    assert Fault.NAN_INPUT in out.faults
    assert 0.0 <= out.clutch_request_nm <= MAX_NM


def test_a_controller_nan_moves_the_request_towards_the_engaged_clutch(
    recorded: list[EcuInputs],
) -> None:
    """The envelope's clip takes NaN to its lower bound, 0 Nm, the open clutch: a NaN from
    a controller must go the other way, to the safe engaged clutch, at the rate limit."""
    ecu = Ecu(PARAMS)
    outs = [ecu.step(row, j) for j, row in enumerate(recorded[:60])]
    assert ecu._active is not None and outs[-1].request_mode == RequestMode.ACTIVE
    before = outs[-1].clutch_request_nm
    ecu._active.step = lambda _inputs: math.nan  # type: ignore[method-assign]
    after = [ecu.step(row, 60 + j) for j, row in enumerate(recorded[60:70])]
    step = PARAMS.supervisor.rate_limit_nm_per_s * PARAMS.period_s
    assert all(Fault.REQUEST_LIMITED in o.faults for o in after)
    assert after[0].clutch_request_nm == min(MAX_NM, before + step)
    assert [o.clutch_request_nm for o in after] == sorted(o.clutch_request_nm for o in after)


def test_the_envelope_limits_a_controllers_request_and_says_so(
    recorded: list[EcuInputs],
) -> None:
    """A controller asking far above the request: raised by the rate limit only, flagged
    REQUEST_LIMITED; asking for the request it has: no flag; asking below 0 Nm: down at
    the rate limit to 0 Nm, never below, flagged every cycle."""
    ecu = Ecu(PARAMS)
    outs = [ecu.step(row, j) for j, row in enumerate(recorded[:60])]
    assert ecu._active is not None and outs[-1].request_mode == RequestMode.ACTIVE
    before = outs[-1].clutch_request_nm
    assert before + RATE_STEP < MAX_NM
    ecu._active.step = lambda _inputs: MAX_NM  # type: ignore[method-assign]
    up = ecu.step(recorded[60], 60)
    assert up.clutch_request_nm == before + RATE_STEP
    assert Fault.REQUEST_LIMITED in up.faults
    held = up.clutch_request_nm
    ecu._active.step = lambda _inputs: held  # type: ignore[method-assign]
    same = ecu.step(recorded[61], 61)
    assert same.clutch_request_nm == held and Fault.REQUEST_LIMITED not in same.faults
    ecu._active.step = lambda _inputs: -500.0  # type: ignore[method-assign]
    down = [ecu.step(row, 62 + j) for j, row in enumerate(recorded[62:82])]
    reqs = [o.clutch_request_nm for o in down]
    assert all(Fault.REQUEST_LIMITED in o.faults for o in down)
    assert min(reqs) == 0.0 and reqs[-1] == 0.0
    assert reqs[0] == max(0.0, held - RATE_STEP)


def test_all_inputs_missing_is_safe_pass_through() -> None:
    ecu = Ecu(PARAMS)
    outs = [ecu.step(EcuInputs(), j) for j in range(50)]
    assert all(o.controller_mode == ControllerMode.PASS_THROUGH for o in outs)
    assert all(o.request_mode == RequestMode.NO_REQUEST for o in outs)
    assert all(o.clutch_request_nm == MAX_NM for o in outs)
    assert all(math.isnan(o.fd_position_rad) for o in outs)


def test_oracle_only_through_the_evaluation_object(recorded: list[EcuInputs]) -> None:
    plain = _replay(recorded)
    assert all(o.controller_mode != ControllerMode.ORACLE for o in plain)
    feed = OracleFeed()
    feed.set(-0.02, 0.02, -1)
    outs = _replay(recorded[:80], Ecu(PARAMS, Evaluation(oracle=feed)))
    assert outs[-1].controller_mode == ControllerMode.ORACLE
    assert outs[-1].fd_half_gap_rad == 0.02


maybe = st.one_of(
    st.none(),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-50.0, 300.0),
)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.tuples(maybe, maybe, maybe, maybe, maybe, maybe, maybe), min_size=5, max_size=40)
)
def test_request_never_leaves_the_envelope(rows: list[tuple[float | None, ...]]) -> None:
    ecu = Ecu(PARAMS)
    last = MAX_NM
    for j, r in enumerate(rows):
        gear = None if r[6] is None or not math.isfinite(r[6]) else float(abs(r[6]) % 15)
        o = ecu.step(EcuInputs(r[0], r[1], r[2], r[3], r[4], r[5], gear), j)
        assert 0.0 <= o.clutch_request_nm <= MAX_NM
        assert abs(o.clutch_request_nm - last) <= RATE_STEP + 1e-9
        last = o.clutch_request_nm


def _handback(target: int, engine_nm: float, share: float, slip: float = 0.0) -> float:
    """The observer controller's request after many hand-back cycles at a constant input."""
    ctl = ObserverController(PARAMS)
    ctl.reset(-target, 0.0)
    ctl.phase, ctl.target = Phase.HANDBACK, target
    inp = ControlInputs(engine_nm, engine_nm, target * slip, 0.0, 0.02, target, 28.0, share)
    out = 0.0
    for _ in range(400):
        out = ctl.step(inp)
        ctl.phase = Phase.HANDBACK  # hold it there: slip 0 would end the hand-back
    return out


def test_drive_side_handback_aims_at_the_locked_share_of_the_engine_torque() -> None:
    """At zero slip a hand-back requests share x engine torque: the torque a locked clutch
    carries, so the slip derivative is zero and lock-up is no torque step."""
    assert math.isclose(_handback(1, 1500.0, 0.57), 0.57 * 1500.0, rel_tol=1e-9)
    # with slip the slip term adds on top
    gain = PARAMS.observer_controller.handback_slip_gain_nms_per_rad
    assert math.isclose(_handback(1, 1500.0, 0.57, 10.0), 0.57 * 1500.0 + gain * 10.0)
    # coast: the same share of the engine's drag (applied since the coast lock-up at
    # near-zero slip, where (1 - share) x drag was the step left at lock-up)
    assert math.isclose(_handback(-1, -150.0, 0.57), 0.57 * 150.0, rel_tol=1e-9)


def test_the_coast_hand_back_aims_at_the_drag_below_gear_12() -> None:
    """A tip-out's contact comes while the engine torque is still falling through zero (+50
    Nm here) to its drag (the coast demand, -150 Nm): in gears 11 and down the coast
    hand-back aims at the lock share of the drag, not of the torque passing zero (gear 10,
    total ratio 6.19); in gear 12 (3.94) and up at the engine torque, as on the drive side."""
    p = PARAMS.observer_controller

    def settled(target: int, engine_nm: float, demand_nm: float, ratio: float) -> float:
        ctl = ObserverController(PARAMS)
        ctl.reset(-target, 0.0)
        ctl.phase, ctl.target = Phase.HANDBACK, target
        inp = ControlInputs(demand_nm, engine_nm, 0.0, 0.0, 0.02, target, ratio, 0.98)
        out = 0.0
        for _ in range(400):
            out = ctl.step(inp)
            ctl.phase = Phase.HANDBACK  # hold it there: slip 0 would end the hand-back
        return out

    assert 3.94 < p.coast_handback_drag_min_total_ratio < 4.87  # between gears 12 and 11
    assert settled(-1, 50.0, -150.0, 6.19) == pytest.approx(0.98 * 150.0)
    assert settled(-1, -200.0, -150.0, 6.19) == pytest.approx(0.98 * 200.0)  # the larger
    assert settled(-1, 50.0, -150.0, 3.94) == pytest.approx(0.98 * 50.0)
    # the drive side keeps the engine torque: its demand is far above it at the contact
    assert settled(1, 800.0, 1500.0, 6.19) == pytest.approx(0.98 * 800.0)


def _handback_phase_after(
    target: int, slips: list[float], fresh: list[bool] | None = None
) -> Phase:
    """The observer controller's phase after hand-back cycles at the given slips (rad/s,
    counted in the target's direction), fast slipping mode (the calibrated ramp); ``fresh``:
    per cycle, whether the slip came from samples received that cycle."""
    ctl = ObserverController(PARAMS)
    ctl.reset(-target, 0.0)
    ctl.phase, ctl.target = Phase.HANDBACK, target
    for k, s in enumerate(slips):
        new = True if fresh is None else fresh[k]
        inp = ControlInputs(target * 150.0, target * 150.0, target * s, 0.0, 0.02, target)
        ctl.step(inp._replace(slip_fresh=new))
    return ctl.phase


def test_a_held_speed_sample_does_not_count_towards_lock_up() -> None:
    """EEC1 or ETC1 not received: the ECU holds the last value, and a held engine speed
    against a fresh output shaft reads the slip closing in a flare. Those cycles neither
    count nor break the two-cycle lock-up count (two lost EEC1 frames in a gear 10 tip-in
    ended the hand-back against a slipping clutch, bench/spike_faults.py --drops)."""
    assert _handback_phase_after(1, [1.0, 1.0], [False, False]) == Phase.HANDBACK
    assert _handback_phase_after(1, [1.0, 1.0, 1.0], [False, True, False]) == Phase.HANDBACK
    assert _handback_phase_after(1, [1.0, 1.0, 1.0], [True, False, True]) == Phase.CONTACT
    assert _handback_phase_after(1, [1.0, 5.0, 1.0], [True, False, True]) == Phase.CONTACT


def test_the_coast_hand_back_locks_up_only_at_near_zero_slip() -> None:
    """Drive side: two cycles below lock_slip_rad_s (2 rad/s) end the hand-back. Coast side:
    the contact capacity that follows sticks the clutch at once, so the hand-back waits for
    coast_lock_slip_rad_s (0.25 rad/s): at 1 rad/s that would be a torque step."""
    p = PARAMS.observer_controller
    assert p.lock_slip_rad_s == 2.0 and p.coast_lock_slip_rad_s == 0.25
    assert _handback_phase_after(1, [1.0, 1.0]) == Phase.CONTACT
    assert _handback_phase_after(-1, [1.0] * 50) == Phase.HANDBACK
    assert _handback_phase_after(-1, [1.0, 0.2]) == Phase.HANDBACK  # two cycles in a row
    assert _handback_phase_after(-1, [1.0, 0.2, 0.2]) == Phase.CONTACT


def test_a_hand_back_that_never_locks_up_ends_at_its_timeout() -> None:
    p = PARAMS.observer_controller
    n = PARAMS.cycles(p.handback_timeout_s)
    assert _handback_phase_after(-1, [1.0] * (n - 1)) == Phase.HANDBACK
    assert _handback_phase_after(-1, [1.0] * n) == Phase.CONTACT


@pytest.mark.parametrize("target", [1, -1])
def test_a_demand_reversed_during_the_hand_back_starts_a_new_crossing(target: int) -> None:
    """The teeth are on the target side: the new crossing goes back from there, at the
    crossing law's torque (within [min, max crossing torque]), not at the lock torque."""
    p = PARAMS.observer_controller
    ctl = ObserverController(PARAMS)
    ctl.reset(-target, 0.0)
    ctl.phase, ctl.target = Phase.HANDBACK, target
    slipping = ControlInputs(target * 1500.0, target * 1500.0, target * 5.0, 0.0, 0.02, target)
    ctl.step(slipping)
    assert ctl.phase == Phase.HANDBACK
    reversed_ = ControlInputs(-target * 400.0, target * 1500.0, target * 5.0, 0.0, 0.02, target)
    out = ctl.step(reversed_)
    assert ctl.phase == Phase.CROSSING
    assert (ctl.side, ctl.target) == (target, -target)
    assert p.min_torque_nm <= out <= p.max_crossing_torque_nm


def _crossing_request(
    target: int,
    slip: float,
    contact_side: int,
    total_ratio: float = 28.2,
    params: EcuParams = PARAMS,
) -> float:
    """One crossing cycle's request towards ``target``, far from the far flank (the law's
    P term beyond its cap), at the slip (engine minus input side) and observer contact;
    ``total_ratio`` gearbox x final drive (28.2: gear 4)."""
    ctl = ObserverController(params)
    ctl.reset(-target, 150.0)
    ctl.phase, ctl.target, ctl.side = Phase.CROSSING, target, -target
    inp = ControlInputs(
        target * 150.0, -target * 20.0, slip, -target * 0.02, 0.02, contact_side, total_ratio
    )
    return ctl.step(inp)


def test_a_tip_out_gap_holds_the_coast_gap_torque_unless_the_clutch_brakes_it() -> None:
    """Tip-out (target -1) in the gap: a stuck clutch or one slipping towards the coast
    side gets the coast gap torque; one slipping against the crossing (engine faster than
    the input side, beyond the lock-up slip) keeps the law's torque, as do a tip-out still
    in contact and a tip-in's gap."""
    p = PARAMS.observer_controller
    law = p.max_crossing_torque_nm  # the P term is beyond the cap this far from the flank
    assert p.coast_gap_torque_nm < p.min_torque_nm
    assert _crossing_request(-1, 0.0, 0) == p.coast_gap_torque_nm
    assert _crossing_request(-1, -3.0, 0) == p.coast_gap_torque_nm
    assert _crossing_request(-1, p.lock_slip_rad_s - 0.1, 0) == p.coast_gap_torque_nm
    assert _crossing_request(-1, p.lock_slip_rad_s + 0.1, 0) == law
    assert _crossing_request(-1, 45.0, 0) == law
    assert _crossing_request(-1, 0.0, 1) == law  # not yet in the gap
    assert _crossing_request(1, 0.0, 0) == law  # a tip-in's gap (gear 4)
    assert _crossing_request(-1, 0.0, 1, total_ratio=3.08) == law  # gear 13, not in the gap
    assert _crossing_request(-1, 0.0, 0, total_ratio=3.08) == p.coast_gap_torque_nm


@pytest.mark.parametrize("contact_side", [-1, 0])
def test_a_high_gear_tip_in_crosses_at_the_high_gear_crossing_torque(contact_side: int) -> None:
    """A tip-in (target +1) at a total ratio up to high_gear_crossing_max_total_ratio
    (gears 10 and up) asks for the high-gear cap from the crossing's first cycle, before
    the gap opens too (the clutch must come down far enough to break loose before the
    contact); above that ratio, the law's cap; never below the minimum torque."""
    p = PARAMS.observer_controller
    high = p.high_gear_crossing_max_total_ratio
    assert p.high_gear_crossing_torque_nm < p.max_crossing_torque_nm
    for ratio in (0.81 * 3.08, 6.19, high):
        assert _crossing_request(1, 0.0, contact_side, ratio) == p.high_gear_crossing_torque_nm
    for ratio in (high + 0.01, 7.64, 28.2):
        assert _crossing_request(1, 0.0, contact_side, ratio) == p.max_crossing_torque_nm
    low = replace(p, high_gear_crossing_torque_nm=p.min_torque_nm / 2.0)
    params = replace(PARAMS, observer_controller=low)
    assert _crossing_request(1, 0.0, contact_side, 6.19, params) == p.min_torque_nm


def test_a_high_gear_crossing_torque_above_the_crossing_cap_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match=r"high_gear_crossing_torque_nm must not exceed"):
        replace(PARAMS.observer_controller, high_gear_crossing_torque_nm=151.0)


def test_a_coast_gap_torque_above_the_crossing_cap_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match=r"coast_gap_torque_nm must not exceed"):
        replace(PARAMS.observer_controller, coast_gap_torque_nm=200.0)


def _shaped(period_s: float, target: int = 1, slip: float = 5.0) -> list[float]:
    """The first 30 hand-back requests at 1500 Nm engine torque, share 0.8, a constant slip,
    with the slipping driveline's mode period ``period_s``."""
    ctl = ObserverController(PARAMS)
    ctl.reset(-target, 150.0)
    ctl.phase, ctl.target = Phase.CROSSING, target
    inp = ControlInputs(
        target * 1500.0, target * 1500.0, target * slip, 0.0, 0.02, target, 28.0, 0.8, period_s
    )
    out = [ctl.step(inp)]  # the contact: the hand-back starts in this cycle
    out += [ctl.step(inp) for _ in range(29)]
    return out


def test_a_slow_slipping_mode_gets_the_shaped_hand_back() -> None:
    """Gear 4 (the slipping driveline's mode 0.25 s): the shape's levels x the lock torque,
    each for its fraction of the period in whole cycles, then the lock torque and the slip
    term at once; no lock-up is counted while the shape runs (the slip is 0 there)."""
    p = PARAMS.observer_controller
    f = 0.8 * 1500.0
    out = _shaped(0.25)
    spans = [round(x * 0.25 / PARAMS.period_s) for x in p.handback_shape_periods]
    assert spans == [6, 8, 5, 4]
    expected = [
        lv * f for lv, n in zip(p.handback_shape_levels, spans, strict=True) for _ in range(n)
    ]
    want = f + p.handback_slip_gain_nms_per_rad * 5.0
    expected += [want] * (30 - len(expected))
    assert out == [pytest.approx(x) for x in expected]
    ctl = ObserverController(PARAMS)
    ctl.phase, ctl.target = Phase.CROSSING, 1
    locked = ControlInputs(1500.0, 1500.0, 0.0, 0.0, 0.02, 1, 28.0, 0.8, 0.25)
    for _ in range(sum(spans)):
        ctl.step(locked)
        assert ctl.phase == Phase.HANDBACK  # zero slip does not end the shape
    ctl.step(locked)
    ctl.step(locked)
    assert ctl.phase == Phase.CONTACT


def test_a_fast_slipping_mode_and_the_coast_side_keep_the_calibrated_ramp() -> None:
    """Gear 10 (0.07 s) and tip-outs: the ramp at the calibrated drive-shaft torque rate."""
    p = PARAMS.observer_controller
    step = p.handback_rate_wheel_nm_per_s * PARAMS.period_s / 28.0
    out = _shaped(0.07)
    assert [b - a for a, b in itertools.pairwise(out[:21])] == [pytest.approx(step)] * 20
    coast = _shaped(0.25, target=-1)
    assert coast[1] - coast[0] == pytest.approx(step)


def test_high_gears_ramp_the_drive_hand_back_at_the_clutch_rate() -> None:
    """Gear 13 (total ratio 3.08): the wheel rate alone would be 390 Nm a cycle at the
    clutch, so the drive side's ramp is the clutch rate (100 Nm a cycle); the coast side
    keeps the wheel rate. In gear 4 (28) the wheel rate is the slower and stays; gear 9
    (7.64) is capped too; in gear 8 (11.4) the wheel rate is still the faster (105 Nm a
    cycle), but the cap stops at gear 9's ratio."""
    p = PARAMS.observer_controller
    wheel_step = p.handback_rate_wheel_nm_per_s * PARAMS.period_s / 3.08
    assert wheel_step > 3.0 * p.handback_rate_clutch_nm_per_s * PARAMS.period_s
    for target, step in ((1, p.handback_rate_clutch_nm_per_s * PARAMS.period_s), (-1, wheel_step)):
        ctl = ObserverController(PARAMS)
        ctl.reset(-target, 150.0)
        ctl.phase, ctl.target = Phase.CROSSING, target
        inp = ControlInputs(
            target * 1500.0, target * 1500.0, target * 5.0, 0.0, 0.02, target, 3.08, 0.99, 0.02
        )
        out = [ctl.step(inp) for _ in range(3)]  # still short of the lock torque
        assert [b - a for a, b in itertools.pairwise(out)] == [pytest.approx(step)] * 2, target
    assert _shaped(0.07)[1] - _shaped(0.07)[0] == pytest.approx(
        p.handback_rate_wheel_nm_per_s * PARAMS.period_s / 28.0
    )
    clutch_step = p.handback_rate_clutch_nm_per_s * PARAMS.period_s
    for ratio, share, step in ((7.64, 0.98, clutch_step), (11.4, 0.95, None)):
        # gear 9 inside the cap's total ratio; gear 8 above it: the wheel rate stays
        ctl = ObserverController(PARAMS)
        ctl.reset(-1, 150.0)
        ctl.phase, ctl.target = Phase.CROSSING, 1
        inp = ControlInputs(1500.0, 1500.0, 5.0, 0.0, 0.02, 1, ratio, share, 0.02)
        out = [ctl.step(inp) for _ in range(3)]
        want = step or p.handback_rate_wheel_nm_per_s * PARAMS.period_s / ratio
        assert (ratio <= p.handback_rate_clutch_max_total_ratio) == (step is not None)
        assert [b - a for a, b in itertools.pairwise(out)] == [pytest.approx(want)] * 2
    assert p.handback_rate_wheel_nm_per_s * PARAMS.period_s / 11.4 > clutch_step * 1.04


def test_the_drive_hand_back_ramps_from_the_capacity_the_clutch_still_has() -> None:
    """A gear 13 tip-in's crossing asks for 30 Nm, but the actuator (10 + 30 ms) has only
    come down to ~150 Nm by the contact: the drive ramp starts there (150 + one clutch-rate
    step), not from the 30 Nm request, which would first take the capacity further down.
    The coast side keeps ramping from its last request, and so does an unknown capacity."""
    p = PARAMS.observer_controller
    step = p.handback_rate_clutch_nm_per_s * PARAMS.period_s

    def first_handback(target: int, capacity_nm: float) -> float:
        ctl = ObserverController(PARAMS)
        ctl.reset(-target, 0.0)
        inp = ControlInputs(
            target * 1500.0, target * 1500.0, target * 5.0, 0.0, 0.02, 0, 3.08, 0.99, 0.02
        )
        ctl.step(inp)  # crossing: 30 Nm (high-gear tip-in), 10 Nm (a tip-out's gap)
        assert ctl.phase == Phase.CROSSING
        last = ctl._last_nm
        out = ctl.step(inp._replace(contact_side=target, capacity_nm=capacity_nm))
        assert ctl.phase == Phase.HANDBACK
        return out - last

    lift = 150.0 - p.high_gear_crossing_torque_nm
    assert first_handback(1, 150.0) == pytest.approx(lift + step)
    assert first_handback(1, 0.0) == pytest.approx(step)
    assert first_handback(1, 10.0) == pytest.approx(step)  # below the request: from the request
    wheel_step = p.handback_rate_wheel_nm_per_s * PARAMS.period_s / 3.08
    assert first_handback(-1, 150.0) == pytest.approx(wheel_step)


def test_the_controller_gets_the_actuator_models_capacity(recorded: list[EcuInputs]) -> None:
    """The capacity a hand-back starts from is the ECU's own estimate: its requests
    through the actuator's dead time and lag, as the observers use it."""
    ecu = Ecu(PARAMS)
    seen: list[tuple[float, float]] = []
    for j, inputs in enumerate(recorded[:150]):
        ecu.step(inputs, j)
        inp = ecu._control_inputs(ecu._half_gap_rad())
        assert inp is not None
        seen.append((inp.capacity_nm, ecu.actuator.capacity_nm))
    assert all(a == b for a, b in seen)
    assert len({a for a, _ in seen}) > 10  # it moves with the requests


@pytest.mark.parametrize(("gear", "mass_kg"), [(4, 15000.0), (4, 40000.0), (13, 40000.0)])
def test_lock_share_gives_a_slipping_clutch_zero_slip_acceleration(
    gear: int, mass_kg: float
) -> None:
    """With the clutch carrying the lock share of the engine torque, the engine
    ((T_e - T_c) / J_e) and the driven side (T_c / J_drv, every inertia behind the clutch
    referred to it) accelerate alike: the slip stops changing."""
    d = PARAMS.driveline
    ecu = Ecu(PARAMS)
    ecu.monitor.values["vehicle_mass_kg"] = mass_kg
    ecu.monitor.age["vehicle_mass_kg"] = 0
    n_tot = d.gear_ratios[gear - 1] * d.final_drive_ratio
    share = ecu._lock_share(d.gear_ratios[gear - 1])
    j_e = d.engine_inertia_kgm2
    # driven side at the clutch: input side, then output side and wheels+vehicle through the gear
    j_wheel_side = d.output_side_inertia_kgm2 * d.final_drive_ratio**2 + (
        d.wheel_inertia_kgm2 + mass_kg * d.wheel_radius_m**2
    )
    j_drv = d.gearbox_input_inertia_kgm2 + j_wheel_side / n_tot**2
    t_e = 1500.0
    t_c = share * t_e
    assert math.isclose((t_e - t_c) / j_e, t_c / j_drv, rel_tol=1e-12)
    assert 0.0 < share < 1.0


def test_a_stored_compliance_is_adopted_at_start_and_then_follows_the_truck(
    recorded: list[EcuInputs],
) -> None:
    """An ECU told its shafts are 10 % softer than nominal (a stored adaptation value)
    runs its position observer on that from the first cycle; driving a nominal truck, the
    size observer's λ learns otherwise after the tip-in contact and the position observer
    follows it in steps (measured: 1.1 -> 1.08 -> 1.06 -> 1.04 within 2.5 s)."""
    ecu = Ecu(with_stored_compliance(PARAMS, 1.1, 0.01))
    ecu.step(recorded[0], 0)
    assert ecu.position.compliance_scale == 1.1
    for j, i in enumerate(recorded[1:], start=1):
        ecu.step(i, j)
    assert ecu.position.compliance_scale <= 1.06
    assert ecu.size.compliance[0] < 1.05


def test_an_uncertain_stored_compliance_is_not_adopted(recorded: list[EcuInputs]) -> None:
    ecu = Ecu(with_stored_compliance(PARAMS, 1.1, 0.05))
    ecu.step(recorded[0], 0)
    assert ecu.position.compliance_scale == 1.0


def test_a_stored_compliance_out_of_range_is_a_one_line_config_error() -> None:
    from ecu.errors import ConfigError
    from ecu.params import params_from_dict

    with pytest.raises(ConfigError, match=r"size_observer\.initial_compliance_scale"):
        params_from_dict({"size_observer": {"initial_compliance_scale": 3.0}})


def test_steady_driving_teaches_nothing_about_the_compliance() -> None:
    """One second of steady drive at 1200 Nm (twist ~6 half-gaps): the odometry sees one
    twist only, so λ must stay as uncertain as it started and nothing is offered for
    storing. (Until the size observer's start covariance carried λ's share of the offset,
    λ's std fell from 0.2 to 0.01 here within a cycle, which would have stored a value
    learned from nothing and frozen the next drive's learning.)"""
    case = acceptance_case("tip_out g10 40t")
    sc = replace(case.scenario, duration_s=1.0)
    ecu = Ecu(PARAMS)
    plant = sc.build_plant(case.truck)
    req = MAX_NM
    for k in range(round(sc.duration_s / plant.dt_s)):
        if k % 10 == 0:
            req = ecu.step(
                ecu_inputs_from(plant, plant.truck.vehicle.mass_kg), k // 10
            ).clutch_request_nm
        sc.apply(plant)
        plant.step(req)
    assert ecu.size.compliance[1] > 0.15
    assert ecu.learned_compliance() is None


def test_a_stored_compliance_has_its_matrices_built_before_the_first_step() -> None:
    """Adopting at the first step must not build matrices inside it (~50 us each)."""
    from ecu.model import adapted_driveline

    params = with_stored_compliance(PARAMS, 1.13, 0.01)
    Ecu(params)
    d = params.driveline
    model = adapted_driveline(d, params.period_s, 1.13)
    built = len(model._full_cache)
    assert built > 0
    model.full_matrices(d.gear_ratios[3], True, False, False, d.vehicle_mass_kg)
    assert len(model._full_cache) == built  # already there
