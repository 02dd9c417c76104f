"""The metric definitions (hil.metrics, DESIGN.md section 7) on synthetic runs with known answers.

The other metric tests take a closed-loop run and check one corner; here every figure is
computed from a trace built by hand, so a metric that measures the wrong thing (the raw
torque instead of its oscillation, the wrong side's contact, a signed delay, the wrong
90 % point) reads a number other than the one the trace was built to have.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.closed_loop import ClosedLoopRun
from hil.metrics import (
    centred_moving_average,
    contacts,
    first_mode_period_s,
    manoeuvre_metrics,
    observer_errors,
    size_errors_after_reversals,
)
from plant_sim.params import TruckParams
from plant_sim.plant import TRACE_CHANNELS
from plant_sim.runner import Trace

DT = 0.001
ECU_DT = 0.01
T_END = 4.0
T_STEP = 1.0
GEAR = 4
HALF = 0.02  # half-gap at the pinion, rad
TRUCK = TruckParams()


def _trace(columns: dict[str, np.ndarray]) -> Trace:
    n = len(columns["t_s"])
    data = np.zeros((n, len(TRACE_CHANNELS)))
    for name, col in columns.items():
        data[:, TRACE_CHANNELS.index(name)] = col
    return Trace(TRACE_CHANNELS, data, "synthetic", "default_40t", 0)


def _base() -> dict[str, np.ndarray]:
    """A tip-in at 1.0 s: drive-side contact at 1.2 s after a 100 ms crossing; before it
    (1.05-1.08 s) a 30 ms bounce on the coast flank it left, 20 % of the gap deep."""
    t = np.round(np.arange(0.0, T_END, DT), 9)
    mode = np.full(len(t), -1.0)
    pos = np.full(len(t), -HALF)
    bounce = (t >= 1.05 - 1e-9) & (t < 1.08 - 1e-9)
    mode[bounce] = 0.0
    pos[bounce] = -HALF + 0.4 * HALF * np.sin(np.linspace(0.0, np.pi, int(bounce.sum())))
    gap = (t >= 1.1 - 1e-9) & (t < 1.2 - 1e-9)
    mode[gap] = 0.0
    pos[gap] = np.linspace(-HALF, HALF, int(gap.sum()), endpoint=False)  # 0.4 rad/s
    after = t >= 1.2 - 1e-9
    mode[after], pos[after] = 1.0, HALF
    return {
        "t_s": t,
        "demand_nm": np.where(t < T_STEP - 1e-9, -100.0, 1000.0),
        "engine_torque_nm": np.full(len(t), 800.0),
        "fd_mode": mode,
        "fd_gap_position_rad": pos,
        "fd_half_gap_rad": np.full(len(t), HALF),
        "gear": np.full(len(t), float(GEAR)),
        "wheel_speed_rad_s": 5.0 + 0.1 * t,
        "driveshaft_torque_nm": np.zeros(len(t)),
    }


def _ecu(trace: Trace, flag_drive_at_s: float = 1.18, drive_side: int = 1) -> dict:
    """ECU outputs every 10 ms: the bounce flagged exactly (1.05 open, 1.08 contact), the
    drive contact flagged at ``flag_drive_at_s`` on ``drive_side``; a position 10 % of the
    whole gap high in every gap sample, a size estimate 10 % low."""
    t_e = np.round(np.arange(0.0, T_END, ECU_DT), 9)
    k = np.searchsorted(trace["t_s"], t_e - 1e-9)
    side = np.full(len(t_e), -1.0)
    side[(t_e >= 1.05 - 1e-9) & (t_e < 1.08 - 1e-9)] = 0.0
    side[(t_e >= 1.1 - 1e-9)] = 0.0
    side[t_e >= flag_drive_at_s - 1e-9] = float(drive_side)
    true_pos = trace["fd_gap_position_rad"][k]
    return {
        "ecu_t_s": t_e,
        "ecu_contact_side": side,
        "true_fd_mode": trace["fd_mode"][k],
        "true_position_rad": true_pos,
        "ecu_position_rad": true_pos + 0.1 * 2.0 * HALF,
        "true_half_gap_rad": np.full(len(t_e), HALF),
        "ecu_half_gap_estimate_rad": np.full(len(t_e), 0.9 * HALF),
    }


def _run(columns: dict[str, np.ndarray], **ecu: float) -> ClosedLoopRun:
    trace = _trace(columns)
    return ClosedLoopRun("synthetic", "observer", trace, _ecu(trace, **ecu), ECU_DT, TRUCK)  # type: ignore[arg-type]


def test_the_centred_moving_average_is_centred_and_keeps_constants_and_ramps() -> None:
    ramp = np.arange(20.0)
    out = centred_moving_average(ramp, 5)
    assert np.array_equal(out[2:-2], ramp[2:-2])  # a ramp through a centred window: itself
    assert np.allclose(centred_moving_average(np.full(20, 3.0), 6), 3.0)  # edges too
    n = 50
    sine = np.sin(2.0 * np.pi * np.arange(400) / n)
    assert np.max(np.abs(centred_moving_average(sine, n)[n:-n])) < 1e-12  # one period: gone


def test_contacts_are_the_ends_of_gaps_with_their_side_and_closing_speed() -> None:
    run = _run(_base())
    found = contacts(run)
    assert [(round(tc, 6), side) for tc, side, _ in found] == [(1.08, -1), (1.2, 1)]
    assert found[1][2] == pytest.approx(2.0 * HALF / 0.1, rel=1e-6)  # the crossing's speed
    # only gaps of at least 50 ms: the bounce is left out
    assert [side for _, side, _ in contacts(run, min_gap_s=0.05)] == [1]


def test_time_to_contact_is_from_the_step_to_the_contact_on_the_new_demands_side() -> None:
    """The coast-side bounce at 1.08 s comes after the step but is no contact the tip-in
    drives towards: time to contact is the drive contact's, 0.2 s."""
    m = manoeuvre_metrics(_run(_base()))
    assert m.time_to_contact_s == pytest.approx(0.2, abs=1e-9)
    assert m.impact_speed_rad_s == pytest.approx(2.0 * HALF / 0.1, rel=1e-6)


