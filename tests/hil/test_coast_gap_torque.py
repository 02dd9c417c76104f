"""bench/coast_gap_torque.py: the sweep docs/ecu.md ("Coast gap torque") quotes."""

from __future__ import annotations

from collections.abc import Callable
from types import ModuleType

import pytest


def test_the_sweep_shows_the_gap_torque_against_the_law_in_a_gear_13_tip_out(
    bench_script: Callable[[str], ModuleType],
) -> None:
    """10 Nm (the calibration) against 150 Nm (the law's cap: the request without the gap
    cap): measured 57 % against 51 % at t90 1.07x against 1.00x."""
    rows = bench_script("coast_gap_torque").sweep((10.0, 150.0), ("tip_out g13 40t",))
    assert [r["coast_gap_torque_nm"] for r in rows] == [10.0, 150.0]
    capped, law = (r["cases"]["tip_out g13 40t"] for r in rows)
    assert capped["cut"] >= law["cut"] + 0.04
    assert capped["t90_ratio"] <= 1.10
    assert law["t90_ratio"] <= capped["t90_ratio"]


def test_an_unknown_case_or_a_value_out_of_range_is_a_one_line_error(
    bench_script: Callable[[str], ModuleType],
) -> None:
    mod = bench_script("coast_gap_torque")
    with pytest.raises(ValueError, match=r"unknown acceptance case 'tip_out g99 40t' \(known: "):
        mod.sweep((10.0,), ("tip_out g99 40t",))
    with pytest.raises(ValueError, match=r"coast gap torques must be within \(0, 150\] Nm"):
        mod.sweep((0.0,))
