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
    .venv/bin/python bench/coast_gap_torque.py --trace "tip_out g13 40t" --value 150 \
        --from-s 1.0 --to-s 1.21
    .venv/bin/python bench/coast_gap_torque.py --timeouts

About 1 min on 2 cores. docs/ecu.md ("Coast gap torque") quotes its table. ``--json``
prints one JSON object as the last line: ``{"rows": [{"coast_gap_torque_nm",
"cut_median", "t90_ratio_max", "cases": {label: {"cut", "t90_ratio"}}}]}`` (cuts as
fractions, t90 as observer / baseline).

``--trace CASE`` prints that acceptance case's observer run every 5 ms instead, with the
gap torque at ``--value``: the truck's demand, engine torque, clutch capacity and torque,
clutch / gearbox / final-drive modes (+1 drive contact or engine faster, 0 gap or stuck,
-1 coast), the final-drive and gearbox gap positions (mrad), the ECU's phase and
request, engine and input-shaft speeds (rad/s). ``--timeouts`` runs the bench suite's
observer and oracle cases (about 30 s) and counts those with a cycle flagged
``CROSSING_TIMEOUT``.
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from ecu.params import EcuParams

DEFAULT_VALUES = (2.0, 5.0, 8.0, 10.0, 12.0, 15.0, 20.0, 25.0, 150.0)
SHOWN = ("tip_out g13 40t", "tip_out g13 15t")
_TRACED = (
    "demand_nm", "engine_torque_nm", "clutch_capacity_nm", "clutch_torque_nm", "clutch_mode",
    "gb_mode", "fd_mode", "fd_gap_position_rad", "gb_gap_position_rad", "engine_speed_rad_s",
    "input_shaft_speed_rad_s",
)  # fmt: skip


def _params(value: float | None) -> EcuParams:
    """The ECU's calibration with the coast gap torque at ``value`` (None: as it is)."""
    from ecu.params import load_params

    params = load_params()
    if value is None:
        return params
    law = replace(params.observer_controller, coast_gap_torque_nm=value)
    return replace(params, observer_controller=law)


def _run(job: tuple[float | None, int]) -> tuple[float | None, str, float, float]:
    """(value, case label, p-p torque, t90) of one acceptance case; value None: the baseline."""
    from hil.closed_loop import acceptance_cases, run_closed_loop
    from hil.metrics import manoeuvre_metrics

    value, index = job
    case = acceptance_cases(quick=True)[index]
    controller = "baseline" if value is None else "observer"
    run = run_closed_loop(case.scenario, controller, params=_params(value), truck=case.truck)  # type: ignore[arg-type]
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


def trace_lines(label: str, value: float, t0: float, t1: float) -> list[str]:
    """The observer run of acceptance case ``label`` with the gap torque at ``value``, one
    line every 5 ms from ``t0`` to ``t1`` s (the columns of ``--trace``)."""
    from hil.closed_loop import acceptance_case, run_closed_loop

    if not 0.0 < value <= 150.0:  # as the sweep's values
        raise ValueError(f"--value: a coast gap torque must be within (0, 150] Nm, got {value:g}")
    case = acceptance_case(label)
    run = run_closed_loop(case.scenario, "observer", params=_params(value), truck=case.truck)
    tr, e = run.trace, run.ecu
    t = tr["t_s"]
    lines = []
    for k in np.flatnonzero((t >= t0 - 1e-9) & (t <= t1 + 1e-9)):
        if round(t[k] * 1000.0) % 5:
            continue
        # the ECU cycle whose request the truck's clutch is following at t[k]
        j = max(0, min(int(np.searchsorted(e["ecu_t_s"], t[k] + 1e-9)) - 1, len(e["ecu_t_s"]) - 1))
        v = {name: float(tr[name][k]) for name in _TRACED}
        lines.append(
            f"{t[k]:.3f} s  demand {v['demand_nm']:7.1f}  T_e {v['engine_torque_nm']:7.1f}  "
            f"capacity {v['clutch_capacity_nm']:7.1f}  T_c {v['clutch_torque_nm']:7.1f}  "
            f"modes {v['clutch_mode']:+.0f} {v['gb_mode']:+.0f} {v['fd_mode']:+.0f}  "
            f"fd {1e3 * v['fd_gap_position_rad']:6.2f}  gb {1e3 * v['gb_gap_position_rad']:6.2f}  "
            f"phase {e['ecu_phase'][j]:.0f}  request {e['ecu_request_nm'][j]:7.1f}  "
            f"w_e {v['engine_speed_rad_s']:.2f}  w_in {v['input_shaft_speed_rad_s']:.2f}"
        )
    return lines


def _timeouts(index: int) -> tuple[str, int]:
    from ecu.signals import Fault
    from hil.bench.runner import simulate
    from hil.bench.suite import full_suite

    case = full_suite()[index]
    faults = simulate(case).ecu["ecu_faults"].astype(int)
    return case.key, int(np.count_nonzero(faults & Fault.CROSSING_TIMEOUT.value))


def crossing_timeouts() -> list[tuple[str, int]]:
    """(case key, cycles flagged CROSSING_TIMEOUT) for the bench suite's observer and
    oracle cases."""
    from hil.bench.suite import full_suite

    picked = [i for i, c in enumerate(full_suite()) if c.controller in ("observer", "oracle")]
    with ProcessPoolExecutor(2) as ex:
        return list(ex.map(_timeouts, picked))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--values", type=float, nargs="+", default=list(DEFAULT_VALUES))
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--trace", metavar="CASE", help="print one acceptance case's run instead")
    ap.add_argument("--value", type=float, default=10.0, help="the gap torque for --trace")
    ap.add_argument("--from-s", type=float, default=1.0)
    ap.add_argument("--to-s", type=float, default=1.25)
    ap.add_argument("--timeouts", action="store_true", help="count crossing timeouts instead")
    args = ap.parse_args(argv)
    if args.timeouts:
        res = crossing_timeouts()
        hit = [key for key, n in res if n]
        print(f"{len(res)} observer and oracle runs, {len(hit)} with a crossing timeout")
        for key in hit:
            print(f"  {key}")
        return 0
    try:
        if args.trace is not None and not args.from_s <= args.to_s:
            raise ValueError(
                f"--from-s must not be after --to-s, got {args.from_s:g} > {args.to_s:g}"
            )
        if args.trace is not None:
            print("\n".join(trace_lines(args.trace, args.value, args.from_s, args.to_s)))
            return 0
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
