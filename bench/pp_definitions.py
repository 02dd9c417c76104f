"""How much the controller cut depends on how the oscillation is separated from the trend.

The acceptance metric (``hil.metrics.manoeuvre_metrics``) takes the p-p of the drive-shaft
torque minus its centred moving average over one first-mode period, in the 1.5 s after
the contact. Near the contact that average still spans the torque before it (the drive
torque a tip-out removes, the gap's zero a tip-in leaves), so part of the "oscillation"
is the torque reversal itself. This prints, for the twelve acceptance cases, the
observer's cut against the baseline under three definitions:

* ``centred``: the acceptance metric;
* ``post``: the same moving average taken over the post-contact samples only (the window
  shrinks at the contact instead of reaching back before it);
* ``rigid``: the shaft torque minus the torque a rigid driveline would carry for the same
  clutch-side torque and road load (engine torque with the clutch stuck, clutch torque
  while it slips; inertias from the truck file): the elastic part alone.

    .venv/bin/python bench/pp_definitions.py [--help]

About 30 s on 2 cores. docs/ecu.md ("The cut under other oscillation definitions")
quotes it.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from hil.closed_loop import ClosedLoopRun

CONTROLLERS = ("baseline", "observer")


def _rigid_torque_nm(run: ClosedLoopRun) -> np.ndarray:
    tr, tk = run.trace, run.truck
    gear = int(tr["gear"][0])
    n_fd = tk.final_drive.ratio
    n = tk.gearbox.ratio(gear) * n_fd
    j2 = tk.vehicle.equivalent_inertia_kgm2
    j_os = (tk.gearbox.output_inertia_kgm2 + tk.final_drive.pinion_inertia_kgm2) * n_fd**2
    stuck = tr["clutch_mode"] == 0
    j_in = tk.gearbox.input_inertia_kgm2 * n**2
    j_up = np.where(stuck, tk.engine.inertia_kgm2 * n**2 + j_in, j_in) + j_os
    t_in = np.where(stuck, tr["engine_torque_nm"], tr["clutch_torque_nm"])
    veh = tk.vehicle
    v = tr["vehicle_speed_m_s"]
    load = veh.wheel_radius_m * (
        veh.mass_kg * veh.gravity_m_per_s2 * veh.rolling_resistance_coeff
        + 0.5 * veh.air_density_kg_per_m3 * veh.drag_area_m2 * v * np.abs(v)
    )
    out: np.ndarray = (j2 * n * t_in + j_up * load) / (j_up + j2)
    return out


def _pp(job: tuple[int, str]) -> tuple[str, float, float, float]:
    from hil.closed_loop import acceptance_cases, run_closed_loop
    from hil.metrics import (
        centred_moving_average,
        contacts,
        demand_step_time_s,
        first_mode_period_s,
    )

    index, controller = job
    case = acceptance_cases(quick=True)[index]
    run = run_closed_loop(case.scenario, controller, truck=case.truck)  # type: ignore[arg-type]
    tr = run.trace
    t = tr["t_s"]
    t_step, sign = demand_step_time_s(run)
    t_c = next(c[0] for c in contacts(run) if c[0] > t_step and c[1] == sign)
    n_ma = max(1, round(first_mode_period_s(run.truck, int(tr["gear"][0])) / (t[1] - t[0])))
    tds = tr["driveshaft_torque_nm"]
    win = (t >= t_c) & (t <= t_c + 1.5)
    centred = float(np.ptp((tds - centred_moving_average(tds, n_ma))[win]))
    post = tds[int(np.flatnonzero(t >= t_c)[0]) :]
    post_pp = float(np.ptp((post - centred_moving_average(post, n_ma))[: int(win.sum())]))
    rigid = float(np.ptp((tds - _rigid_torque_nm(run))[win]))
    return case.label, centred, post_pp, rigid


def main(argv: Sequence[str] | None = None) -> int:
    argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    ).parse_args(argv)  # no options: --help, and refuse anything else
    from hil.closed_loop import acceptance_cases

    n = len(acceptance_cases(quick=True))
    jobs = [(i, c) for i in range(n) for c in CONTROLLERS]
    with ProcessPoolExecutor(2) as ex:
        res = list(ex.map(_pp, jobs))
    cuts: dict[str, list[float]] = {"centred": [], "post": [], "rigid": []}
    print(f"{'case':18s} {'centred':>8s} {'post':>8s} {'rigid':>8s}   (observer cut vs baseline)")
    for k in range(0, len(res), 2):
        b, o = res[k], res[k + 1]
        row = [1.0 - o[1] / b[1], 1.0 - o[2] / b[2], 1.0 - o[3] / b[3]]
        for name, v in zip(cuts, row, strict=True):
            cuts[name].append(v)
        print(f"{b[0]:18s} " + " ".join(f"{v:8.2f}" for v in row))
    print(
        "median             "
        + " ".join(f"{float(np.median(v)):8.2f}" for v in cuts.values())
        + "   (target >= 0.60 in every case)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
