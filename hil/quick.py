"""`hil bench --quick` (registered by hil/bench/command.py): the ECU core's closed-loop
acceptance scenarios, in process.

Runs the controller matrix of :func:`hil.closed_loop.acceptance_cases`
(tip-in and tip-out, gears 4/10/13, 40 t and 15 t) with the baseline, the
observer controller, the oracle, and the observer with its size estimate
deliberately 30 % low and 30 % high; then the observer acceptance runs
(position observer with ±10 % stiffness/inertia mismatch; size observer on
``load_reversals`` and ``wear_step``). Prints the comparison table and the
acceptance figures.

``--json`` prints one JSON object as the last line with the keys:

* ``cases``: list of per-manoeuvre objects ``{"case", "baseline", "observer",
  "oracle", "observer_size_-30%", "observer_size_+30%"}``, each controller an
  object of :class:`hil.metrics.ManoeuvreMetrics` fields (SI units as named);
* ``summary``: ``pp_reduction_min`` / ``pp_reduction_median`` (observer vs
  baseline, fraction), ``t90_ratio_max`` (observer / baseline),
  ``size_error_beats_baseline`` (every ±30 % run below the baseline's
  p-p), ``oracle_gap_max`` (observer p-p / oracle p-p - 1);
* ``position_observer``: per mismatch variant, worst and median RMS fraction
  of the whole gap (``rms_fraction_worst``, ``rms_fraction_median``) and worst
  contact delay in ECU cycles (``contact_delay_cycles_worst``). The
  ``stiffness_±10%_adapted`` variants start the mismatched ECU from the shaft
  compliance it learned on ``load_reversals`` (``stored_compliance_scale``, λ =
  true twist / nominal model twist), as a stored adaptation value; the
  ``inertia_±10%_adapted`` ones from the engine inertia it learned there
  (``stored_engine_inertia_scale``, J_e / the ECU's nominal J_e; only the engine's
  inertia is learned, the gearbox's stay 10 % off); the ``_bank`` variants are the
  cold ECUs with the model bank on (``position_observer.model_bank``, off by default:
  ecu.model_bank, docs/ecu.md "Model bank");
* ``size_observer``: errors after 5 reversals, and reversals needed after the
  +30 % wear step to be back within 5 %;
* ``wall_s``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from typing import Any

import numpy as np

from ecu.params import EcuParams
from hil.closed_loop import ECU_VARIANTS, acceptance_cases, ecu_variant, run_closed_loop
from hil.metrics import (
    contacts,
    finite_or_none,
    jsonable,
    manoeuvre_metrics,
    observer_errors,
    size_errors_after_reversals,
)

CONTROLLER_RUNS: tuple[tuple[str, str, float], ...] = (
    ("baseline", "baseline", 1.0),
    ("observer", "observer", 1.0),
    ("oracle", "oracle", 1.0),
    ("observer_size_-30%", "observer", 0.7),
    ("observer_size_+30%", "observer", 1.3),
)
SIZE_TOLERANCE = 0.05


def _f3(v: float | None) -> str:
    """Three decimals, or "–" for a figure that is not finite (None in the JSON)."""
    return "–" if v is None else f"{v:.3f}"


def controller_table() -> list[dict[str, Any]]:
    rows = []
    for case in acceptance_cases(quick=True):
        row: dict[str, Any] = {"case": case.label}
        for key, ctl, scale in CONTROLLER_RUNS:
            run = run_closed_loop(case.scenario, ctl, truck=case.truck, size_scale=scale)  # type: ignore[arg-type]
            row[key] = manoeuvre_metrics(run).as_dict()
        rows.append(row)
    return rows


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    red = [1.0 - r["observer"]["pp_torque_nm"] / r["baseline"]["pp_torque_nm"] for r in rows]
    t90 = [r["observer"]["t90_s"] / r["baseline"]["t90_s"] for r in rows]
    gap = [r["observer"]["pp_torque_nm"] / r["oracle"]["pp_torque_nm"] - 1.0 for r in rows]
    beats = all(
        r[k]["pp_torque_nm"] < r["baseline"]["pp_torque_nm"]
        for r in rows
        for k in ("observer_size_-30%", "observer_size_+30%")
    )
    return {
        "pp_reduction_min": float(np.min(red)),
        "pp_reduction_median": float(np.median(red)),
        "t90_ratio_max": float(np.max(t90)),
        "size_error_beats_baseline": beats,
        "oracle_gap_max": float(np.max(gap)),
    }


def position_observer_figures() -> dict[str, dict[str, float | None]]:
    """Worst RMS / contact delay over the tip-in/tip-out matrix, nominal and mismatched ECU;
    the mismatched ones again started from what they learned on ``load_reversals`` (the
    shaft compliance or the engine inertia, as a stored adaptation value)."""
    names = [*ECU_VARIANTS, *(f"{v}_adapted" for v in ECU_VARIANTS[1:3])]
    names += [f"{v}_adapted" for v in ECU_VARIANTS[3:]]
    names += [f"{v}_bank" for v in ECU_VARIANTS]  # the model bank on (off by default)
    return position_figures(names)


def position_figures(
    names: list[str], base: EcuParams | None = None
) -> dict[str, dict[str, float | None]]:
    """Worst / median RMS fraction and worst contact delay over the tip-in/tip-out matrix
    for each ECU variant in ``names`` (:func:`hil.closed_loop.ecu_variant`, from ``base``
    or the bundled calibration)."""
    out: dict[str, dict[str, float | None]] = {}
    cases = acceptance_cases(quick=True)
    for name in names:
        params, learned = ecu_variant(name, base)
        rms, delay = [], []
        for case in cases:
            r, dly = observer_errors(
                run_closed_loop(case.scenario, "observer", params=params, truck=case.truck)
            )
            rms.append(r)
            delay.append(dly)
        out[name] = {
            "rms_fraction_worst": finite_or_none(float(np.nanmax(rms))),
            "rms_fraction_median": finite_or_none(float(np.nanmedian(rms))),
            "contact_delay_cycles_worst": finite_or_none(float(np.max(delay))),
        }
        if learned is not None:
            key = "stored_engine_inertia_scale" if "inertia" in name else "stored_compliance_scale"
            out[name][key] = learned
    return out


def size_observer_figures() -> dict[str, Any]:
    from plant_sim.scenario import load_scenario

    rev = run_closed_loop(load_scenario("load_reversals"), "observer")
    errs = size_errors_after_reversals(rev)
    wear_sc = load_scenario("wear_step")
    wear = run_closed_loop(wear_sc, "observer")
    t_step = next(ev.t_s for ev in wear_sc.events if ev.fd_half_gap_rad is not None)
    e = wear.ecu
    needed: float = math.inf
    n = 0
    for t_c, _, _ in contacts(wear):
        if t_c <= t_step:
            continue
        n += 1
        k = int(np.searchsorted(e["ecu_t_s"], t_c + 0.4))
        if k >= len(e["ecu_t_s"]):
            break
        est, true = e["ecu_half_gap_estimate_rad"][k], e["true_half_gap_rad"][k]
        if abs(est - true) <= SIZE_TOLERANCE * true:
            needed = float(n)
            break
    return {
        "error_after_5_reversals": finite_or_none(errs[4]) if len(errs) >= 5 else None,
        "errors_per_contact": [round(x, 4) for x in errs],
        "contacts_to_reconverge_after_wear_step": finite_or_none(needed),
    }


def compare() -> dict[str, Any]:
    t0 = time.perf_counter()
    rows = controller_table()
    return {
        "cases": rows,
        "summary": summarise(rows),
        "position_observer": position_observer_figures(),
        "size_observer": size_observer_figures(),
        "wall_s": round(time.perf_counter() - t0, 1),
    }


def print_table(result: dict[str, Any]) -> None:
    pp_head = "pp torque Nm (b/obs/orc/-30%/+30%)"
    head = f"{'case':18s} {pp_head:>44s}  {'red':>5s}  {'t90 s (b/obs/orc)':>20s}"
    print(head)
    for r in result["cases"]:
        pp = [r[k]["pp_torque_nm"] for k, _, _ in CONTROLLER_RUNS]
        t90 = [r[k]["t90_s"] for k in ("baseline", "observer", "oracle")]
        red = 1.0 - pp[1] / pp[0]
        print(
            f"{r['case']:18s} {' '.join(f'{v:8.0f}' for v in pp):>44s}  {red:5.2f}  "
            f"{' '.join(f'{v:6.3f}' for v in t90):>20s}"
        )
    s = result["summary"]
    print(
        f"p-p reduction min {s['pp_reduction_min']:.2f} median {s['pp_reduction_median']:.2f} "
        f"(target >= 0.60); t90 ratio max {s['t90_ratio_max']:.2f} (target <= 1.10); "
        f"size ±30 % beats baseline: {s['size_error_beats_baseline']}; "
        f"observer vs oracle p-p max +{s['oracle_gap_max']:.0%} (target <= 25 %)"
    )
    for name, v in result["position_observer"].items():
        delay = v["contact_delay_cycles_worst"]
        delay_text = "a true contact never flagged" if delay is None else f"{delay:.1f} cycles"
        stored = v.get("stored_compliance_scale")
        stored_text = "" if stored is None else f" (stored λ {stored:.3f})"
        stored_j = v.get("stored_engine_inertia_scale")
        if stored_j is not None:
            stored_text = f" (stored J_e x {stored_j:.3f})"
        print(
            f"position observer {name:24s}: RMS worst {_f3(v['rms_fraction_worst'])} median "
            f"{_f3(v['rms_fraction_median'])} of the gap (target <= 0.10), contact delay worst "
            f"{delay_text} (target <= 1){stored_text}"
        )
    so = result["size_observer"]
    print(
        f"size observer: error after 5 reversals {_f3(so['error_after_5_reversals'])} "
        "(target <= 0.05); "
        f"contacts to reconverge after +30 % step {so['contacts_to_reconverge_after_wear_step']} "
        "(target <= 10 reversals)"
    )
    print(f"wall time {result['wall_s']} s")


def run(args: argparse.Namespace) -> int:
    result = compare()
    print_table(result)
    if getattr(args, "json", False):
        # a contact never flagged is inf, a figure not computable NaN: neither is JSON
        print(json.dumps(jsonable(result), allow_nan=False, default=lambda v: None))
    return 0
