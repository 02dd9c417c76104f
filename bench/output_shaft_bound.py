"""Could a torque balance screen output-shaft spikes in the gap? The figures docs/observer-model.md
quotes ("Speed spikes": the output-shaft torque-balance bound, measured, not built).

In the final-drive gap the shafts carry no torque, so the output side's speed can change
by at most the source torque over its inertia in one cycle: n·(1.1·capacity + 150 Nm)
over the light input and output inertias with the clutch slipping, n·(|T_e| + 150 Nm)
over the heavy ones (engine included) with it locked. This takes every clean acceptance
run (the twelve manoeuvres, five ECU variants, sensor seeds 0-2, observer controller),
and for every cycle that starts with the ECU's model in its final-drive gap it compares
the output-shaft sample's change (wheel frame) with the larger of the two bounds. It
prints how many such cycles there are, how far the worst ones go beyond the bound (the
ratio change / bound), and what a ±0.5 and ±3 rad/s spike at the sensor would be against
the median bound. A screen can only work if clean runs stay under the bound.

    .venv/bin/python bench/output_shaft_bound.py
    .venv/bin/python bench/output_shaft_bound.py --screen

``--screen``: the position observer's odometry screen on clean runs instead (an
output-shaft sample beyond 8σ of its prediction in contact): how often it fires, how far
the sample is off (rad/s at the wheel) and how many cycles after a contact, over
`load_reversals` (seeds 0-3), `wear_step` (seeds 0-1) and the twelve acceptance cases
(seeds 0-1). A screened outlier past ``_SIZE_OUTLIER_RAD_S`` (0.75 rad/s) is taken out of
the size observer's θd too, so clean runs must stay under it.

About 25 s (and 20 s for ``--screen``) on 2 cores. Deterministic: the same arguments
print the same figures.
"""

from __future__ import annotations

import argparse
import statistics
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from dbc.arguments import whole_number

#: --workers: as hil bench's (1-64 processes; 0 made ProcessPoolExecutor raise)
WORKERS = whole_number(1, 64)

VARIANTS = ("nominal", "inertia_+10%", "inertia_-10%", "stiffness_+10%", "stiffness_-10%")
SEEDS = (0, 1, 2)
CAPACITY_FACTOR = 1.1
TORQUE_MARGIN_NM = 150.0
SPIKES_RAD_S = (0.5, 3.0)  # at the sensor, as bench/spike_faults.py puts them


def _job(job: tuple[str, int, str]) -> list[tuple[float, float, str]]:
    """(change, bound, where) of every model-gap cycle of one clean run, rad/s at the wheel."""
    import ecu.core as core
    from ecu.position_observer import GAP
    from hil.closed_loop import acceptance_case, ecu_variant, run_closed_loop

    label, seed, variant = job
    rows: list[dict[str, Any]] = []
    orig = core.Ecu.step

    def spy(self: core.Ecu, inputs: Any, cycle: int) -> Any:
        po = self.position
        row = {"gap": po.mode == GAP and self._observers_running, "y": None}
        out = orig(self, inputs, cycle)
        row.update(y=inputs.output_shaft_speed_rad_s, te=inputs.engine_torque_nm)
        row.update(gear=inputs.gear, cap=self._prev_capacity_nm)
        rows.append(row)
        return out

    core.Ecu.step = spy  # type: ignore[method-assign]
    try:
        case = acceptance_case(label)
        params, _ = ecu_variant(variant)
        run_closed_loop(case.scenario, "observer", params=params, truck=case.truck, seed=seed)
    finally:
        core.Ecu.step = orig  # type: ignore[method-assign]
    d = params.driveline
    out = []
    for k in range(1, len(rows)):
        r0, r = rows[k - 1], rows[k]
        if not r["gap"] or r["y"] is None or r0["y"] is None or r["gear"] is None:
            continue
        n = d.gear_ratios[round(r["gear"]) - 1] * d.final_drive_ratio
        j_light = (
            d.gearbox_input_inertia_kgm2 * n * n
            + d.output_side_inertia_kgm2 * d.final_drive_ratio**2
        )
        j_heavy = j_light + d.engine_inertia_kgm2 * n * n
        slipping = n * (CAPACITY_FACTOR * r["cap"] + TORQUE_MARGIN_NM) / j_light
        locked = n * (abs(r["te"]) + TORQUE_MARGIN_NM) / j_heavy
        bound = max(slipping, locked) * params.period_s
        change = (r["y"] - r0["y"]) / d.final_drive_ratio
        out.append((change, bound, f"{label} {variant} seed {seed} cycle {k}"))
    return out


