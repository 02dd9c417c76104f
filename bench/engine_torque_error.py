"""How much does the ECU rely on the engine's torque report? The figures docs/ecu.md quotes.

The observers turn EEC1's actual engine torque (SPN 513, percent of the reference
torque) into shaft torque and twist; the controllers read it and the driver's demand
(SPN 512) for their capacities and their crossing trigger. A real engine's report is
its own torque model's, not a measurement: the fuel map is a few percent off (a gain)
and its friction model a percent or two of the reference torque off (an offset). This
study runs the 12 acceptance manoeuvres of ``hil bench --quick`` with both reported
torques wrong the same way, ``reported = gain x true + offset`` (the engine's torque
model is off, so its demand and its actual torque agree with each other, not with the
crank), on the observer ECU and on the baseline alike. Every run hands the ECU the
torques as EEC1 carries them: the actual torque in 0.125 % steps (SPN 513 + SPN 4154,
3 Nm), the demand in 1 % steps; one row runs an engine without SPN 4154, whose actual
torque comes in 1 % steps (24 Nm). Three more rows put the error on the other figure
the ECU is told rather than measures: the vehicle mass estimate
(a CVW-style signal) 20 % low or high, or not sent (the ECU then takes its nominal
40 t, which the 15 t truck is not). It prints per error:

* the cut and t90 of the observer against the baseline under the same error;
* the position observer's RMS error over the crossings and its contact delay;
* the runs in which an observer went invalid (the ECU then crossed on its fallback);
* what the ECU learns driving ``load_reversals`` under the same error: the shaft
  compliance λ and the engine inertia scale it would store for its next drive.

    .venv/bin/python bench/engine_torque_error.py [--json]
    .venv/bin/python bench/engine_torque_error.py --gap-samples [--json]

About 35 s on 2 cores. Deterministic: the same arguments print the same figures.
``--json`` prints one JSON object as the last line: {error label: {``gain``,
``offset_nm``, ``mass_factor`` (None: not sent), ``torque_resolution_pct`` (the actual
torque's step on EEC1: 0.125 with SPN 4154, 1 without), ``cut_median``, ``cut_worst``,
``t90_ratio_worst``, ``rms_fraction_worst``, ``rms_fraction_median``,
``contact_delay_cycles_worst`` (None: a contact never flagged within 0.2 s, printed
"missed"), ``invalid_runs``, ``learned_compliance_scale``,
``learned_engine_inertia_scale``, ``worst_rms_case``}}.

``--gap-samples`` (about 8 s): instead, how well the gaps could teach the ECU an
offset. With the torques -24, 0 and +24 Nm off, the torque balance b = T̄ - losses - J·a
of every cycle the ECU flags as in the gap while the truck's clutch is locked, over
``load_reversals`` and over the 12 manoeuvres, and the same balance from the truck's
own engine torque and speed (no offset, no sensor: the balance's own error);
``--json``: {set and offset: {``n``, ``mean``, ``std``, ``std_of_mean``,
``truth_mean``, ``truth_std``}} (Nm).
"""

from __future__ import annotations

import argparse
import json

from dbc.arguments import whole_number
from hil.bench.torque_report import ERRORS, gap_samples, study

#: --workers: as hil bench's (1-64 processes; 0 made ProcessPoolExecutor raise)
WORKERS = whole_number(1, 64)


def _cycles(delay: float | None) -> str:
    return "missed" if delay is None else f"{delay:5.1f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--errors", nargs="+", choices=list(ERRORS), default=list(ERRORS))
    ap.add_argument("--workers", type=WORKERS, default=2, help="worker processes, 1-64")
    ap.add_argument("--json", action="store_true", help="one JSON object as the last line")
    ap.add_argument(
        "--gap-samples",
        action="store_true",
        help="instead: how well the locked-clutch gaps could teach the ECU an offset",
    )
    args = ap.parse_args(argv)
    if args.gap_samples:
        samples = gap_samples(args.workers)
        print("locked-clutch gap cycles: b = mean torque - losses - J a, per cycle (Nm)")
        for name, r in samples.items():
            print(
                f"  {name:40s} n {r['n']:4.0f}  mean {r['mean']:6.1f}  std {r['std']:5.1f}"
                f"  std of the mean {r['std_of_mean']:5.1f}  | truck's torque and speed:"
                f" mean {r['truth_mean']:6.1f} std {r['truth_std']:5.1f}"
            )
        if args.json:
            print(json.dumps(samples, allow_nan=False))
        return 0
    out = study(args.errors, args.workers)
    print(
        "reported engine torque (EEC1 actual and demand) = gain x true + offset, or the mass"
        " estimate x a factor or not sent; 12 acceptance manoeuvres, observer and baseline"
        " under the same error"
    )
    print(
        f"{'error':18s} {'cut median':>10s} {'worst':>6s} {'t90':>6s} {'RMS worst':>9s}"
        f" {'median':>6s} {'delay':>5s} {'invalid':>7s} {'learned λ':>9s} {'J_e':>6s}  worst case"
    )
    for e, r in out.items():
        print(
            f"{e:18s} {r['cut_median']:10.1%} {r['cut_worst']:6.1%} {r['t90_ratio_worst']:5.2f}x"
            f" {r['rms_fraction_worst']:9.1%} {r['rms_fraction_median']:6.1%}"
            f" {_cycles(r['contact_delay_cycles_worst'])} {r['invalid_runs']:7d}"
            f" {r['learned_compliance_scale']:9.4f} {r['learned_engine_inertia_scale']:6.3f}"
            f"  {r['worst_rms_case']}"
        )
    if args.json:
        print(json.dumps(out, allow_nan=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
