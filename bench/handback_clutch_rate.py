"""The drive hand-back's rate at the clutch: what the cap buys, and the cut against the
tip-in's size.

The observer's ramp hand-back rises at ``observer_controller.handback_rate_wheel_nm_per_s``
of drive-shaft torque, and on the drive side at most
``observer_controller.handback_rate_clutch_nm_per_s`` at the clutch (docs/ecu.md,
"Hand-back rate at the clutch"). Two reports, observer against baseline, seed 0, in
process:

* ``rates``: ``hil bench --quick``'s twelve acceptance cases with the clutch cap at each
  of ``--rates`` (``off``: no cap, the law before it): the cut median and worst, the t90
  ratio worst, and every case's cut / t90 ratio;
* ``levels``: the twelve cases with the tip-in's demand (or the tip-out's drive torque)
  set to each of ``--levels`` Nm, the cap off and at the calibration: the cut / t90 ratio
  per case and level, the baseline's p-p (kN·m), and the median cut per level.

    .venv/bin/python bench/handback_clutch_rate.py rates [--rates off 6000 8000 10000 12000 15000]
    .venv/bin/python bench/handback_clutch_rate.py levels [--levels 1000 1250 1500 1750 2000 2250]

About 30 s (rates) and 40 s (levels) on 2 cores. ``--json`` prints one JSON object as the
last line: ``{"report", "rows": [{"clutch_rate_nm_per_s" (null: off), "level_nm" (null:
the case's own), "cut_median", "cut_worst", "t90_ratio_max", "cases": {label: {"cut",
"t90_ratio", "baseline_pp_nm"}}}]}`` (cuts as fractions).
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from typing import Any

import numpy as np

OFF = 1.0e9  # a cap that never binds: the wheel rate alone
DEFAULT_RATES = ("off", "6000", "8000", "10000", "12000", "15000")
DEFAULT_LEVELS = (1000.0, 1250.0, 1500.0, 1750.0, 2000.0, 2250.0)


def _rate(text: str) -> float:
    value = OFF if text == "off" else float(text)
    if not 0.0 < value <= OFF:
        raise argparse.ArgumentTypeError(f"a clutch rate must be > 0 Nm/s or 'off', got {text!r}")
    return value


def _run(
    job: tuple[int, float | None, float | None],
) -> tuple[int, float | None, float | None, float, float]:
    """(case index, clutch rate, level, p-p, t90); clutch rate None: the baseline."""
    from ecu.params import load_params
    from hil.closed_loop import acceptance_cases, run_closed_loop
    from hil.metrics import manoeuvre_metrics
    from plant_sim.scenario import Timeline

    index, rate, level = job
    case = acceptance_cases(quick=True)[index]
    sc = case.scenario
    if level is not None:
        ts, vs = sc.demand.times_s, sc.demand.values
        values = (vs[0], vs[1], level) if vs[0] < 0.0 else (level, level, vs[2])
        sc = replace(sc, demand=Timeline(ts, values))
    params = load_params()
    if rate is not None:
        law = replace(params.observer_controller, handback_rate_clutch_nm_per_s=rate)
        params = replace(params, observer_controller=law)
    controller = "baseline" if rate is None else "observer"
    run = run_closed_loop(sc, controller, params=params, truck=case.truck)  # type: ignore[arg-type]
    m = manoeuvre_metrics(run)
    return index, rate, level, m.pp_torque_nm, m.t90_s


def sweep(
    rates: list[float], levels: list[float | None], labels: tuple[str, ...] | None = None
) -> list[dict[str, Any]]:
    """One row per (clutch rate, level): the cut and t90 ratio against the baseline, per
    case (``labels``: only those acceptance cases; None: all twelve) and over them."""
    from hil.closed_loop import acceptance_cases

    known = [c.label for c in acceptance_cases(quick=True)]
    unknown = sorted(set(labels or ()) - set(known))
    if unknown:
        raise ValueError(f"unknown acceptance case {unknown[0]!r} (known: {', '.join(known)})")
    if any(not 0.0 < r <= OFF for r in rates):
        raise ValueError(f"clutch rates must be > 0 Nm/s, got {rates}")
    if any(lv is not None and not 0.0 < lv <= 3000.0 for lv in levels):
        raise ValueError(f"levels must be within (0, 3000] Nm, got {levels}")
    picked = [i for i, label in enumerate(known) if labels is None or label in labels]
    jobs = [(i, r, lv) for lv in levels for r in (None, *rates) for i in picked]
    with ProcessPoolExecutor(2) as ex:
        res = {(i, r, lv): (pp, t90) for i, r, lv, pp, t90 in ex.map(_run, jobs)}
    rows = []
    for lv in levels:
        for r in rates:
            cases = {}
            for i in picked:
                label = known[i]
                (pp, t90), (b_pp, b_t90) = res[(i, r, lv)], res[(i, None, lv)]
                cases[label] = {
                    "cut": 1.0 - pp / b_pp,
                    "t90_ratio": t90 / b_t90,
                    "baseline_pp_nm": b_pp,
                }
            cuts = [c["cut"] for c in cases.values()]
            rows.append(
                {
                    "clutch_rate_nm_per_s": None if r >= OFF else r,
                    "level_nm": lv,
                    "cut_median": float(np.median(cuts)),
                    "cut_worst": min(cuts),
                    "t90_ratio_max": max(c["t90_ratio"] for c in cases.values()),
                    "cases": cases,
                }
            )
    return rows


def _name(rate: float | None) -> str:
    return "off" if rate is None else f"{rate / 1e3:g} kNm/s"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="report", required=True)
    r = sub.add_parser("rates")
    r.add_argument("--rates", type=_rate, nargs="+", default=[_rate(v) for v in DEFAULT_RATES])
    lv = sub.add_parser("levels")
    lv.add_argument("--levels", type=float, nargs="+", default=list(DEFAULT_LEVELS))
    for p in (r, lv):
        p.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.report == "rates":
        rows = sweep(args.rates, [None])
        print("clutch rate | cut median | worst | t90 worst | per case: cut / t90 ratio")
        for row in rows:
            per = "  ".join(
                f"{k.removeprefix('tip_')} {100 * v['cut']:.0f}/{v['t90_ratio']:.2f}"
                for k, v in row["cases"].items()
            )
            print(
                f"{_name(row['clutch_rate_nm_per_s']):>11s} | {100 * row['cut_median']:5.1f} % | "
                f"{100 * row['cut_worst']:5.1f} % | {row['t90_ratio_max']:.2f}x | {per}"
            )
    else:
        from ecu.params import load_params

        cal = load_params().observer_controller.handback_rate_clutch_nm_per_s
        try:
            rows = sweep([OFF, cal], list(args.levels))
        except ValueError as e:
            ap.error(str(e))
        by = {(row["clutch_rate_nm_per_s"], row["level_nm"]): row for row in rows}
        for rate in (None, cal):
            print(f"clutch rate {_name(rate)}: cut / t90 ratio (baseline p-p kN·m) per level, Nm")
            print("  case            " + "".join(f"{v:>20.0f}" for v in args.levels))
            for label in rows[0]["cases"]:
                cells = "".join(
                    f"   {100 * c['cut']:4.0f} % / {c['t90_ratio']:.2f}x "
                    f"({c['baseline_pp_nm'] / 1e3:4.1f})"
                    for c in (by[(rate, v)]["cases"][label] for v in args.levels)
                )
                print(f"  {label:16s}{cells}")
            print(
                "  median          "
                + "".join(f"{100 * by[(rate, v)]['cut_median']:>18.1f} %" for v in args.levels)
            )
    if args.json:
        print(json.dumps({"report": args.report, "rows": rows}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
