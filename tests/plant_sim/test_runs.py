"""Whole runs: determinism, sensors, shunt and shuffle, the command line."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from plant_sim.cli import main
from plant_sim.errors import ConfigError
from plant_sim.params import TruckParams
from plant_sim.plant import Plant, with_overrides
from plant_sim.runner import crossings, run_open_loop, summary
from plant_sim.scenario import load_scenario


def test_same_scenario_and_seed_give_bit_identical_traces() -> None:
    sc = load_scenario("load_reversals")
    a = run_open_loop(sc, seed=7)
    b = run_open_loop(sc, seed=7)
    assert a.data.tobytes() == b.data.tobytes()
    c = run_open_loop(sc, seed=8)
    assert c.data.tobytes() != a.data.tobytes(), "the seed must reach the sensor noise"


def test_sensors_add_noise_and_quantise_to_the_configured_resolution() -> None:
    rpm = 2 * math.pi / 60
    truck = with_overrides(TruckParams(), sensors={})
    plant = Plant(truck, gear=10, speed_m_s=8.0, demand_nm=100.0, seed=3)
    samples = [plant.measure() for _ in range(400)]
    eng = np.array([s.engine_speed_rad_s for s in samples])
    q = 0.125 * rpm
    assert np.allclose(np.round(eng / q) * q, eng)
    assert 0.02 < np.std(eng) < 0.1  # default 0.05 rad/s noise, quantised
    left = np.array([s.wheel_speed_left_rad_s for s in samples])
    right = np.array([s.wheel_speed_right_rad_s for s in samples])
    assert not np.array_equal(left, right)
    assert abs(left.mean() - plant.x[9]) < 1e-3


@pytest.mark.parametrize("pulse_timing", [True, False], ids=["pulse_timing", "instantaneous"])
def test_each_sensors_speed_noise_has_its_configured_std(pulse_timing: bool) -> None:
    """Unquantised, each speed's noise std is its sensor's ``noise_std_rad_s``; with
    pulse-timing sensors too (edge errors of std noise x window / sqrt 2 each), and the
    two wheels' noise is independent."""
    from plant_sim.params import SensorParams, SpeedSensorParams
    from plant_sim.sensors import SensorModel

    params = SensorParams(
        engine=SpeedSensorParams(0.05, 0.0),
        output_shaft=SpeedSensorParams(0.02, 0.0),
        wheel=SpeedSensorParams(0.002, 0.0),
        pulse_timing=pulse_timing,
    )
    model = SensorModel(params, seed=11)
    samples = [
        model.sample(
            t_s=0.0,
            engine_speed_rad_s=120.0,
            output_shaft_speed_rad_s=60.0,
            wheel_speed_rad_s=16.0,
            engine_torque_nm=0.0,
            demand_nm=0.0,
            gear=10,
            gear_ratio=2.01,
        )
        for _ in range(4000)
    ]
    eng = np.array([m.engine_speed_rad_s for m in samples]) - 120.0
    out = np.array([m.output_shaft_speed_rad_s for m in samples]) - 60.0
    left = np.array([m.wheel_speed_left_rad_s for m in samples]) - 16.0
    right = np.array([m.wheel_speed_right_rad_s for m in samples]) - 16.0
    assert np.std(eng) == pytest.approx(0.05, rel=0.05)
    assert np.std(out) == pytest.approx(0.02, rel=0.05)
    assert np.std(left) == pytest.approx(0.002, rel=0.05)
    assert np.std(right) == pytest.approx(0.002, rel=0.05)
    assert abs(np.corrcoef(left, right)[0, 1]) < 0.1
    assert abs(np.mean(out)) < 0.002


def _relative_odometry(truck: TruckParams, seconds: float) -> tuple[float, float]:
    """(sum of sampled relative speed x period, true relative angle travelled).

    Relative = output shaft / n_fd - wheel, the size observer's θd, over a tip-in
    through both gaps (impacts inside sample periods)."""
    sc = load_scenario("tip_in_coast")
    plant = sc.build_plant(truck, seed=5)
    n_fd = truck.final_drive.ratio
    period = truck.sensors.sample_period_s
    every = round(period / plant.dt_s)

    def true_rel() -> float:
        return float(plant.x[12] / n_fd - plant.x[13])

    start, end, odo = true_rel(), 0.0, 0.0
    for k in range(round(seconds / plant.dt_s) + 1):
        if k % every == 0:
            m = plant.measure()
            rel = m.output_shaft_speed_rad_s / n_fd - m.wheel_speed_left_rad_s
            if k:
                odo += rel * period
            end = true_rel()
        sc.apply(plant)
        plant.step(truck.clutch.max_torque_nm)
    return odo, end - start


