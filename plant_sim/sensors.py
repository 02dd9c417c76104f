"""Speed sensors: seeded Gaussian noise, then quantisation (what the ECU gets on CAN)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from plant_sim.params import SensorParams, SpeedSensorParams


@dataclass(frozen=True)
class Measurement:
    """One sample of everything the ECU may know about the plant.

    Speeds in rad/s (positive = forward), torques in Nm at the engine
    (positive = driving). Wheel speeds are the two driven wheels; in straight
    driving both see the same true speed with independent noise.
    """

    t_s: float
    engine_speed_rad_s: float
    output_shaft_speed_rad_s: float
    wheel_speed_left_rad_s: float
    wheel_speed_right_rad_s: float
    engine_torque_nm: float
    demand_nm: float
    gear: int
    gear_ratio: float


def _sense(true_value: float, params: SpeedSensorParams, noise: float) -> float:
    v = true_value + params.noise_std_rad_s * noise
    q = params.quantum_rad_s
    return round(v / q) * q if q > 0.0 else v


class SensorModel:
    """Noise and quantisation of the three speed sensors, from one seeded generator.

    With ``params.pulse_timing`` the output-shaft and wheel sensors are
    pulse-timing sensors: the plant passes the mean speed over the window, and
    the noise is an angle error at each window edge (independent per edge, std
    ``noise_std · window / √2``, so the speed noise std is still ``noise_std``).
    Consecutive samples share an edge, so the sum of speed x window over many
    samples is the true angle travelled plus two edge errors: the noise does
    not accumulate in an odometry built from these speeds (quantisation still
    does, by at most ~quantum/√12 per sample).
    """

    def __init__(self, params: SensorParams, seed: int) -> None:
        self.params = params
        self._rng = np.random.default_rng(seed)
        self._edges = np.zeros(3)  # last edge's angle error (standard units): os, wheel l/r
        self._edges_started = False

    def sample(
        self,
        *,
        t_s: float,
        engine_speed_rad_s: float,
        output_shaft_speed_rad_s: float,
        wheel_speed_rad_s: float,
        engine_torque_nm: float,
        demand_nm: float,
        gear: int,
        gear_ratio: float,
    ) -> Measurement:
        n = self._rng.standard_normal(4)
        p = self.params
        if p.pulse_timing:
            if not self._edges_started:
                # the first window's opening edge (one extra draw, from the same generator)
                self._edges[:] = self._rng.standard_normal(3)
                self._edges_started = True
            new = n[1:].copy()
            n[1:] = (new - self._edges) / np.sqrt(2.0)
            self._edges[:] = new
        return Measurement(
            t_s=t_s,
            engine_speed_rad_s=_sense(engine_speed_rad_s, p.engine, float(n[0])),
            output_shaft_speed_rad_s=_sense(output_shaft_speed_rad_s, p.output_shaft, float(n[1])),
            wheel_speed_left_rad_s=_sense(wheel_speed_rad_s, p.wheel, float(n[2])),
            wheel_speed_right_rad_s=_sense(wheel_speed_rad_s, p.wheel, float(n[3])),
            engine_torque_nm=engine_torque_nm,
            demand_nm=demand_nm,
            gear=gear,
            gear_ratio=gear_ratio,
        )
