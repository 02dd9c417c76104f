"""How far the observers' road-load estimates stray from the truck's: the figures
docs/observer-model.md quotes ("Filters and guards": slow states and the crossing's
ungated updates).

Both observers carry the resisting load torque T_L at the wheel as a random walk. This
runs bench-suite cases (observer controller, in process, the suite's sensor seed) and
compares each observer's T̂_L with the plant's true load (rolling, air, grade, brake at
the wheel speed of the moment) every ECU cycle from ``--from-s`` on (default 0.5 s: past
the first cycles' pull from its 3 kN·m prior; at 40 t its own σ is still ~1 kN·m a
second in). It prints the worst error per case and observer, and with ``--trace T0 T1``
one line per cycle of the first case in that window:
the true and estimated drive-shaft torque, the true and estimated loads of the position
observer (± the estimate's own standard deviation, from the filter's P), the contact
modes and the NIS of every position-observer update of the cycle (``*`` marks one past
its gate that was let through ungated).

    .venv/bin/python bench/road_load.py
    .venv/bin/python bench/road_load.py --trace 1.1 1.3 \
        --case "gears/tip_out g4 (9.16) 40t/observer"

A few seconds a case. Deterministic. ``--json`` prints one JSON object as the last line:
``{case key: {"position_nm": worst, "size_nm": worst}}``.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from typing import Any

DEFAULT_CASES = (
    "gears/tip_in g4 (9.16) 40t/observer",
    "gears/tip_out g4 (9.16) 40t/observer",
    "gears/tip_in g10 (2.01) 40t/observer",
    "gears/tip_out g10 (2.01) 40t/observer",
    "gears/tip_in g13 (direct) 40t/observer",
    "gears/tip_out g13 (direct) 40t/observer",
)


@dataclass
class LoadErrors:
    """Worst |T̂_L - T_L| (N·m at the wheel) of each observer over a run, and the trace."""

    position_nm: float = 0.0
    size_nm: float = 0.0
    lines: list[str] = field(default_factory=list)
    #: (t s, truck's T_L, position observer's T̂_L, truck's drive-shaft torque, T̂_L's own
    #: standard deviation from the filter's P) per ECU cycle from ``from_s`` on, N·m at the
    #: wheel
    series: list[tuple[float, float, float, float, float]] = field(default_factory=list)


def load_errors(
    key: str, from_s: float = 0.5, trace: tuple[float, float] | None = None
) -> LoadErrors:
    """Run the bench-suite case ``key`` and measure both observers' road-load errors."""
    from ecu.model import LOAD
    from hil.bench.suite import build_params, build_scenario, build_truck, suite_case
    from hil.closed_loop import build_ecu, ecu_inputs_from

    case = suite_case(key)
    truck = build_truck(case)
    scenario = build_scenario(case, truck)
    params = build_params(case) if case.ecu_set else None
    ecu, _ = build_ecu("observer", params, case.size_scale)
    plant = scenario.build_plant(truck, case.seed)
    position = ecu.position
    ekf = position.ekf
    nis: list[str] = []
    update = ekf.update

    def logged_update(*args: Any, **kwargs: Any) -> bool:
        ok = update(*args, **kwargs)
        past = not kwargs.get("gated", True) and ekf.last_nis > ekf.gate(args[1].shape[0])
        nis.append(f"{ekf.last_nis:.1f}{'*' if past else ''}")
        return ok

    if trace is not None:
        ekf.update = logged_update  # type: ignore[method-assign]
    every = round(ecu.params.period_s / plant.dt_s)
    request_nm = truck.clutch.max_torque_nm
    out = LoadErrors()
    for k in range(round(scenario.duration_s / plant.dt_s)):
        if k % every == 0:
            nis.clear()
            step = ecu.step(ecu_inputs_from(plant, truck.vehicle.mass_kg), k // every)
            request_nm = step.clutch_request_nm
            t = k * plant.dt_s
            truth = plant.truth()
            load = plant._load_torque(truth.wheel_speed_rad_s)  # the plant's own load law
            if t >= from_s:
                out.position_nm = max(out.position_nm, abs(float(ekf.kf.x[LOAD]) - load))
                out.series.append(
                    (
                        t,
                        load,
                        float(ekf.kf.x[LOAD]),
                        float(truth.driveshaft_torque_nm),
                        float(ekf.kf.P[LOAD, LOAD]) ** 0.5,
                    )
                )
                out.size_nm = max(out.size_nm, abs(float(ecu.size.ekf.kf.x[LOAD]) - load))
            if trace is not None and trace[0] <= t + 1e-9 <= trace[1] + 1e-9:
                out.lines.append(
                    f"{t:5.2f} s  T {truth.driveshaft_torque_nm:8.0f} / "
                    f"{position.shaft_torque_nm:8.0f} Nm  T_L {load:6.0f} / "
                    f"{float(ekf.kf.x[LOAD]):6.0f} ± {float(ekf.kf.P[LOAD, LOAD]) ** 0.5:4.0f} Nm  "
                    f"mode {truth.fd_mode:+d} / "
                    f"{position.mode:+d}  NIS {' '.join(nis)}"
                )
        scenario.apply(plant)
        plant.step(request_nm)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--case", action="append", help="bench-suite case key (repeatable)")
    ap.add_argument("--from-s", type=float, default=0.5)
    ap.add_argument("--trace", type=float, nargs=2, metavar=("T0", "T1"))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.trace is not None and not args.trace[0] <= args.trace[1]:
        ap.error(
            f"--trace T0 T1: T0 must not be after T1, got {args.trace[0]:g} > {args.trace[1]:g}"
        )
    keys = args.case or list(DEFAULT_CASES)
    result = {}
    for i, key in enumerate(keys):
        try:
            e = load_errors(key, args.from_s, tuple(args.trace) if args.trace and i == 0 else None)
        except ValueError as exc:
            print(f"road_load: {exc}", file=sys.stderr)
            return 2
        for line in e.lines:
            print(line)
        print(
            f"{key}: worst road-load error position {e.position_nm:.0f} Nm, size {e.size_nm:.0f} Nm"
        )
        result[key] = {"position_nm": round(e.position_nm, 1), "size_nm": round(e.size_nm, 1)}
    if args.json:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
