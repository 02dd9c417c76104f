"""`plant-sim bench`: plant speed as a multiple of real time (median of several runs).

With ``--json`` the last line is one JSON object with the keys:

* ``scenario``, ``truck``: what ran; ``runs``: how many timed runs;
* ``sim_duration_s``: simulated time per run; ``dt_s``: plant step;
* ``realtime_factor_median`` / ``_min`` / ``_max``: simulated seconds per wall second;
* ``us_per_step_median``: wall microseconds per plant step (incl. 1 kHz trace recording);
* ``events_per_run``: mode changes located per run (backlash, clutch);
* ``target_realtime_factor``: 50, the issue's target; ``meets_target``: bool.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from plant_sim.commands.arguments import positive_int
from plant_sim.params import load_truck
from plant_sim.runner import run_open_loop
from plant_sim.scenario import load_scenario

TARGET_REALTIME_FACTOR = 50.0


def add_subparser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser("bench", help="measure plant speed as a multiple of real time")
    p.add_argument("--scenario", default="tip_in_coast", help="bundled name or TOML file")
    p.add_argument("--truck", help="bundled truck name or TOML file")
    p.add_argument(
        "--runs", type=positive_int, default=7, help="timed runs, >= 1 (median is reported)"
    )
    p.add_argument("--json", action="store_true", help="end with one JSON object")
    p.set_defaults(func=_bench)


def measure(scenario_name: str, truck_name: str | None, runs: int) -> dict[str, object]:
    """Time ``runs`` open-loop runs after one warm-up; figures as in the module docstring."""
    scenario = load_scenario(scenario_name)
    truck = load_truck(truck_name) if truck_name else scenario.load_truck()
    run_open_loop(scenario, truck)  # warm-up: builds and caches the per-mode matrices
    walls: list[float] = []
    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs}")
    for _ in range(runs):
        t0 = time.perf_counter()
        trace = run_open_loop(scenario, truck)
        walls.append(time.perf_counter() - t0)
    steps = len(trace.data) - 1
    sim_s = steps * truck.simulation.dt_s
    factors = [sim_s / w for w in walls]
    plant = scenario.build_plant(truck)
    for k in range(steps):
        scenario.apply(plant)
        plant.step(scenario.clutch_request_at(k * plant.dt_s, truck.clutch.max_torque_nm))
    median = statistics.median(factors)
    return {
        "scenario": scenario.name,
        "truck": truck.name,
        "runs": len(walls),
        "sim_duration_s": sim_s,
        "dt_s": truck.simulation.dt_s,
        "realtime_factor_median": median,
        "realtime_factor_min": min(factors),
        "realtime_factor_max": max(factors),
        "us_per_step_median": statistics.median(walls) / steps * 1e6,
        "events_per_run": plant.events_located,
        "target_realtime_factor": TARGET_REALTIME_FACTOR,
        "meets_target": median >= TARGET_REALTIME_FACTOR,
    }


def truck_dt_ms(res: dict[str, object]) -> str:
    """The plant step of a bench result, in ms, for the summary line."""
    dt = res["dt_s"]
    return f"{dt * 1e3:g}" if isinstance(dt, float) else str(dt)


def _bench(args: argparse.Namespace) -> int:
    res = measure(args.scenario, args.truck, args.runs)
    print(
        f"plant {res['scenario']} on {res['truck']}: {res['realtime_factor_median']:.0f}x real "
        f"time (median of {res['runs']}, min {res['realtime_factor_min']:.0f}x, max "
        f"{res['realtime_factor_max']:.0f}x), {res['us_per_step_median']:.1f} us per "
        f"{truck_dt_ms(res)} ms step; target >= {TARGET_REALTIME_FACTOR:.0f}x: "
        f"{'met' if res['meets_target'] else 'MISSED'}"
    )
    if args.json:
        print(json.dumps(res, sort_keys=True))
    return 0
