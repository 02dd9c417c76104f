"""The physical lower bound on final-drive crossing time for a given impact speed.

Two-inertia model of a crossing (derived in docs/results.md): J1 is everything
upstream of the final-drive gap with the clutch slipping (gearbox input side,
output side, pinion), J2 the wheels and vehicle. In the gap the shaft carries
no torque, so with the clutch torque C >= 0 pushing in the crossing direction
the relative acceleration of the two sides (crossing direction positive) is

    a(t) = a0 + n_gb n_fd C(t) / J1,   0 <= C(t) <= C_max,

where a0 is the drift the road load gives the vehicle side (the vehicle
decelerates, which helps a tip-in close the gap and hinders a tip-out). The
clutch can push but not brake, so a(t) lies in [a0, a1], a1 = a0 + n C_max/J1.
Crossing the full gap D = 2α from entry speed v0 and arriving at impact speed
v is fastest with the pointwise-highest speed profile in the (position, speed)
plane: push at a1 up to a switching speed u, then coast at a0 down (or up) to
v. Constant-acceleration kinematics (v² = v0² + 2 a s) give

    u² = (a1 v² - a0 v0² - 2 a0 a1 D) / (a1 - a0),
    T(v) = (u - v0)/a1 + (v - u)/a0,                       a0 != 0
    T(v) = (v - v0)/a1 + (D - (v² - v0²)/(2 a1)) / v,       a0 == 0 (= D/v + v/(2a) at v0 = 0)

for impact speeds in [sqrt(max(0, v0² + 2 a0 D)), sqrt(v0² + 2 a1 D)]; outside
that range the impact speed cannot be reached at all (NaN).

Frames: the bound is invariant to the frame for time; this module works in
whatever frame D, v and a are given in. :func:`two_inertia_bound` builds it
from a plant truck at the pinion (the plant's truth convention: half-gap and
gap position at the pinion, impact speeds in rad/s at the pinion).

Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from plant_sim.params import TruckParams

if TYPE_CHECKING:
    from ecu.params import ObserverControllerParams

FloatArray = npt.NDArray[np.float64]

_A0_ZERO = 1e-9  # |a0| below this (rad/s² in the bound's frame) is treated as exactly zero


@dataclass(frozen=True)
class CrossingBound:
    """Push-then-coast bound for one crossing situation.

    ``gap_rad``: full gap D (= 2 x half-gap), > 0. ``push_accel_rad_s2``: a1,
    the relative acceleration at the allowed clutch torque (crossing direction
    positive), > ``drift_accel_rad_s2``: a0, the relative acceleration with the
    clutch open (road load on the vehicle side; may be negative).
    """

    gap_rad: float
    push_accel_rad_s2: float
    drift_accel_rad_s2: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.gap_rad) and self.gap_rad > 0.0):
            raise ValueError(f"gap_rad must be > 0, got {self.gap_rad!r}")
        if not (
            math.isfinite(self.push_accel_rad_s2)
            and math.isfinite(self.drift_accel_rad_s2)
            and self.push_accel_rad_s2 > self.drift_accel_rad_s2
            and self.push_accel_rad_s2 > 0.0
        ):
            raise ValueError(
                "need push_accel_rad_s2 > max(0, drift_accel_rad_s2), got "
                f"{self.push_accel_rad_s2!r} and {self.drift_accel_rad_s2!r}"
            )

    def impact_speed_range(self, entry_speed: float = 0.0) -> tuple[float, float]:
        """(least, greatest) reachable impact speed from ``entry_speed`` (>= 0)."""
        v0 = max(0.0, entry_speed)
        d, a0, a1 = self.gap_rad, self.drift_accel_rad_s2, self.push_accel_rad_s2
        return math.sqrt(max(0.0, v0 * v0 + 2.0 * a0 * d)), math.sqrt(v0 * v0 + 2.0 * a1 * d)

    def switch_speed(self, impact_speed: float, entry_speed: float = 0.0) -> float:
        """Speed u at which the optimal profile stops pushing (NaN if unreachable)."""
        v, v0 = impact_speed, max(0.0, entry_speed)
        lo, hi = self.impact_speed_range(v0)
        if not (v > 0.0 and lo * (1.0 - 1e-12) <= v <= hi * (1.0 + 1e-12)):
            return math.nan
        a0, a1, d = self.drift_accel_rad_s2, self.push_accel_rad_s2, self.gap_rad
        if abs(a0) < _A0_ZERO:
            return v
        u2 = (a1 * v * v - a0 * v0 * v0 - 2.0 * a0 * a1 * d) / (a1 - a0)
        return math.sqrt(max(u2, v0 * v0))

    def min_time_s(self, impact_speed: float, entry_speed: float = 0.0) -> float:
        """Least time to cross the full gap arriving at ``impact_speed`` (NaN if unreachable)."""
        v, v0 = impact_speed, max(0.0, entry_speed)
        u = self.switch_speed(v, v0)
        if math.isnan(u):
            return math.nan
        a0, a1, d = self.drift_accel_rad_s2, self.push_accel_rad_s2, self.gap_rad
        if abs(a0) < _A0_ZERO:
            push_dist = (v * v - v0 * v0) / (2.0 * a1)
            return (v - v0) / a1 + max(0.0, d - push_dist) / v
        return (u - v0) / a1 + (v - u) / a0

    def curve(self, n: int = 200, entry_speed: float = 0.0) -> tuple[FloatArray, FloatArray]:
        """(impact speeds, least times) over the reachable range, for plotting."""
        lo, hi = self.impact_speed_range(entry_speed)
        lo = max(lo, hi * 1e-3)
        v = np.linspace(lo, hi, n)
        t = np.array([self.min_time_s(float(x), entry_speed) for x in v])
        return v, t


@dataclass(frozen=True)
class TwoInertia:
    """The two-inertia view of a truck in one gear, at the wheel.

    ``upstream_inertia_kgm2``: J1 = (J_in n_gb² + J_os + J_p) n_fd² (clutch
    slipping, engine decoupled). ``vehicle_inertia_kgm2``: J2 = J_w + m r².
    ``total_ratio``: n_gb n_fd. ``half_gap_pinion_rad``: α_fd at the pinion.
    """

    upstream_inertia_kgm2: float
    vehicle_inertia_kgm2: float
    total_ratio: float
    final_drive_ratio: float
    half_gap_pinion_rad: float

    @classmethod
    def from_truck(
        cls, truck: TruckParams, gear: int, half_gap_pinion_rad: float | None = None
    ) -> TwoInertia:
        gb, fd = truck.gearbox, truck.final_drive
        n_gb, n_fd = gb.ratio(gear), fd.ratio
        j1 = (gb.input_inertia_kgm2 * n_gb**2 + gb.output_inertia_kgm2 + fd.pinion_inertia_kgm2) * (
            n_fd**2
        )
        alpha = fd.backlash_half_gap_rad if half_gap_pinion_rad is None else half_gap_pinion_rad
        return cls(j1, truck.vehicle.equivalent_inertia_kgm2, n_gb * n_fd, n_fd, alpha)


def road_load_torque_nm(truck: TruckParams, speed_m_s: float, grade_percent: float) -> float:
    """Resisting torque at the wheels (Nm, positive opposes forward motion).

    The plant's road-load law (docs/plant.md) without its low-speed fade:
    rolling resistance, grade and air drag, at a forward speed.
    """
    veh = truck.vehicle
    phi = math.atan(grade_percent / 100.0)
    sgn = 1.0 if speed_m_s >= 0.0 else -1.0
    force = veh.mass_kg * veh.gravity_m_per_s2 * (
        veh.rolling_resistance_coeff * math.cos(phi) * sgn + math.sin(phi)
    ) + 0.5 * veh.air_density_kg_per_m3 * veh.drag_area_m2 * speed_m_s * abs(speed_m_s)
    return force * veh.wheel_radius_m


def two_inertia_bound(
    truck: TruckParams,
    gear: int,
    *,
    direction: int,
    clutch_torque_nm: float | None = None,
    speed_m_s: float = 0.0,
    grade_percent: float = 0.0,
    half_gap_pinion_rad: float | None = None,
) -> CrossingBound:
    """The crossing bound at the pinion for a truck in ``gear``.

    ``direction`` +1 crosses towards drive contact (tip-in), -1 towards coast
    contact (tip-out). ``clutch_torque_nm`` is the allowed push (default: the
    clutch's full capacity, the physical limit). The drift uses the road load
    at ``speed_m_s`` and ``grade_percent``. Returned in the pinion frame:
    D = 2 α_fd, accelerations x n_fd, so impact speeds compare directly with
    the plant's truth (rad/s at the pinion).
    """
    if direction not in (1, -1):
        raise ValueError(f"direction must be +1 or -1, got {direction!r}")
    ti = TwoInertia.from_truck(truck, gear, half_gap_pinion_rad)
    c = truck.clutch.max_torque_nm if clutch_torque_nm is None else clutch_torque_nm
    push_wheel = ti.total_ratio * c / ti.upstream_inertia_kgm2
    drift_wheel = road_load_torque_nm(truck, speed_m_s, grade_percent) / ti.vehicle_inertia_kgm2
    a0 = direction * drift_wheel * ti.final_drive_ratio
    a1 = a0 + push_wheel * ti.final_drive_ratio
    return CrossingBound(2.0 * ti.half_gap_pinion_rad, a1, a0)


def crossing_law() -> ObserverControllerParams:
    """The ECU's crossing law as its calibration file sets it.

    Falls back to the code defaults of ``ecu.params`` when the calibration cannot be
    loaded (the bound itself never depends on it; only the torques drawn and quoted do).
    """
    from ecu.params import EcuParams, load_params

    try:
        return load_params().observer_controller
    except Exception:
        return EcuParams().observer_controller


def crossing_law_torques() -> tuple[float, float]:
    """(minimum, cap) clutch torque of the ECU's crossing law (:func:`crossing_law`)."""
    law = crossing_law()
    return law.min_torque_nm, law.max_crossing_torque_nm


def simulate_profile(
    gap_rad: float, accel: FloatArray, dt_s: float, entry_speed: float = 0.0
) -> tuple[float, float]:
    """(crossing time, impact speed) of a piecewise-constant acceleration profile.

    Exact per interval (constant acceleration); NaN, NaN if the profile does
    not cross the gap (ends or stops first). Used by the tests as a brute-force
    check of :class:`CrossingBound`.
    """
    x, v, t = 0.0, max(0.0, entry_speed), 0.0
    for a in accel:
        a = float(a)
        x_end = x + v * dt_s + 0.5 * a * dt_s * dt_s
        v_end = v + a * dt_s
        if v_end < 0.0 and a < 0.0:  # stops inside the interval: would need to go back
            t_stop = -v / a
            if x + v * t_stop + 0.5 * a * t_stop * t_stop < gap_rad:
                return math.nan, math.nan
        if x_end >= gap_rad:
            rem = gap_rad - x
            if abs(a) < 1e-15:
                tau = rem / v
            else:
                disc = v * v + 2.0 * a * rem
                tau = (-v + math.sqrt(max(0.0, disc))) / a
            return t + tau, v + a * tau
        x, v, t = x_end, v_end, t + dt_s
    return math.nan, math.nan
