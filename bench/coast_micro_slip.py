"""A clutch held in micro-slip while coasting, measured: the last untested route to the cut.

docs/ecu.md ("Why the cut target is out of reach") lists it: a tip-in from coasting
crosses both gaps 30-60 ms after the demand step, faster than the actuator (10 ms dead
time, 30 ms lag) can take the clutch down, and the locked clutch lets the engine drive
the crossing. A clutch already slipping when the driver steps on it would give the ECU
the crossing from the first cycle. This study runs the twelve acceptance cases of ``hil
bench --quick`` (seed 0) with the observer controller replaced by
:class:`CoastMicroSlip`: while coasting in coast contact (driver demand below zero, no
crossing due) it asks for the capacity that holds the slip (engine minus input shaft,
rad/s at the engine) at ``slip_ref = -S``, the engine S rad/s slower,

    capacity = |T_e| - gain · (slip - slip_ref),   within [min_torque, contact capacity],

and otherwise runs the shipped law, with its crossing cap ``max_crossing_torque_nm`` at
``cap``. In steady coast the engine's drag then comes through the slipping clutch
(|T_e| · S of heat: 150 Nm at 6 rad/s is 0.9 kW while coasting). A configuration is
``S,CAP``; ``0,150`` is the shipped controller.

    .venv/bin/python bench/coast_micro_slip.py [--configs 0,150 3,150 6,150 10,150 6,60 \\
        6,40] [--json]

About 1 min on 2 cores. Per configuration it prints the cut median and worst, the t90
worst (observer / baseline), the position observer's worst crossing RMS (fraction of
the gap), then the cut of each case. ``--json`` prints one JSON object as the last line:
``{"rows": [{"slip_ref_rad_s", "crossing_cap_nm", "cut_median", "cut_min",
"t90_ratio_max", "position_rms_worst", "cases": {label: {"cut", "t90_ratio",
"position_rms"}}}]}`` (cuts and RMS as fractions). The figures are docs/ecu.md's.
Not kept: it moves the gear 13 tip-ins, not the median, and costs the position
observer its engine-speed measurement through the crossing.
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from typing import TYPE_CHECKING, Any
from unittest import mock

import numpy as np

from ecu.controllers import ControlInputs, ObserverController, Phase, contact_capacity_nm
from ecu.params import EcuParams

if TYPE_CHECKING:
    from hil.closed_loop import ClosedLoopRun

DEFAULT_CONFIGS = ("0,150", "3,150", "6,150", "10,150", "6,60", "6,40")
SLIP_GAIN_NMS_PER_RAD = 20.0  # capacity per rad/s of slip error: 5 rad/s bandwidth on J_e


class CoastMicroSlip(ObserverController):
    """The observer controller, with the clutch held at ``slip_ref`` rad/s while coasting
    (``slip_ref`` 0: the shipped controller)."""

    slip_ref_rad_s = 0.0

    def step(self, inp: ControlInputs) -> float:
        p = self.p
        coasting = (
            self.slip_ref_rad_s != 0.0
            and self.phase == Phase.CONTACT
            and self.side < 0
            and inp.contact_side <= 0
            and inp.demand_nm < 0.0
            and self.side * inp.demand_nm >= -p.trigger_demand_nm
        )
        if not coasting:
            return super().step(inp)
        out = abs(inp.engine_torque_nm) - SLIP_GAIN_NMS_PER_RAD * (
            inp.slip_rad_s - self.slip_ref_rad_s
        )
        out = max(p.min_torque_nm, min(out, contact_capacity_nm(p, inp)))
        self._last_nm = out
        return out


def parse_config(text: str) -> tuple[float, float]:
    """``S,CAP`` (the engine S >= 0 rad/s slower than the input shaft; the crossing cap in
    Nm, within [30, 150]) as (slip_ref = -S, cap); a one-line error when malformed."""
    try:
        slower, cap = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"a configuration is SLIP_RAD_S,CAP_NM, got {text!r}") from None
    if not (slower >= 0.0 and 30.0 <= cap <= 150.0):
        raise ValueError(f"slip must be >= 0 rad/s and cap within [30, 150] Nm, got {text!r}")
    return 0.0 - slower, cap  # (not -0.0 for 0)


def _params(cap: float) -> EcuParams:
    from ecu.params import load_params

    params = load_params()
    law = replace(params.observer_controller, max_crossing_torque_nm=cap)
    return replace(params, observer_controller=law)


def study_run(config: tuple[float, float] | None, index: int) -> ClosedLoopRun:
    """Acceptance case ``index`` (of ``hil bench --quick``'s twelve) with the observer
    controller under the configuration (slip_ref, cap); None: the baseline."""
    from hil.closed_loop import acceptance_cases, run_closed_loop

    case = acceptance_cases(quick=True)[index]
    if config is None:
        return run_closed_loop(case.scenario, "baseline", truck=case.truck)
    slip, cap = config
    study = type("Study", (CoastMicroSlip,), {"slip_ref_rad_s": slip})
    with mock.patch("ecu.core.ObserverController", study):
        return run_closed_loop(case.scenario, "observer", params=_params(cap), truck=case.truck)


def run_one(job: tuple[tuple[float, float] | None, int]) -> tuple[str, float, float, float]:
    """(case label, p-p torque, t90, position RMS) of one acceptance case with the
    configuration (slip_ref, cap); None: the baseline."""
    from hil.closed_loop import acceptance_cases
    from hil.metrics import manoeuvre_metrics, observer_errors

    config, index = job
    case = acceptance_cases(quick=True)[index]
    run = study_run(config, index)
    m = manoeuvre_metrics(run)
    return case.label, m.pp_torque_nm, m.t90_s, observer_errors(run)[0]


def sweep(configs: list[tuple[float, float]]) -> list[dict[str, Any]]:
    """One row per configuration: the observer's cut, t90 ratio and position RMS per case."""
    from hil.closed_loop import acceptance_cases

    n = len(acceptance_cases(quick=True))
    jobs: list[tuple[tuple[float, float] | None, int]] = [(None, i) for i in range(n)]
    jobs += [(c, i) for c in configs for i in range(n)]
    with ProcessPoolExecutor(2) as ex:
        res = list(ex.map(run_one, jobs))
    base = {label: (pp, t90) for label, pp, t90, _ in res[:n]}
    rows = []
    for k, (slip, cap) in enumerate(configs):
        per = {
            label: {
                "cut": 1.0 - pp / base[label][0],
                "t90_ratio": t90 / base[label][1],
                "position_rms": rms,
            }
            for label, pp, t90, rms in res[n * (k + 1) : n * (k + 2)]
        }
        cuts = [c["cut"] for c in per.values()]
        rows.append(
            {
                "slip_ref_rad_s": slip,
                "crossing_cap_nm": cap,
                "cut_median": float(np.median(cuts)),
                "cut_min": min(cuts),
                "t90_ratio_max": max(c["t90_ratio"] for c in per.values()),
                "position_rms_worst": max(c["position_rms"] for c in per.values()),
                "cases": per,
            }
        )
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", nargs="+", default=list(DEFAULT_CONFIGS), metavar="SLIP,CAP")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    try:
        configs = [parse_config(c) for c in args.configs]
    except ValueError as exc:
        ap.error(str(exc))
    rows = sweep(configs)
    for r in rows:
        print(
            f"engine {-r['slip_ref_rad_s']:4.1f} rad/s slower  cap {r['crossing_cap_nm']:5.0f} Nm  "
            f"cut median {100 * r['cut_median']:5.1f} %  worst {100 * r['cut_min']:5.1f} %  "
            f"t90 worst {r['t90_ratio_max']:.2f}x  position RMS worst "
            f"{100 * r['position_rms_worst']:5.1f} %"
        )
        print(
            "    " + "  ".join(f"{label} {100 * c['cut']:.0f}" for label, c in r["cases"].items())
        )
    if args.json:
        print(json.dumps({"rows": rows}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