def test_pulse_timing_sensors_report_the_mean_over_the_period() -> None:
    """The default sensors' samples add up to the angle travelled: noise does not accumulate."""
    noiseless = {"noise_std_rad_s": 0.0, "quantum_rad_s": 0.0}
    exact = with_overrides(
        TruckParams(),
        sensors={
            "output_shaft": replace(TruckParams().sensors.output_shaft, **noiseless),
            "wheel": replace(TruckParams().sensors.wheel, **noiseless),
        },
    )
    assert exact.sensors.pulse_timing
    odo, true = _relative_odometry(exact, 2.0)
    assert abs(odo - true) < 1e-9 * max(1.0, abs(true))
    # with the default noise and CAN quantisation: bounded by two edge errors plus the
    # quantisation's random walk (2 s: ~0.2 mrad), where white speed noise integrated
    # over 200 samples would wander by ~1 mrad
    odo, true = _relative_odometry(TruckParams(), 2.0)
    assert abs(odo - true) < 5e-4
    # instantaneous sensors (pulse_timing off) alias the impacts into the sum
    inst = with_overrides(exact, sensors={"pulse_timing": False})
    odo_i, true_i = _relative_odometry(inst, 2.0)
    assert abs(odo_i - true_i) > 1e-5


def test_tip_in_from_coast_shows_shunt_and_shuffle() -> None:
    trace = run_open_loop(load_scenario("tip_in_coast"))
    cr = crossings(trace)
    assert len(cr) == 1 and cr[0].direction == 1
    t = trace["t_s"]
    tds = trace["driveshaft_torque_nm"]
    steady = float(np.mean(tds[t > 4.0]))
    after = (t > cr[0].contact_s) & (t < cr[0].contact_s + 1.5)
    # shunt: the first torque peak overshoots the steady torque well
    assert np.max(tds[after]) > 1.3 * steady
    # shuffle: a decaying oscillation at the first driveline mode (a few Hz in gear 10)
    osc = tds[after] - steady
    zc = np.flatnonzero((osc[:-1] < 0) & (osc[1:] >= 0))
    freq = (len(zc) - 1) / ((zc[-1] - zc[0]) * 1e-3)
    assert 3.0 < freq < 10.0
    first = np.ptp(tds[(t > cr[0].contact_s) & (t < cr[0].contact_s + 0.3)])
    late = np.ptp(tds[(t > cr[0].contact_s + 1.0) & (t < cr[0].contact_s + 1.3)])
    assert late < 0.3 * first


def test_worn_backlash_takes_longer_to_cross() -> None:
    nominal = crossings(run_open_loop(load_scenario("tip_in_coast")))[0]
    worn = crossings(run_open_loop(load_scenario("worn_backlash")))[0]
    assert worn.contact_s - worn.start_s > nominal.contact_s - nominal.start_s


def test_wear_event_grows_the_gap_and_the_crossing_time() -> None:
    sc = load_scenario("wear_step")
    trace = run_open_loop(sc)
    cr = [c for c in crossings(trace) if c.direction == 1]
    before = [c.contact_s - c.start_s for c in cr if 8.0 < c.start_s < 15.5]
    after = [c.contact_s - c.start_s for c in cr if c.start_s > 20.0]
    assert before and after
    assert min(after) > max(before)
    t = trace["t_s"]
    late = t >= 15.5 + 1e-9
    assert np.max(np.abs(trace["fd_gap_position_rad"][late])) == pytest.approx(0.026)
    assert np.max(np.abs(trace["fd_gap_position_rad"][t < 15.5])) == pytest.approx(0.02)


