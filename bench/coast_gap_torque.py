"""The coast gap torque's sweep: what the request in a tip-out's gap buys and costs.

In a tip-out's gap the observer's crossing law asks for at most
``observer_controller.coast_gap_torque_nm``, unless the clutch slips against the
crossing (docs/ecu.md, "Coast gap torque"). This runs the twelve acceptance cases of
``hil bench --quick`` (observer and baseline, seed 0) with that value set to each of
``--values`` and prints, per value, the gear 13 tip-outs' cut and t90 against the
baseline (40 t and 15 t) and the whole matrix's cut median and t90 worst. The value
``150`` (the law's cap, ``max_crossing_torque_nm``) is the law without the gap cap: the
request before the change.

    .venv/bin/python bench/coast_gap_torque.py [--values 2 5 8 10 12 15 20 25 150] [--json]

About 1 min on 2 cores. docs/ecu.md ("Coast gap torque") quotes its table. ``--json``
prints one JSON object as the last line: ``{"rows": [{"coast_gap_torque_nm",
"cut_median", "t90_ratio_max", "cases": {label: {"cut", "t90_ratio"}}}]}`` (cuts as
fractions, t90 as observer / baseline).
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from typing import Any

import numpy as np

DEFAULT_VALUES = (2.0, 5.0, 8.0, 10.0, 12.0, 15.0, 20.0, 25.0, 150.0)
SHOWN = ("tip_out g13 40t", "tip_out g13 15t")


def _run(job: tuple[float | None, int]) -> tuple[float | None, str, float, float]:
    """(value, case label, p-p torque, t90) of one acceptance case; value None: the baseline."""
    from ecu.params import load_params
    from hil.closed_loop import acceptance_cases, run_closed_loop
    from hil.metrics import manoeuvre_metrics

    value, index = job
    case = acceptance_cases(quick=True)[index]
    params = load_params()
    controller = "baseline" if value is None else "observer"
    if value is not None:
        law = replace(params.observer_controller, coast_gap_torque_nm=value)
        params = replace(params, observer_controller=law)
    run = run_closed_loop(case.scenario, controller, params=params, truck=case.truck)  # type: ignore[arg-type]
    m = manoeuvre_metrics(run)
    return value, case.label, m.pp_torque_nm, m.t90_s


def sweep(values: tuple[float, ...], labels: tuple[str, ...] | None = None) -> list[dict[str, Any]]:
    """One row per value: the observer's cut and t90 ratio against the baseline, per case
    (``labels``: only those acceptance cases; None: all twelve) and over them."""
    from hil.closed_loop import acceptance_cases

    cases = acceptance_cases(quick=True)
    known = [c.label for c in cases]
    unknown = sorted(set(labels or ()) - set(known))
    if unknown:
        raise ValueError(f"unknown acceptance case {unknown[0]!r} (known: {', '.join(known)})")
    if any(not 0.0 < v <= 150.0 for v in values):
        raise ValueError(f"coast gap torques must be within (0, 150] Nm, got {list(values)}")
    picked = [i for i, c in enumerate(cases) if labels is None or c.label in labels]
    jobs: list[tuple[float | None, int]] = [(None, i) for i in picked]
    jobs += [(v, i) for v in values for i in picked]
    with ProcessPoolExecutor(2) as ex:
        res = list(ex.map(_run, jobs))
    base = {label: (pp, t90) for value, label, pp, t90 in res if value is None}
    rows = []
    for v in values:
        per = {
            label: {"cut": 1.0 - pp / base[label][0], "t90_ratio": t90 / base[label][1]}
            for value, label, pp, t90 in res
            if value == v
        }
        rows.append(
            {
                "coast_gap_torque_nm": v,
                "cut_median": float(np.median([c["cut"] for c in per.values()])),
                "t90_ratio_max": max(c["t90_ratio"] for c in per.values()),
                "cases": per,
            }
        )
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--values", type=float, nargs="+", default=list(DEFAULT_VALUES))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    try:
        rows = sweep(tuple(args.values))
    except ValueError as e:
        ap.error(str(e))
    head = " | ".join(f"{label}: cut / t90" for label in SHOWN)
    print(f"gap torque | {head} | matrix: cut median / t90 worst")
    for r in rows:
        cells = " | ".join(
            f"{100 * r['cases'][k]['cut']:.0f} % / {r['cases'][k]['t90_ratio']:.2f}x" for k in SHOWN
        )
        print(
            f"{r['coast_gap_torque_nm']:6.0f} Nm | {cells} | "
            f"{100 * r['cut_median']:.1f} % / {r['t90_ratio_max']:.2f}x"
        )
    if args.json:
        print(json.dumps({"rows": rows}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
