"""The controller laws of ecu.controllers, cycle by cycle on hand-made inputs.

test_core.py covers the hand-back variants; here: the shared contact capacity, when a
crossing starts and is abandoned, the crossing torque's cap by the demand, the hand-back's
floor, and the baseline's two ramps with their calibrated timing.
"""

from __future__ import annotations

import pytest

from ecu.controllers import (
    BaselineController,
    ControlInputs,
    ObserverController,
    Phase,
    contact_capacity_nm,
)
from ecu.params import load_params

PARAMS = load_params()
P = PARAMS.observer_controller
B = PARAMS.baseline
MAX_NM = PARAMS.driveline.max_clutch_torque_nm
TRIGGER = P.trigger_demand_nm
HALF = 0.02


def _inp(demand: float, engine: float, side: int, slip: float = 0.0, pos: float = HALF, **kw):  # type: ignore[no-untyped-def]
    return ControlInputs(demand, engine, slip, pos, HALF, side, **kw)


def test_the_contact_capacity_passes_the_larger_torque_with_the_reserve_and_a_slip_term() -> None:
    """gain·max(|engine|, |demand|) + offset + K·|slip| (1.15·1000 + 60 + 20·2 = 1250 Nm
    with the default calibration), on either side."""
    inp = _inp(demand=-400.0, engine=-1000.0, side=-1, slip=-2.0)
    want = P.reserve_gain * 1000.0 + P.reserve_offset_nm + P.lock_slip_gain_nms_per_rad * 2.0
    assert contact_capacity_nm(P, inp) == pytest.approx(want)
    assert want > 1000.0  # the reserve: the clutch does not slip in contact
    ctl = ObserverController(PARAMS)
    ctl.reset(-1, 0.0)
    assert ctl.step(inp) == pytest.approx(want)
    assert ctl.phase == Phase.CONTACT


@pytest.mark.parametrize("make", [ObserverController, BaselineController])
def test_a_crossing_starts_once_the_demand_turns_by_more_than_the_trigger(make: type) -> None:
    below = make(PARAMS)
    below.reset(1, 500.0)
    below.step(_inp(demand=-(TRIGGER - 1.0), engine=0.0, side=1))
    assert below.phase == Phase.CONTACT
    above = make(PARAMS)
    above.reset(1, 500.0)
    above.step(_inp(demand=-(TRIGGER + 1.0), engine=0.0, side=1))
    assert above.phase in (Phase.CROSSING, Phase.SLOW_RAMP)


def test_in_contact_the_side_follows_the_position_observer() -> None:
    """The observer reports the coast flank: a coast demand is no reversal there."""
    ctl = ObserverController(PARAMS)
    ctl.reset(1, 500.0)
    ctl.step(_inp(demand=-300.0, engine=-300.0, side=-1, pos=-HALF))
    assert ctl.phase == Phase.CONTACT and ctl.side == -1


def test_the_crossing_torque_is_capped_by_the_demand() -> None:
    """A tip-out to -80 Nm from the drive flank: the P law asks 4000·0.04 = 160 Nm, the
    crossing cap is 150 Nm, but the clutch never carries more than the driver asks: 80."""
    ctl = ObserverController(PARAMS)
    ctl.reset(1, 500.0)
    out = ctl.step(_inp(demand=-80.0, engine=200.0, side=1))
    assert ctl.phase == Phase.CROSSING
    assert P.kp_nm_per_rad * 2 * HALF > P.max_crossing_torque_nm > 80.0 > P.min_torque_nm
    assert out == pytest.approx(80.0)


def test_a_demand_turned_back_before_the_gap_opened_returns_to_contact() -> None:
    ctl = ObserverController(PARAMS)
    ctl.reset(1, 500.0)
    ctl.step(_inp(demand=-300.0, engine=200.0, side=1))
    assert ctl.phase == Phase.CROSSING
    back = _inp(demand=400.0, engine=250.0, side=1)
    out = ctl.step(back)
    assert ctl.phase == Phase.CONTACT and ctl.side == 1
    assert out == pytest.approx(contact_capacity_nm(P, back))


def test_the_hand_back_never_asks_less_than_the_minimum_torque() -> None:
    ctl = ObserverController(PARAMS)
    ctl.reset(-1, 0.0)
    ctl.phase, ctl.target = Phase.HANDBACK, 1
    out = ctl.step(_inp(demand=10.0, engine=0.0, side=1, total_ratio=30.0))
    assert out == P.min_torque_nm


def test_a_reset_clears_a_crossing_timeout() -> None:
    ctl = ObserverController(PARAMS)
    ctl.timed_out = True
    ctl.reset(1, 500.0)
    assert not ctl.timed_out and ctl.phase == Phase.CONTACT


@pytest.mark.parametrize(
    ("side", "slow_s"), [(-1, B.tip_in_slow_time_s), (1, B.tip_out_slow_time_s)]
)
def test_the_baseline_ramps_slow_for_its_calibrated_time_then_fast_to_fully_engaged(
    side: int, slow_s: float
) -> None:
    """From slow_start_nm at slow_rate for the tip-in's (tip-out's) slow time, then at
    fast_rate up to the fully engaged clutch, which ends the reversal on the other side."""
    ctl = BaselineController(PARAMS)
    ctl.reset(side, 500.0)
    demand = -side * 800.0
    dt = PARAMS.period_s
    slow_cycles = round(slow_s / dt)
    outs, phases = [], []
    for _ in range(2000):
        outs.append(ctl.step(_inp(demand=demand, engine=0.0, side=0)))
        phases.append(ctl.phase)
        if ctl.phase == Phase.CONTACT:
            break
    assert phases[:slow_cycles] == [Phase.SLOW_RAMP] * (slow_cycles - 1) + [Phase.FAST_RAMP]
    assert outs[:slow_cycles] == pytest.approx(
        [B.slow_start_nm + B.slow_rate_nm_per_s * dt * k for k in range(slow_cycles)]
    )
    fast = outs[slow_cycles:]
    assert fast[0] == pytest.approx(outs[slow_cycles - 1] + B.fast_rate_nm_per_s * dt)
    assert fast[-1] == MAX_NM and max(outs) == MAX_NM
    assert phases[-1] == Phase.CONTACT and ctl.side == -side