def test_pp_oscillation_removes_the_ramp_and_keeps_the_first_mode_oscillation() -> None:
    """Drive-shaft torque: a 5000 Nm/s ramp plus a 150 Nm oscillation at the first mode's
    period; the figure is the oscillation's peak to peak (300 Nm), not the ramp's 7500 Nm
    over the window. The same on the wheel speed."""
    cols = _base()
    t = cols["t_s"]
    period = first_mode_period_s(TRUCK, GEAR)
    n = round(period / DT)
    phase = 2.0 * np.pi * np.arange(len(t)) / n
    cols["driveshaft_torque_nm"] = 5000.0 * t + 150.0 * np.sin(phase)
    cols["wheel_speed_rad_s"] = 5.0 + 2.0 * t + 0.05 * np.sin(phase)
    m = manoeuvre_metrics(_run(cols))
    assert m.pp_torque_nm == pytest.approx(300.0, rel=0.01)
    assert m.pp_wheel_speed_rad_s == pytest.approx(0.1, rel=0.01)


def _accelerating(a0: float, a_req: float, rise_s: float) -> dict[str, np.ndarray]:
    """A run whose vehicle acceleration is ``a0`` before the step, then rises linearly to
    ``a_req`` (the engine torque's steady acceleration) over ``rise_s``; a 0.3 m/s² step in
    the acceleration at 0.5 s, before the demand step."""
    cols = _base()
    t = cols["t_s"]
    radius = TRUCK.vehicle.wheel_radius_m
    acc = np.where(t < 0.5, a0 - 0.3, a0)
    ramp = (t > T_STEP) & (t < T_STEP + rise_s)
    acc[ramp] = a0 + (a_req - a0) * (t[ramp] - T_STEP) / rise_s
    acc[t >= T_STEP + rise_s] = a_req
    cols["wheel_speed_rad_s"] = 5.0 + np.concatenate(([0.0], np.cumsum(acc[:-1]) * DT)) / radius
    # the engine torque whose steady acceleration (through the whole driveline, less the
    # rolling resistance at standstill: vehicle_speed_m_s stays 0) is a_req
    gb, fd, veh = TRUCK.gearbox, TRUCK.final_drive, TRUCK.vehicle
    n_tot = gb.ratio(GEAR) * fd.ratio
    j_tot = (
        veh.equivalent_inertia_kgm2
        + (gb.output_inertia_kgm2 + fd.pinion_inertia_kgm2) * fd.ratio**2
        + (gb.input_inertia_kgm2 + TRUCK.engine.inertia_kgm2) * n_tot**2
    )
    load = veh.mass_kg * veh.gravity_m_per_s2 * veh.rolling_resistance_coeff
    cols["engine_torque_nm"] = np.full(len(t), (a_req * j_tot / radius + load * radius) / n_tot)
    return cols


