"""Open-loop scenario runs: drive the plant through a scenario and keep its trace."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from plant_sim.errors import OutputError
from plant_sim.model import GAP, FloatArray
from plant_sim.outputs import make_parent
from plant_sim.params import TruckParams
from plant_sim.plant import TRACE_CHANNELS
from plant_sim.scenario import Scenario

SENSOR_CHANNELS: tuple[str, ...] = (
    "meas_engine_speed_rad_s",
    "meas_output_shaft_speed_rad_s",
    "meas_wheel_speed_left_rad_s",
    "meas_wheel_speed_right_rad_s",
)
"""Sensor readings, sampled every ``sensors.sample_period_s`` and held between samples."""

TRACE_SUFFIXES = (".npz", ".csv")
"""The trace file formats, chosen by the file's suffix."""


@dataclass
class Trace:
    """A run's channels, one row per plant step (1 kHz by default)."""

    channels: tuple[str, ...]
    data: FloatArray
    scenario: str
    truck: str
    seed: int

    def __getitem__(self, name: str) -> FloatArray:
        return self.data[:, self.channels.index(name)]

    def save(self, path: Path) -> Path:
        """Write ``.npz`` (columns by name) or ``.csv`` (header row), by the suffix.

        Any other suffix is refused: numpy would add ``.npz`` behind it and the file
        would not be where the caller said. Errors are one OutputError line.
        """
        if path.suffix not in TRACE_SUFFIXES:
            raise OutputError(
                f"{path}: a trace file ends in .npz or .csv (the suffix is the format)"
            )
        make_parent(path)
        try:
            if path.suffix == ".csv":
                with path.open("w", newline="", encoding="utf-8") as fh:
                    w = csv.writer(fh)
                    w.writerow(self.channels)
                    for row in self.data:
                        w.writerow([repr(float(v)) for v in row])
            else:
                arrays: dict[str, Any] = {c: self.data[:, i] for i, c in enumerate(self.channels)}
                arrays["meta"] = np.array([self.scenario, self.truck, str(self.seed)])
                np.savez_compressed(path, **arrays)
        except OSError as err:
            raise OutputError(f"{path}: cannot write: {err.strerror or err}") from None
        return path


def run_open_loop(
    scenario: Scenario, truck: TruckParams | None = None, seed: int | None = None
) -> Trace:
    """Run ``scenario`` with the clutch closed (or its clutch profile) and record every step."""
    plant = scenario.build_plant(truck, seed)
    n = round(scenario.duration_s / plant.dt_s)
    channels = TRACE_CHANNELS + SENSOR_CHANNELS
    data = np.empty((n + 1, len(channels)))
    n_truth = len(TRACE_CHANNELS)
    sample_every = round(plant.truck.sensors.sample_period_s / plant.dt_s)
    closed = plant.truck.clutch.max_torque_nm
    meas = np.zeros(len(SENSOR_CHANNELS))  # the last sample, held (an array: copied per row)
    for k in range(n + 1):
        if k % sample_every == 0:
            m = plant.measure()
            meas[:] = (
                m.engine_speed_rad_s,
                m.output_shaft_speed_rad_s,
                m.wheel_speed_left_rad_s,
                m.wheel_speed_right_rad_s,
            )
        row = data[k]
        plant.fill_trace(row)
        row[n_truth:] = meas
        if k == n:
            break
        scenario.apply(plant)
        plant.step(scenario.clutch_request_at(k * plant.dt_s, closed))
    return Trace(channels, data, scenario.name, plant.truck.name, plant.sensors_seed)


@dataclass(frozen=True)
class Crossing:
    """One final-drive backlash crossing: gap entered, contact reached (times in s)."""

    start_s: float
    contact_s: float
    direction: int  # +1 towards drive contact, -1 towards coast contact
    impact_speed_rad_s: float  # gap closing speed at contact, rad/s at the pinion


def crossings(trace: Trace) -> list[Crossing]:
    """Final-drive crossings found in a trace's true mode channel."""
    mode = trace["fd_mode"]
    t = trace["t_s"]
    pos = trace["fd_gap_position_rad"]
    found: list[Crossing] = []
    start: float | None = None
    for k in range(1, len(mode)):
        if mode[k - 1] != GAP and mode[k] == GAP:
            start = float(t[k])
        elif mode[k - 1] == GAP and mode[k] != GAP and start is not None:
            dt = float(t[k] - t[k - 1])
            speed = float(pos[k - 1] - pos[k - 2]) / dt if k >= 2 else math.nan
            found.append(Crossing(start, float(t[k]), int(mode[k]), speed))
            start = None
    return found


def summary(trace: Trace) -> dict[str, float | int | str]:
    """Headline figures of an open-loop run (what `plant-sim run` prints)."""
    t = trace["t_s"]
    tds = trace["driveshaft_torque_nm"]
    cr = crossings(trace)
    out: dict[str, float | int | str] = {
        "scenario": trace.scenario,
        "truck": trace.truck,
        "duration_s": float(t[-1]),
        "crossings": len(cr),
        "peak_driveshaft_torque_nm": float(np.max(np.abs(tds))),
        "final_speed_kmh": float(trace["vehicle_speed_m_s"][-1] * 3.6),
    }
    if cr:
        last = cr[-1]
        after = (t >= last.contact_s) & (t <= last.contact_s + 1.5)
        out["first_contact_s"] = cr[0].contact_s
        out["first_crossing_duration_s"] = cr[0].contact_s - cr[0].start_s
        out["post_contact_pp_driveshaft_torque_nm"] = float(np.ptp(tds[after]))
        w = trace["wheel_speed_rad_s"][after]
        # oscillation around the trend: remove a straight line before taking peak-to-peak
        tt = t[after]
        if len(tt) > 2:
            coef = np.polyfit(tt - tt[0], w, 1)
            out["post_contact_pp_wheel_speed_rad_s"] = float(
                np.ptp(w - np.polyval(coef, tt - tt[0]))
            )
    return out
