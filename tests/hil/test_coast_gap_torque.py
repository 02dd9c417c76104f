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


def test_the_trace_prints_one_line_every_5_ms_with_the_clutch_and_the_request(
    bench_script: Callable[[str], ModuleType],
) -> None:
    """The columns docs/ecu.md reads its gear 13 figures from (capacity and request at the
    gearbox mesh's coast impact, 1.17 s, with the law's torque)."""
    lines = bench_script("coast_gap_torque").trace_lines("tip_out g13 40t", 150.0, 1.16, 1.18)
    assert [ln.split(" s ")[0] for ln in lines] == ["1.160", "1.165", "1.170", "1.175", "1.180"]
    for name in ("capacity", "T_c", "modes", "fd", "gb", "phase", "request", "w_e", "w_in"):
        assert all(f" {name} " in ln for ln in lines), name
