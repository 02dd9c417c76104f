"""The input monitor (ecu.signals.InputMonitor): hold time, staleness, ranges, optional signals."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from ecu.params import load_params
from ecu.signals import EcuInputs, Fault, InputMonitor

SUP = load_params().supervisor
HOLD = SUP.hold_cycles
GEARS = 14
GOOD = EcuInputs(
    engine_speed_rad_s=100.0,
    output_shaft_speed_rad_s=30.0,
    wheel_speed_left_rad_s=7.0,
    wheel_speed_right_rad_s=7.0,
    engine_torque_nm=500.0,
    demand_torque_nm=600.0,
    gear=6.0,
)
SPEEDS_AND_TORQUES = ("engine_speed_rad_s", "engine_torque_nm")


def _monitor() -> InputMonitor:
    m = InputMonitor(SUP, GEARS)
    assert m.update(GOOD, 1) == Fault.NONE
    return m


def test_a_signal_is_held_for_exactly_the_hold_time_then_stale() -> None:
    """Missing for ``hold_cycles`` cycles: still usable (the last value held), flagged
    missing only; one cycle more: unusable and stale."""
    assert HOLD >= 1
    m = _monitor()
    lost = replace(GOOD, engine_speed_rad_s=None)
    for _ in range(HOLD):
        assert m.update(lost, 1) == Fault.MISSING_INPUT
        assert m.valid("engine_speed_rad_s")
        assert m.all_valid(SPEEDS_AND_TORQUES)
        assert m.values["engine_speed_rad_s"] == 100.0
    faults = m.update(lost, 1)
    assert Fault.STALE_INPUT in faults and Fault.MISSING_INPUT in faults
    assert not m.valid("engine_speed_rad_s")
    assert not m.all_valid(SPEEDS_AND_TORQUES)
    assert m.all_valid(("engine_torque_nm", "gear"))  # the others are still fresh
    m.update(GOOD, 1)
    assert m.valid("engine_speed_rad_s") and m.all_valid(SPEEDS_AND_TORQUES)


def test_skipped_cycles_count_towards_the_hold_time() -> None:
    """An update ``hold_cycles + 1`` cycles after the last one with the signal missing: it
    has been gone longer than the hold time, stale at once."""
    m = _monitor()
    faults = m.update(replace(GOOD, engine_speed_rad_s=None), HOLD + 1)
    assert Fault.STALE_INPUT in faults
    assert not m.valid("engine_speed_rad_s")


def test_optional_signals_missing_are_no_fault() -> None:
    """The mass estimate and the input-shaft speed may be absent for good (GOOD has
    neither): no missing or stale flag, however long."""
    m = _monitor()
    for _ in range(3 * HOLD + 3):
        assert m.update(GOOD, 1) == Fault.NONE
    assert not m.valid("vehicle_mass_kg")


@pytest.mark.parametrize(
    ("field", "value", "flag"),
    [
        ("engine_torque_nm", 1.01 * SUP.max_torque_nm, Fault.RANGE_INPUT),
        ("engine_torque_nm", -1.01 * SUP.max_torque_nm, Fault.RANGE_INPUT),
        ("demand_torque_nm", 1.01 * SUP.max_torque_nm, Fault.RANGE_INPUT),
        ("engine_speed_rad_s", 1.01 * SUP.max_speed_rad_s, Fault.RANGE_INPUT),
        ("wheel_speed_left_rad_s", -1.01 * SUP.max_speed_rad_s, Fault.RANGE_INPUT),
        ("vehicle_mass_kg", 500.0, Fault.RANGE_INPUT),
        ("vehicle_mass_kg", 200000.0, Fault.RANGE_INPUT),
        ("gear", GEARS + 1.0, Fault.RANGE_INPUT),
        ("gear", float("nan"), Fault.NAN_INPUT),
    ],
)
def test_a_value_out_of_its_plausible_range_is_flagged_and_not_taken(
    field: str, value: float, flag: Fault
) -> None:
    m = _monitor()
    before = m.values[field]
    assert m.update(replace(GOOD, **{field: value}), 1) == flag
    held = m.values[field]
    assert held == before if not math.isnan(before) else math.isnan(held)  # not taken


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("engine_torque_nm", SUP.max_torque_nm),
        ("engine_torque_nm", -SUP.max_torque_nm),
        ("engine_speed_rad_s", -SUP.max_speed_rad_s),
        ("vehicle_mass_kg", 1000.0),
        ("vehicle_mass_kg", 100000.0),
        ("gear", float(GEARS)),
        ("gear", -1.0),  # reverse and neutral are driving states
        ("gear", 0.0),
    ],
)
def test_values_at_the_range_ends_are_taken(field: str, value: float) -> None:
    m = _monitor()
    assert m.update(replace(GOOD, **{field: value}), 1) == Fault.NONE
    assert m.values[field] == value and m.valid(field)
