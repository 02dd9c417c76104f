"""bench/handback_clutch_rate.py: the figures docs/ecu.md ("Hand-back rate at the clutch")
reads, and its one-line errors."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from types import ModuleType

import pytest


def test_the_baseline_rings_less_at_2000_nm_and_the_cap_cuts_more_there(
    bench_script: Callable[[str], ModuleType],
) -> None:
    """Gear 13 tip-in at 40 t: the baseline's p-p at 2000 Nm is under half its 1500 Nm one
    (its fast ramp spans two mode periods there; measured 2.4 against 5.9 kN·m), and the
    capped hand-back cuts more than the wheel rate alone at 2000 Nm (18 % against 4 %)."""
    mod = bench_script("handback_clutch_rate")
    rows = mod.sweep([mod.OFF, 10000.0], [1500.0, 2000.0], ("tip_in g13 40t",))
    by = {(r["clutch_rate_nm_per_s"], r["level_nm"]): r["cases"]["tip_in g13 40t"] for r in rows}
    assert by[(None, 2000.0)]["baseline_pp_nm"] < 0.5 * by[(None, 1500.0)]["baseline_pp_nm"]
    assert by[(10000.0, 2000.0)]["cut"] >= by[(None, 2000.0)]["cut"] + 0.10
    assert by[(10000.0, 2000.0)]["t90_ratio"] <= 1.0
    assert by[(10000.0, 1500.0)]["cut"] >= 0.60


def test_bad_arguments_are_one_line_errors(bench_script: Callable[[str], ModuleType]) -> None:
    mod = bench_script("handback_clutch_rate")
    with pytest.raises(ValueError, match=r"unknown acceptance case 'tip_in g99 40t' \(known: "):
        mod.sweep([10000.0], [None], ("tip_in g99 40t",))
    with pytest.raises(ValueError, match=r"levels must be within \(0, 3000\] Nm"):
        mod.sweep([10000.0], [0.0])
    with pytest.raises(ValueError, match=r"clutch rates must be > 0 Nm/s"):
        mod.sweep([-1.0], [None])
    with pytest.raises(argparse.ArgumentTypeError, match="a clutch rate must be > 0 Nm/s or 'off'"):
        mod._rate("-5")
    assert mod._rate("off") == mod.OFF
