"""bench/gear_scan.py: the scan docs/ecu.md ("Both targets over every gear") reads, its
--set, and its one-line errors."""

from __future__ import annotations

from collections.abc import Callable
from types import ModuleType

import pytest

from ecu.params import load_params
from hil.bench.suite import apply_ecu_sets

CAP_RATIO = "observer_controller.handback_rate_clutch_max_total_ratio"


def test_the_clutch_cap_reaches_down_to_gear_9_and_not_to_gear_8(
    bench_script: Callable[[str], ModuleType],
) -> None:
    """Gear 9 (7.64), 40 t, 1000 Nm: the drive hand-back at the clutch rate cuts more than
    at the wheel rate (the cap stopped at gear 10 until the ramp started from the clutch's
    capacity: 68 -> 71 %) and stays inside t90 1.10x (1.07x). Gear 8 (11.4), 15 t, 1000
    Nm: the cap would take it over 1.10x (1.09 -> 1.105x) for under a point of cut."""
    mod = bench_script("gear_scan")
    args9 = ([9], ["default_40t"], [1000.0], ["tip_in"])
    (cal9,) = mod.scan(*args9)
    (wheel9,) = mod.scan(*args9, sets=((CAP_RATIO, 7.0),))
    assert (cal9["gear"], cal9["kind"], cal9["level_nm"]) == (9, "tip_in", 1000.0)
    assert cal9["cut"] > wheel9["cut"] + 0.02
    assert wheel9["t90_ratio"] < cal9["t90_ratio"] <= 1.10
    args8 = ([8], ["light_15t"], [1000.0], ["tip_in"])
    (cal8,) = mod.scan(*args8)
    (capped8,) = mod.scan(*args8, sets=((CAP_RATIO, 12.0),))
    assert cal8["t90_ratio"] <= 1.10 < capped8["t90_ratio"]
    assert capped8["cut"] < cal8["cut"] + 0.01


def test_the_scan_flags_a_size_observer_that_went_invalid(
    bench_script: Callable[[str], ModuleType],
) -> None:
    """Gear 2 tip-in to 2000 Nm at 40 t: the size observer keeps the shaped hand-back as
    calibrated, and diverges in it without the slipping clutch's torque error."""
    mod = bench_script("gear_scan")
    args = ([2], ["default_40t"], [2000.0], ["tip_in"])
    (cal,) = mod.scan(*args)
    off = tuple((f"size_observer.slip_torque_error_{k}", 0.0) for k in ("fraction", "nm"))
    (before,) = mod.scan(*args, sets=off)
    assert not cal["size_observer_invalid"] and before["size_observer_invalid"]


def test_the_scan_says_how_many_cycles_a_position_rms_is_taken_over(
    bench_script: Callable[[str], ModuleType],
) -> None:
    """The gear 6 tip-out at 60 t from 1500 Nm is one ECU sample of a 13 ms crossing
    (31.5 % of the gap while the model clutch locked against the speeds' slip, 1.5 % now);
    the gear 2 tip-out at 40 t from 1500 Nm is a crossing and two rebounds that reopened
    the gap in coast, 52 cycles (23 % of the gap before the double impact inside one cycle
    was followed in order, 2.5 % now), and the gear 1 tip-out at 40 t from 1000 Nm a
    crossing and one rebound, 40 cycles, that still carries the twist error of the contact
    before it (docs/ecu.md, "Both targets over every gear")."""
    mod = bench_script("gear_scan")
    (short,) = mod.scan([6], ["heavy_60t"], [1500.0], ["tip_out"])
    (rebounds,) = mod.scan([2], ["default_40t"], [1500.0], ["tip_out"])
    (floats,) = mod.scan([1], ["default_40t"], [1000.0], ["tip_out"])
    assert (short["gap_cycles"], short["gaps"]) == (1, 1)
    assert short["position_rms_fraction"] < 0.05
    assert (rebounds["gap_cycles"], rebounds["gaps"]) == (52, 3)
    assert rebounds["position_rms_fraction"] < 0.05
    assert (floats["gap_cycles"], floats["gaps"]) == (40, 2)
    assert floats["position_rms_fraction"] > 0.10


def test_sets_change_the_observer_calibration_and_bad_ones_are_one_line_errors(
    bench_script: Callable[[str], ModuleType],
) -> None:
    mod = bench_script("gear_scan")
    sets = (
        mod.parse_set("observer_controller.handback_shape_levels=1.53,0.35,1.67,0.78"),
        mod.parse_set("observer_controller.kp_nm_per_rad=5000"),
    )
    assert sets[1] == ("observer_controller.kp_nm_per_rad", 5000.0)
    p = apply_ecu_sets(load_params(), sets)
    assert p.observer_controller.handback_shape_levels == (1.53, 0.35, 1.67, 0.78)
    assert p.observer_controller.kp_nm_per_rad == 5000.0
    with pytest.raises(ValueError, match=r"--set wants SECTION.FIELD=VALUE\[,VALUE...\], got 'x'"):
        mod.parse_set("x")
    with pytest.raises(ValueError, match=r"the ECU calibration has no 'foo\.bar'"):
        apply_ecu_sets(load_params(), (("foo.bar", 1.0),))
    with pytest.raises(ValueError, match=r"kp_nm_per_rad takes one number, got \(1\.0, 2\.0\)"):
        apply_ecu_sets(load_params(), (("observer_controller.kp_nm_per_rad", (1.0, 2.0)),))
    with pytest.raises(ValueError, match="handback_shape_levels takes a list of numbers"):
        apply_ecu_sets(load_params(), (("observer_controller.handback_shape_levels", 1.5),))
    with pytest.raises(ValueError, match="gears must be within 1-14"):
        mod.scan([15], ["default_40t"], [1000.0], ["tip_in"])
    with pytest.raises(ValueError, match="kinds must be tip_in or tip_out"):
        mod.scan([4], ["default_40t"], [1000.0], ["launch"])