def test_t90_is_90_percent_of_the_way_from_the_acceleration_before_to_the_request() -> None:
    """From 0.5 m/s² before the step to 1.5 m/s² requested, linearly over 0.5 s: 90 % of
    the way (1.4 m/s²) is reached 0.45 s after the step (from 0 m/s² it would be 0.425 s,
    at 50 % of the way 0.25 s)."""
    m = manoeuvre_metrics(_run(_accelerating(0.5, 1.5, 0.5)))
    assert m.t90_s == pytest.approx(0.45, abs=2.5e-3)


def test_the_jerk_is_the_largest_after_the_step_only() -> None:
    """The acceleration rises at 2 m/s³ after the step; a steeper change before the step
    (0.3 m/s² at 0.5 s, ~6 m/s³ once smoothed over 50 ms) is not the manoeuvre's."""
    m = manoeuvre_metrics(_run(_accelerating(0.5, 1.5, 0.5)))
    assert m.max_jerk_m_s3 == pytest.approx(2.0, rel=0.05)


def test_contact_delay_is_the_worst_absolute_delay_in_ecu_cycles() -> None:
    """The bounce is flagged on time, the drive contact two cycles early: 2 cycles (an
    early flag is as far off as a late one)."""
    _, delay = observer_errors(_run(_base(), flag_drive_at_s=1.18))
    assert delay == pytest.approx(2.0)
    _, delay = observer_errors(_run(_base(), flag_drive_at_s=1.23))
    assert delay == pytest.approx(3.0)


def test_a_contact_flagged_on_the_wrong_side_is_a_missed_contact() -> None:
    _, delay = observer_errors(_run(_base(), flag_drive_at_s=1.2, drive_side=-1))
    assert delay == math.inf


def test_a_gap_shorter_than_an_ecu_cycle_is_no_contact_the_delay_counts() -> None:
    """A 5 ms, 30 % deep bounce at 3 s that the ECU (10 ms samples) does not flag: not a
    miss. The same bounce lasting 30 ms is one."""
    for length, expected in ((5, 2.0), (30, math.inf)):
        cols = _base()
        k0 = int(np.searchsorted(cols["t_s"], 3.0))
        cols["fd_mode"][k0 : k0 + length] = 0.0
        cols["fd_gap_position_rad"][k0 : k0 + length] = HALF * (1.0 - 0.6)
        assert observer_errors(_run(cols))[1] == expected


def test_position_rms_is_a_fraction_of_the_whole_gap() -> None:
    rms, _ = observer_errors(_run(_base()))
    assert rms == pytest.approx(0.1, rel=1e-9)


def test_size_errors_are_magnitudes_after_each_contact() -> None:
    errs = size_errors_after_reversals(_run(_base()))
    assert errs == pytest.approx([0.1, 0.1])


def _cut(t_end_s: float) -> ClosedLoopRun:
    """The base run ended at ``t_end_s``, its drive contact (1.2 s) never flagged."""
    cols = _base()
    ecu = _ecu(_trace(cols), flag_drive_at_s=9.0)
    ecu = {k: v[ecu["ecu_t_s"] < t_end_s - 1e-9] for k, v in ecu.items()}
    cols = {k: v[cols["t_s"] < t_end_s - 1e-9] for k, v in cols.items()}
    return ClosedLoopRun("synthetic", "observer", _trace(cols), ecu, ECU_DT, TRUCK)  # type: ignore[arg-type]


def test_a_contact_the_run_ends_too_soon_after_to_judge_is_not_a_miss() -> None:
    """Cut 90 ms after the contact, the ECU's flag may still be due (it is looked for
    within 0.2 s): not judged, the bounce's delay stands. Cut 0.3 s after, it is a miss."""
    assert observer_errors(_cut(1.29))[1] == 0.0
    assert observer_errors(_cut(1.5))[1] == math.inf
