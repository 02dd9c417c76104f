"""`ecu bench`: step cost of the pure core (both observers + controller + supervisor).

Inputs are recorded once from a closed-loop run of a tip-in/tip-out
scenario sequence (so the observers see crossings, not just steady
driving), then replayed into a fresh ECU with the garbage collector frozen;
each ``Ecu.step`` is timed with ``time.perf_counter_ns``.

``--ecu-config`` times an ECU built from that TOML instead of the bundled calibration
(e.g. with ``position_observer.model_bank = true``); the inputs are recorded with it too.

``--json`` prints one JSON object as the last line with the keys:
``steps`` (timed steps), ``median_us``, ``p99_us``, ``max_us``,
``target_median_us`` (100), ``target_p99_us`` (300), ``ok`` (both met),
``scenario``.
"""

from __future__ import annotations

import argparse
import gc
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from dbc.arguments import whole_number

TARGET_MEDIAN_US = 100.0
TARGET_P99_US = 300.0


def add_subparser(sub: Any) -> None:
    p = sub.add_parser("bench", help="measure the ECU step cost (median / p99)")
    p.add_argument("--scenario", default="load_reversals", help="scenario to record inputs from")
    p.add_argument(
        "--repeat", type=whole_number(1), default=3, help="replays of the recorded inputs"
    )
    p.add_argument(
        "--ecu-config", type=Path, default=None, help="ECU TOML (default: the bundled one)"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    p.set_defaults(func=run)


def record_inputs(scenario: str = "load_reversals", params: Any = None) -> list[Any]:
    """The ECU inputs of one closed-loop run of ``scenario`` (observer ECU, ``params`` or
    the bundled calibration), one per cycle."""
    from hil.closed_loop import build_ecu, ecu_inputs_from
    from plant_sim.scenario import load_scenario

    sc = load_scenario(scenario)
    ecu, _ = build_ecu("observer", params)
    plant = sc.build_plant()
    every = round(ecu.params.period_s / plant.dt_s)
    recorded = []
    request = plant.truck.clutch.max_torque_nm
    for k in range(round(sc.duration_s / plant.dt_s)):
        if k % every == 0:
            inputs = ecu_inputs_from(plant, plant.truck.vehicle.mass_kg)
            recorded.append(inputs)
            request = ecu.step(inputs, k // every).clutch_request_nm
        sc.apply(plant)
        plant.step(request)
    return recorded


def replay(recorded: list[Any]) -> None:
    """Step a fresh observer ECU through ``recorded`` (untimed: instruction counts)."""
    from hil.closed_loop import build_ecu

    fresh, _ = build_ecu("observer")
    for j, inputs in enumerate(recorded):
        fresh.step(inputs, j)


def measure(
    scenario: str = "load_reversals", repeat: int = 3, params: Any = None
) -> dict[str, Any]:
    """Record the scenario's ECU inputs in closed loop, replay and time every step
    (``params``: the ECU's, default the bundled calibration)."""
    from hil.closed_loop import build_ecu

    recorded = record_inputs(scenario, params)
    samples: list[int] = []
    for _ in range(max(1, repeat)):
        fresh, _ = build_ecu("observer", params)
        gc.collect()
        gc.freeze()
        gc.disable()
        try:
            for j, inputs in enumerate(recorded):
                t0 = time.perf_counter_ns()
                fresh.step(inputs, j)
                samples.append(time.perf_counter_ns() - t0)
        finally:
            gc.enable()
            gc.unfreeze()
    us = np.asarray(samples, dtype=float) / 1000.0
    median, p99 = float(np.median(us)), float(np.percentile(us, 99))
    return {
        "steps": len(samples),
        "median_us": round(median, 1),
        "p99_us": round(p99, 1),
        "max_us": round(float(np.max(us)), 1),
        "target_median_us": TARGET_MEDIAN_US,
        "target_p99_us": TARGET_P99_US,
        "ok": median <= TARGET_MEDIAN_US and p99 <= TARGET_P99_US,
        "scenario": scenario,
    }


def run(args: argparse.Namespace) -> int:
    from ecu.errors import EcuError
    from ecu.params import load_params
    from plant_sim.errors import PlantError

    params = load_params(args.ecu_config) if args.ecu_config is not None else None
    try:
        result = measure(args.scenario, args.repeat, params)
    except PlantError as err:  # the scenario's: its message names the file or the name
        raise EcuError(f"--scenario: {err}") from err
    print(
        f"ecu step cost over {result['steps']} steps ({result['scenario']}): "
        f"median {result['median_us']:.1f} us (target <= {TARGET_MEDIAN_US:.0f}), "
        f"p99 {result['p99_us']:.1f} us (target <= {TARGET_P99_US:.0f}), "
        f"max {result['max_us']:.1f} us"
    )
    if args.json:
        print(json.dumps(result))
    return 0
