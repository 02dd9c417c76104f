"""Would faster hardware close the cut? The figures docs/ecu.md quotes ("Why the cut ...").

The cut target (observer p-p post-contact drive-shaft torque >= 60 % below the
baseline's, t90 <= 1.10x) is missed with today's hardware: a 10 ms ECU cycle (frames
and sensors at the same period) and a clutch actuator of 10 ms dead time plus a 30 ms
first-order lag. This study runs the 12 acceptance manoeuvres of ``hil bench --quick``
on faster hardware, the truck's and the ECU's sides changed together:

* the ECU period and the sensors' sample period (``[ecu] period_s``,
  ``sensors.sample_period_s``);
* the actuator's dead time and lag, in the truck (``clutch.actuator_*``) and in the
  ECU's actuator model (``driveline.clutch_*``).

The baseline is recalibrated on each hardware with its own procedure
(:func:`hil.closed_loop.calibrate_baseline` on the default 40 t truck), as a
production team would. The observer controller keeps today's calibration (its gains,
hand-back rate and shape, the observers' per-cycle noises, the supervisor's cycle
counts): the question is what the hardware alone buys.

    .venv/bin/python bench/faster_hardware.py
    .venv/bin/python bench/faster_hardware.py --variants today actuator_5+15

About 15 s a variant on 2 cores. Deterministic: the same arguments print the same
figures.
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from dbc.arguments import whole_number

#: --workers: as hil bench's (1-64 processes; 0 made ProcessPoolExecutor raise)
WORKERS = whole_number(1, 64)

if TYPE_CHECKING:
    from ecu.params import EcuParams
    from plant_sim.params import TruckParams

#: name -> (ECU and sensor period, actuator dead time, actuator lag), s
HARDWARE: dict[str, tuple[float, float, float]] = {
    "today": (0.010, 0.010, 0.030),
    "ecu_5ms": (0.005, 0.010, 0.030),
    "actuator_5+15": (0.010, 0.005, 0.015),
    "ecu_5ms_actuator_5+15": (0.005, 0.005, 0.015),
    "ecu_2ms_actuator_2+5": (0.002, 0.002, 0.005),
}
CUT_TARGET = 0.60
T90_LIMIT = 1.10


def hardware(name: str, truck_name: str = "default_40t") -> tuple[TruckParams, EcuParams]:
    """(truck, ECU params) of a hardware variant: both sides of the bus changed together."""
    from ecu.params import load_params
    from plant_sim.params import load_truck

    period, dead, lag = HARDWARE[name]
    truck = load_truck(truck_name)
    truck = replace(
        truck,
        clutch=replace(truck.clutch, actuator_dead_time_s=dead, actuator_lag_s=lag),
        sensors=replace(truck.sensors, sample_period_s=period),
    )
    p = load_params()
    p = replace(
        p,
        period_s=period,
        driveline=replace(p.driveline, clutch_actuator_lag_s=lag, clutch_dead_time_s=dead),
    )
    return truck, p


def _calibrate(name: str) -> tuple[float, float]:
    from hil.closed_loop import calibrate_baseline

    truck, p = hardware(name)
    return calibrate_baseline(p, truck)


def _run(job: tuple[str, str, str, tuple[float, float]]) -> tuple[float, float, float]:
    """(p-p Nm, t90 s, position RMS / gap) of one manoeuvre on one hardware."""
    from hil.closed_loop import acceptance_case, run_closed_loop
    from hil.metrics import manoeuvre_metrics

    label, name, controller, (slow_in, slow_out) = job
    case = acceptance_case(label)
    truck_name = "default_40t" if label.endswith("40t") else "light_15t"
    truck, p = hardware(name, truck_name)
    baseline = replace(p.baseline, tip_in_slow_time_s=slow_in, tip_out_slow_time_s=slow_out)
    p = replace(p, baseline=baseline)
    run = run_closed_loop(case.scenario, controller, params=p, truck=truck)  # type: ignore[arg-type]
    m = manoeuvre_metrics(run)
    return m.pp_torque_nm, m.t90_s, m.position_rms_fraction


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--variants", nargs="+", choices=list(HARDWARE), default=list(HARDWARE))
    ap.add_argument("--workers", type=WORKERS, default=2, help="worker processes, 1-64")
    args = ap.parse_args(argv)

    from hil.closed_loop import acceptance_cases

    labels = [c.label for c in acceptance_cases(quick=True)]
    with ProcessPoolExecutor(args.workers) as ex:
        slow = dict(zip(args.variants, ex.map(_calibrate, args.variants), strict=True))
        jobs = [
            (label, name, ctl, slow[name])
            for name in args.variants
            for label in labels
            for ctl in ("baseline", "observer")
        ]
        res = dict(zip(((j[0], j[1], j[2]) for j in jobs), ex.map(_run, jobs), strict=True))
    for name in args.variants:
        period, dead, lag = HARDWARE[name]
        slow_in, slow_out = slow[name]
        print(
            f"{name}: ECU and sensors {period * 1e3:g} ms, actuator {dead * 1e3:g} ms dead time"
            f" + {lag * 1e3:g} ms lag; baseline slow times {slow_in * 1e3:.0f} / "
            f"{slow_out * 1e3:.0f} ms (tip-in / tip-out)"
        )
        cuts, ratios, both = [], [], 0
        for label in labels:
            b_pp, b_t90, _ = res[(label, name, "baseline")]
            o_pp, o_t90, o_rms = res[(label, name, "observer")]
            cut, ratio = 1.0 - o_pp / b_pp, o_t90 / b_t90
            cuts.append(cut)
            ratios.append(ratio)
            ok = cut >= CUT_TARGET and ratio <= T90_LIMIT
            both += ok
            print(
                f"  {label:16s} cut {cut:6.1%}  t90 {ratio:4.2f}x  position RMS {o_rms:5.1%}"
                f"  (p-p baseline {b_pp:6.0f}, observer {o_pp:6.0f} Nm){'  both' if ok else ''}"
            )
        print(
            f"  cut median {np.median(cuts):.1%}, worst {min(cuts):.1%}; t90 worst"
            f" {max(ratios):.2f}x; both targets in {both} of {len(labels)}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
