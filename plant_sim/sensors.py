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
    """Noise and quantisation of the three speed sensors, from one seeded generator."""

    def __init__(self, params: SensorParams, seed: int) -> None:
        self.params = params
        self._rng = np.random.default_rng(seed)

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
