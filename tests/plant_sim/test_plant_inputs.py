"""The plant's inputs: clutch actuator envelope, dead time and lag, slip in coast, road
load signs, idle governor, gear and backlash changes."""

from __future__ import annotations

import math

import pytest

from plant_sim.model import CONTACT_POS, GAP, SLIP_NEG, STICK, smooth_sign
from plant_sim.params import TruckParams
from plant_sim.plant import Plant, with_overrides

_RPM = 2 * math.pi / 60


def test_the_capacity_follows_the_request_after_exactly_the_dead_time_then_the_lag() -> None:
    truck = TruckParams()  # 10 ms dead time, 30 ms lag
    cl = truck.clutch
    plant = Plant(truck, gear=10, speed_m_s=8.0, demand_nm=300.0, clutch_request_nm=3000.0)
    for _ in range(20):  # the dead-time line starts full of the initial request (to rounding)
        plant.step(3000.0)
        assert plant.truth().clutch_capacity_nm == pytest.approx(3000.0, abs=1e-3)
    dead_steps = round(cl.actuator_dead_time_s / plant.dt_s)
    assert dead_steps == 10
    for _ in range(dead_steps):
        plant.step(2000.0)
        assert plant.truth().clutch_capacity_nm == pytest.approx(3000.0, abs=1e-3)
    plant.step(2000.0)  # the new request arrives: first-order lag over one step
    expected = 2000.0 + 1000.0 * math.exp(-plant.dt_s / cl.actuator_lag_s)
    assert plant.truth().clutch_capacity_nm == pytest.approx(expected, abs=1e-3)


def test_an_ideal_actuator_has_no_dead_time_and_no_lag() -> None:
    truck = with_overrides(TruckParams(), clutch={"ideal_actuator": True})
    plant = Plant(truck, gear=10, speed_m_s=8.0, demand_nm=300.0, clutch_request_nm=3000.0)
    plant.step(2000.0)
    assert plant.truth().clutch_capacity_nm == 2000.0


@pytest.mark.parametrize(("request_nm", "capacity_nm"), [(5000.0, 3600.0), (-100.0, 0.0)])
def test_the_request_is_clipped_to_the_actuators_envelope(
    request_nm: float, capacity_nm: float
) -> None:
    truck = with_overrides(TruckParams(), clutch={"ideal_actuator": True})
    assert truck.clutch.max_torque_nm == 3600.0
    plant = Plant(truck, gear=10, speed_m_s=8.0, demand_nm=300.0, clutch_request_nm=3000.0)
    for _ in range(3):
        plant.step(request_nm)
        assert plant.truth().clutch_capacity_nm == capacity_nm


def test_engine_braking_beyond_the_capacity_slips_the_clutch_backwards() -> None:
    """Coast: the engine's drag pulls on the clutch; above the capacity it slips the
    engine slower than the input shaft and the clutch carries minus the capacity."""
    truck = with_overrides(
        TruckParams(),
        vehicle={"mass_kg": 1.0e12},
        clutch={"ideal_actuator": True},
        engine={"torque_lag_s": 0.0},
    )
    capacity = 100.0
    plant = Plant(truck, gear=8, speed_m_s=5.0, demand_nm=0.0, clutch_request_nm=1000.0)
    plant.set_demand(-1000.0)  # held at the motoring curve: -120 to -260 Nm
    for _ in range(200):
        plant.step(capacity)
    truth = plant.truth()
    assert truth.clutch_mode == SLIP_NEG
    assert truth.clutch_torque_nm == -capacity
    assert truth.clutch_slip_rad_s < 0.0
    # back above the drag: the clutch locks again
    for _ in range(2000):
        plant.step(1000.0)
    assert plant.mode.clutch == STICK