def test_cli_run_writes_trace_and_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--scenario", "tip_out", "--out", str(tmp_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["crossings"] >= 1
    assert (tmp_path / "trace.npz").is_file() and (tmp_path / "trace.png").is_file()
    data = np.load(tmp_path / "trace.npz")
    assert "driveshaft_torque_nm" in data and len(data["t_s"]) == 5001


def test_cli_run_csv(tmp_path: Path) -> None:
    assert (
        main(
            ["run", "--scenario", "tip_out", "--out", str(tmp_path), "--format", "csv", "--no-plot"]
        )
        == 0
    )
    header = (tmp_path / "trace.csv").read_text().splitlines()[0]
    assert header.startswith("t_s,demand_nm")


def test_cli_reports_bad_input_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("duration_s = 1\n")
    assert main(["run", "--scenario", str(bad), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("plant-sim: error:") and "demand_nm" in err and "\n" not in err


def test_cli_bench_json_is_the_last_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--runs", "1", "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["realtime_factor_median"] > 0 and res["dt_s"] == 0.001
    assert {"us_per_step_median", "meets_target", "runs"} <= set(res)


def test_summary_has_the_headline_figures() -> None:
    s = summary(run_open_loop(load_scenario("tip_in_coast")))
    assert s["crossings"] == 1
    assert 0.0 < float(s["first_crossing_duration_s"]) < 0.2


def test_engine_torque_request_overrides_the_demand_through_the_lag_and_hands_back() -> None:
    # a TSC1-style torque request: the engine aims at it instead of the driver's demand,
    # through its own first-order lag, and follows the demand again once it is cleared
    plant = Plant(TruckParams(), gear=10, speed_m_s=10.0, demand_nm=1200.0)
    lag = plant.truck.engine.torque_lag_s
    plant.set_engine_torque_request(300.0)
    for _ in range(round(lag / plant.dt_s)):
        plant.step(3600.0)
    # one time constant: 63 % of the way from 1200 to 300 Nm (the noise-free truth)
    assert plant.truth().engine_torque_nm == pytest.approx(1200.0 - 0.632 * 900.0, abs=15.0)
    assert plant.measure().demand_nm == 1200.0  # EEC1 still reports the driver's demand
    for _ in range(round(5 * lag / plant.dt_s)):
        plant.step(3600.0)
    assert plant.truth().engine_torque_nm == pytest.approx(300.0, abs=5.0)
    plant.set_engine_torque_request(None)
    for _ in range(round(6 * lag / plant.dt_s)):
        plant.step(3600.0)
    assert plant.truth().engine_torque_nm == pytest.approx(1200.0, abs=10.0)


def test_engine_torque_request_stays_inside_the_engine_curves() -> None:
    plant = Plant(TruckParams(), gear=10, speed_m_s=10.0, demand_nm=500.0)
    plant.set_engine_torque_request(-5000.0)  # far below the motoring curve
    for _ in range(400):
        plant.step(3600.0)
    eng = plant.truck.engine
    assert (
        min(eng.motoring_torque_nm) <= plant.truth().engine_torque_nm <= max(eng.motoring_torque_nm)
    )


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_engine_torque_request_must_be_finite(bad: float) -> None:
    plant = Plant(TruckParams(), gear=10, speed_m_s=10.0, demand_nm=500.0)
    with pytest.raises(ConfigError, match="engine torque request must be finite"):
        plant.set_engine_torque_request(bad)
    assert plant.engine_request_nm is None


@pytest.mark.parametrize("ideal", [False, True], ids=["dead_time", "ideal_actuator"])
def test_a_nan_clutch_request_keeps_the_last_command(ideal: bool) -> None:
    """NaN requests from step 20 to 40 hold the 3000 Nm before them: the run is bit for
    bit the one that asked 3000 Nm, not the one that asked 0 Nm (an open clutch)."""
    truck = with_overrides(TruckParams(), clutch={"ideal_actuator": ideal})
    runs = {}
    for name, window in (("nan", math.nan), ("held", 3000.0), ("open", 0.0)):
        plant = Plant(truck, gear=10, speed_m_s=8.0, demand_nm=300.0)
        for k in range(60):
            plant.step(3000.0 if k < 20 else window if k < 40 else 2500.0)
        runs[name] = plant.x.tobytes()
    assert runs["nan"] == runs["held"]
    assert runs["open"] != runs["held"]  # the comparison can fail
