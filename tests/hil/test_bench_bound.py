"""The crossing bound against closed forms and brute force (hil/bench/bound.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.bench.bound import (
    CrossingBound,
    TwoInertia,
    road_load_torque_nm,
    simulate_profile,
    two_inertia_bound,
)
from plant_sim.params import TruckParams, load_truck

BOUNDS = [
    CrossingBound(0.04, 300.0, 0.0),
    CrossingBound(0.04, 300.0, 0.4),
    CrossingBound(0.04, 300.0, -0.4),
    CrossingBound(0.013, 50.0, 2.0),
]


def _push_then_coast(b: CrossingBound, t_sw: float, v0: float) -> tuple[float, float]:
    """Exact kinematics: push at a1 for t_sw, then coast at a0 until the gap is crossed."""
    d, a0, a1 = b.gap_rad, b.drift_accel_rad_s2, b.push_accel_rad_s2
    x1 = v0 * t_sw + 0.5 * a1 * t_sw**2
    if x1 >= d:
        tau = (-v0 + math.sqrt(v0**2 + 2 * a1 * d)) / a1
        return tau, v0 + a1 * tau
    v1 = v0 + a1 * t_sw
    rem = d - x1
    if abs(a0) < 1e-15:
        return t_sw + rem / v1, v1
    disc = v1**2 + 2 * a0 * rem
    if disc < 0:
        return math.nan, math.nan
    tau = (-v1 + math.sqrt(disc)) / a0
    return t_sw + tau, v1 + a0 * tau


@pytest.mark.parametrize("v", [0.2, 0.5, 1.0, 2.0, 4.0])
def test_zero_drift_is_the_textbook_formula(v: float) -> None:
    b = CrossingBound(0.04, 300.0, 0.0)
    assert b.min_time_s(v) == pytest.approx(0.04 / v + v / (2 * 300.0), rel=1e-12)


def test_unreachable_impact_speeds_are_nan() -> None:
    b = CrossingBound(0.04, 300.0, 0.4)
    lo, hi = b.impact_speed_range()
    assert lo == pytest.approx(math.sqrt(2 * 0.4 * 0.04))
    assert hi == pytest.approx(math.sqrt(2 * 300.0 * 0.04))
    assert math.isnan(b.min_time_s(0.5 * lo))
    assert math.isnan(b.min_time_s(1.01 * hi))
    # at the ends: pure coast and pure push
    assert b.min_time_s(lo) == pytest.approx(lo / 0.4, rel=1e-6)
    assert b.min_time_s(hi) == pytest.approx(hi / 300.0, rel=1e-6)


@pytest.mark.parametrize("b", BOUNDS)
@pytest.mark.parametrize("frac", [0.15, 0.4, 0.7, 0.95])
@pytest.mark.parametrize("v0", [0.0, 0.3])
def test_closed_form_matches_push_then_coast_search(
    b: CrossingBound, frac: float, v0: float
) -> None:
    """Brute force over the switching time of push-then-coast profiles."""
    lo, hi = b.impact_speed_range(v0)
    v_target = lo + frac * (hi - lo)
    expected = b.min_time_s(v_target, v0)
    # bisection on the switching time: later switch -> higher impact speed
    t_lo, t_hi = 0.0, math.sqrt(2 * b.gap_rad / b.push_accel_rad_s2) * 1.5
    for _ in range(80):
        t_sw = 0.5 * (t_lo + t_hi)
        t, v = _push_then_coast(b, t_sw, v0)
        if math.isnan(v) or v < v_target:
            t_lo = t_sw
        else:
            t_hi = t_sw
    assert v == pytest.approx(v_target, rel=1e-9)
    assert t == pytest.approx(expected, rel=1e-9)


@pytest.mark.parametrize("b", BOUNDS)
def test_no_admissible_profile_beats_the_bound(b: CrossingBound) -> None:
    """Random piecewise-constant accelerations in [a0, a1] never cross faster."""
    rng = np.random.default_rng(7)
    dt = 2e-4
    n = 20000
    checked = 0
    for _ in range(300):
        levels = rng.uniform(b.drift_accel_rad_s2, b.push_accel_rad_s2, size=rng.integers(1, 12))
        pieces = np.repeat(levels, n // len(levels) + 1)[:n]
        if rng.random() < 0.5:
            pieces = np.where(rng.random(n) < 0.5, b.drift_accel_rad_s2, pieces)
        t, v = simulate_profile(b.gap_rad, pieces, dt)
        if math.isnan(t):
            continue
        bound = b.min_time_s(v)
        assert not math.isnan(bound)
        assert t >= bound * (1 - 1e-9)
        checked += 1
    assert checked > 100


def test_numeric_phase_plane_integral_equals_closed_form() -> None:
    """T = ∫ ds / v(s) over the upper envelope of push and coast curves."""
    b = CrossingBound(0.04, 250.0, -0.8)
    v_imp = 2.0
    s = np.linspace(0.0, b.gap_rad, 200001)
    push = np.sqrt(2 * b.push_accel_rad_s2 * s)
    coast = np.sqrt(np.maximum(0.0, v_imp**2 - 2 * b.drift_accel_rad_s2 * (b.gap_rad - s)))
    speed = np.minimum(push, coast)
    inv = 1.0 / np.maximum(speed, 1e-300)
    # the 1/sqrt(s) singularity at s = 0 integrates to 2 sqrt(s1 / (2 a1)) on [0, s1]
    s1 = s[1]
    numeric = 2 * math.sqrt(s1 / (2 * b.push_accel_rad_s2)) + np.trapezoid(inv[1:], s[1:])
    assert numeric == pytest.approx(b.min_time_s(v_imp), rel=1e-4)


def test_two_inertia_numbers_come_from_the_truck_file() -> None:
    truck = load_truck("default_40t")
    ti = TwoInertia.from_truck(truck, 10)
    n_gb, n_fd = 2.01, 3.08
    j1 = (0.35 * n_gb**2 + 0.6 + 0.25) * n_fd**2
    assert ti.upstream_inertia_kgm2 == pytest.approx(j1)
    assert ti.vehicle_inertia_kgm2 == pytest.approx(120.0 + 40000.0 * 0.49**2)
    b = two_inertia_bound(truck, 10, direction=1, clutch_torque_nm=400.0)
    assert b.gap_rad == pytest.approx(0.04)
    drift = road_load_torque_nm(truck, 0.0, 0.0) / ti.vehicle_inertia_kgm2 * n_fd
    assert b.drift_accel_rad_s2 == pytest.approx(drift)
    assert b.push_accel_rad_s2 - drift == pytest.approx(n_gb * n_fd * 400.0 / j1 * n_fd)
    tip_out = two_inertia_bound(truck, 10, direction=-1, clutch_torque_nm=400.0)
    assert tip_out.drift_accel_rad_s2 == pytest.approx(-drift)


def test_uphill_helps_tip_in_and_hinders_tip_out() -> None:
    truck = TruckParams()
    flat = two_inertia_bound(truck, 10, direction=1, speed_m_s=8.0)
    up = two_inertia_bound(truck, 10, direction=1, speed_m_s=8.0, grade_percent=3.0)
    assert up.drift_accel_rad_s2 > flat.drift_accel_rad_s2 > 0.0
    out_up = two_inertia_bound(truck, 10, direction=-1, speed_m_s=8.0, grade_percent=3.0)
    assert out_up.drift_accel_rad_s2 < 0.0


def test_invalid_bounds_are_rejected() -> None:
    with pytest.raises(ValueError):
        CrossingBound(0.0, 10.0)
    with pytest.raises(ValueError):
        CrossingBound(0.04, 1.0, 2.0)
    with pytest.raises(ValueError):
        two_inertia_bound(TruckParams(), 10, direction=0)