def test_the_road_load_opposes_motion_and_the_grade_pulls_downhill() -> None:
    truck = TruckParams()
    veh = truck.vehicle
    plant = Plant(truck, gear=10, speed_m_s=8.0, demand_nm=300.0)
    r, mg = veh.wheel_radius_m, veh.mass_kg * veh.gravity_m_per_s2

    def expected(v: float, grade: float, brake: float) -> float:
        phi = math.atan(grade / 100.0)
        sgn = smooth_sign(v, veh.low_speed_smoothing_m_per_s)
        roll = mg * (veh.rolling_resistance_coeff * math.cos(phi) * sgn + math.sin(phi))
        drag = 0.5 * veh.air_density_kg_per_m3 * veh.drag_area_m2 * v * abs(v)
        return (roll + drag) * r + brake * sgn

    flat = plant._load_torque(8.0 / r)
    assert flat == pytest.approx(expected(8.0, 0.0, 0.0), rel=1e-12) and flat > 0.0
    plant.set_grade(5.0)
    assert plant._load_torque(8.0 / r) == pytest.approx(expected(8.0, 5.0, 0.0), rel=1e-12)
    assert plant._load_torque(8.0 / r) > flat + 0.04 * mg * r  # uphill: ~5 % of the weight
    plant.set_grade(-5.0)
    assert plant._load_torque(8.0 / r) < 0.0  # downhill: the grade drives the truck
    plant.set_grade(0.0)
    plant.set_brake(1000.0)
    assert plant._load_torque(8.0 / r) == pytest.approx(flat + 1000.0 * smooth_sign(8.0, 0.05))
    # rolling backwards: rolling resistance, drag and brake all push forwards
    back = plant._load_torque(-3.0 / r)
    assert back == pytest.approx(expected(-3.0, 0.0, 1000.0), rel=1e-12) and back < -1000.0


def test_the_smooth_sign_is_the_sign_away_from_zero_and_fades_within_its_width() -> None:
    assert smooth_sign(0.0, 0.05) == 0.0
    assert smooth_sign(0.05, 0.05) == pytest.approx(1 / math.sqrt(2))
    assert smooth_sign(-0.05, 0.05) == pytest.approx(-1 / math.sqrt(2))
    assert smooth_sign(8.0, 0.05) == pytest.approx(1.0, abs=1e-4)
    assert smooth_sign(-8.0, 0.05) == pytest.approx(-1.0, abs=1e-4)


def test_below_idle_the_governor_adds_torque_above_it_the_demand_rules() -> None:
    truck = TruckParams()
    plant = Plant(truck, gear=10, speed_m_s=8.0, demand_nm=0.0)
    idle = truck.engine.idle_speed_rpm * _RPM
    assert plant._engine_command(idle - 10.0, 0.0) == pytest.approx(60.0 * 10.0)
    assert plant._engine_command(idle - 10.0, 900.0) == 900.0  # the demand is more
    assert plant._engine_command(idle + 10.0, 0.0) == 0.0
    assert plant._engine_command(2 * idle, -1000.0) < 0.0  # motoring, no governor


def test_a_gear_change_resynchronises_the_input_shaft_and_the_locked_engine() -> None:
    truck = TruckParams()
    plant = Plant(truck, gear=10, speed_m_s=8.0, demand_nm=300.0)
    for _ in range(50):
        plant.step(3600.0)
    assert plant.mode.clutch == STICK
    plant.set_gear(9)
    t = plant.truth()
    sync = t.output_shaft_speed_rad_s * truck.gearbox.ratio(9)
    assert t.input_shaft_speed_rad_s == pytest.approx(sync, rel=1e-12)
    assert t.engine_speed_rad_s == pytest.approx(sync, rel=1e-12)
    assert plant.x[2] == 0.0  # the new mesh starts untwisted


def test_a_smaller_gap_clips_a_position_inside_the_gap_and_keeps_contact_on_its_flank() -> None:
    plant = Plant(TruckParams(), gear=10, speed_m_s=8.0, demand_nm=300.0)
    half = plant.fd_half_gap_rad
    assert plant.mode.final_drive == CONTACT_POS
    plant.set_backlash(fd_half_gap_rad=0.5 * half)
    assert plant.truth().fd_gap_position_rad == pytest.approx(0.5 * half)  # still in contact
    plant.mode = plant.mode._replace(final_drive=GAP)
    plant.set_backlash(fd_half_gap_rad=half)
    plant.x[8] = -0.9 * plant.alpha_fd_wheel_rad  # inside the gap near the coast flank
    plant.set_backlash(fd_half_gap_rad=0.25 * half)
    assert plant.mode.final_drive == GAP
    assert plant.truth().fd_gap_position_rad == pytest.approx(-0.25 * half)