def _screen_job(job: tuple[str | None, int, str | None]) -> list[tuple[float, int]]:
    """(|innovation| rad/s at the wheel, cycles since a contact) of every odometry-screen
    firing in one clean run."""
    import ecu.position_observer as pom
    from hil.closed_loop import acceptance_case, run_closed_loop
    from plant_sim.scenario import load_scenario

    scenario, seed, label = job
    fired: list[tuple[float, int]] = []
    orig = pom.BacklashPositionObserver._screen_output_shaft

    def spy(self: pom.BacklashPositionObserver) -> None:
        y, s = float(self.ekf.last_y[0]), float(self.ekf.last_s[0, 0])
        if y * y > pom._ODO_OUTLIER_SIGMAS**2 * s:
            fired.append((abs(y), self._since_contact))
        orig(self)

    pom.BacklashPositionObserver._screen_output_shaft = spy  # type: ignore[method-assign]
    try:
        if label is not None:
            case = acceptance_case(label)
            run_closed_loop(case.scenario, "observer", truck=case.truck, seed=seed)
        else:
            assert scenario is not None
            run_closed_loop(load_scenario(scenario), "observer", seed=seed)
    finally:
        pom.BacklashPositionObserver._screen_output_shaft = orig  # type: ignore[method-assign]
    return fired


def _screen_report(workers: int) -> None:
    from ecu.position_observer import _SIZE_OUTLIER_RAD_S
    from hil.closed_loop import acceptance_cases

    jobs: list[tuple[str | None, int, str | None]] = [
        ("load_reversals", s, None) for s in range(4)
    ] + [("wear_step", s, None) for s in range(2)]
    jobs += [(None, s, c.label) for c in acceptance_cases(quick=True) for s in range(2)]
    with ProcessPoolExecutor(workers) as ex:
        fired = [f for rows in ex.map(_screen_job, jobs) for f in rows]
    worst = max(fired, default=(0.0, 0))
    print(
        f"odometry screen on {len(jobs)} clean runs: {len(fired)} firings, worst"
        f" {worst[0]:.3f} rad/s at the wheel ({worst[1]} cycles after a contact);"
        f" past the size observer's {_SIZE_OUTLIER_RAD_S} rad/s:"
        f" {sum(1 for y, _ in fired if y >= _SIZE_OUTLIER_RAD_S)}"
    )
    after = sorted({n for _, n in fired})
    print(f"  cycles after a contact at the firings: {after}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--workers", type=WORKERS, default=2, help="worker processes, 1-64")
    ap.add_argument("--screen", action="store_true", help="the odometry screen on clean runs")
    args = ap.parse_args(argv)
    if args.screen:
        _screen_report(args.workers)
        return 0

    from hil.closed_loop import acceptance_cases

    jobs = [(c.label, s, v) for c in acceptance_cases(quick=True) for s in SEEDS for v in VARIANTS]
    with ProcessPoolExecutor(args.workers) as ex:
        cycles = [row for rows in ex.map(_job, jobs) for row in rows]
    n_fd = 3.08
    ratios = sorted(((abs(c) / b, c, b, w) for c, b, w in cycles), reverse=True)
    median_bound = statistics.median(b for _, b, _ in cycles)
    print(
        f"{len(jobs)} clean runs, {len(cycles)} cycles starting in the model's final-drive gap;"
        f" median bound {median_bound:.3f} rad/s at the wheel"
    )
    over = sum(1 for r, _, _, _ in ratios if r > 1.0)
    print(f"  cycles over the bound: {over}; worst ratios (change / bound):")
    for r, c, b, w in ratios[:8]:
        print(f"    {r:4.2f}  change {c:+.3f}, bound {b:.3f} rad/s  ({w})")
    for s in SPIKES_RAD_S:
        wheel = s / n_fd
        print(
            f"  a ±{s:g} rad/s output-shaft spike is {wheel:.2f} rad/s at the wheel,"
            f" {wheel / median_bound:.1f}x the median bound"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
