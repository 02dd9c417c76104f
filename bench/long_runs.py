"""The observers over whole drives: the figures docs/observer-model.md quotes for them.

Two reports on the bundled ``load_reversals`` (10 reversals, 16 s) and
``wear_step`` (22 reversals, final-drive gap +30 % at 15.5 s) scenarios, and one on
the acceptance matrix, observer controller, in process:

* ``seeds``: the size observer's worst and median error (fraction of the true gap)
  after the first reversals have settled (``wear_step``: from 15 s after the step;
  ``load_reversals``: from 7.5 s), per sensor-noise seed;
* ``stiffness``: with the ECU's shafts ``--factors`` x the truck's stiffness, the
  position observer's RMS error over the whole run (fraction of the gap), its worst
  contact delay (ECU cycles), the size error after each reversal (%) and the shaft
  compliance λ the size observer ends with;
* ``matrix``: the twelve acceptance cases (tip-in/out, gears 4/10/13, 40/15 t) over
  sensor-noise seeds 0..``--seeds``-1, per ECU variant (``hil.closed_loop.ECU_VARIANTS``:
  ``nominal``, ``stiffness_+10%``, ``inertia_-10%``, ...; ``_adapted``: started from the
  shaft compliance or engine inertia learned on ``load_reversals``): the position RMS
  per seed (worst over the cases), per case (median over the seeds), and how many runs
  are over 10 % of the gap or flag a contact more than a cycle off; ``_bank``: the cold
  ECU with its model bank on (ecu.model_bank). A single seed's
  worst is one draw of the bouncing gear 4 tip-outs; this says what is systematic.

    .venv/bin/python bench/long_runs.py seeds --seeds 12
    .venv/bin/python bench/long_runs.py stiffness --factors 0.9 1.0 1.1
    .venv/bin/python bench/long_runs.py matrix --seeds 8 --variants nominal inertia_+10%_adapted
    .venv/bin/python bench/long_runs.py matrix --variants inertia_+10%_bank --members 1.1:1,0.9:1

The "before" figures in the docs were measured with the same command on the commit
they name. About 10 s (seeds, 12), 10 s (stiffness) and 15 s per variant (matrix, 8
seeds) on 2 cores.
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from dbc.arguments import positive_int
from ecu.errors import ConfigError
from ecu.params import EcuParams, load_params
from hil.closed_loop import (
    ECU_VARIANTS,
    acceptance_cases,
    ecu_variant,
    mismatched_ecu,
    parse_bank_members,
    run_closed_loop,
    with_bank_members,
)
from hil.metrics import observer_errors, size_errors_after_reversals
from plant_sim.scenario import load_scenario

SETTLED_FROM_S = {"wear_step": 15.5 + 15.0, "load_reversals": 7.5}


def _seed_run(job: tuple[str, int]) -> tuple[str, int, float, float]:
    name, seed = job
    e = run_closed_loop(load_scenario(name), "observer", seed=seed).ecu
    after = e["ecu_t_s"] > SETTLED_FROM_S[name]
    err = np.abs(e["ecu_half_gap_estimate_rad"][after] / e["true_half_gap_rad"][after] - 1.0)
    return name, seed, float(np.max(err)), float(np.median(err))


def _stiffness_run(job: tuple[str, float]) -> str:
    name, factor = job
    run = run_closed_loop(
        load_scenario(name), "observer", params=mismatched_ecu(load_params(), stiffness=factor)
    )
    rms, delay = observer_errors(run)
    sizes = " ".join(f"{100 * x:.1f}" for x in size_errors_after_reversals(run))
    # (no such channel before the compliance was reported: the script runs on older commits)
    lam = run.ecu.get("ecu_compliance_scale", np.array([np.nan]))
    end = lam[np.isfinite(lam)][-1] if np.isfinite(lam).any() else float("nan")
    return (
        f"{name:15s} ECU stiffness x{factor:.2f}: position RMS {100 * rms:5.1f} % of the gap, "
        f"contact delay worst {delay:.1f} cycles, λ at the end {end:.4f}\n"
        f"    size error after each reversal [%]: {sizes}"
    )


def _matrix_run(job: tuple[EcuParams, int, int]) -> tuple[int, int, float, float]:
    params, case_index, seed = job
    case = acceptance_cases(quick=True)[case_index]
    run = run_closed_loop(case.scenario, "observer", params=params, truck=case.truck, seed=seed)
    rms, delay = observer_errors(run)
    return case_index, seed, rms, delay


def _matrix(
    ex: ProcessPoolExecutor, variants: list[str], seeds: int, members: str | None = None
) -> None:
    cases = acceptance_cases(quick=True)
    print(f"cases: {', '.join(c.label for c in cases)}; seeds 0-{seeds - 1}")
    for name in variants:
        base = with_bank_members(load_params(), parse_bank_members(members) if members else None)
        params, _ = ecu_variant(name, base)
        jobs = [(params, i, k) for i in range(len(cases)) for k in range(seeds)]
        rms = np.full((len(cases), seeds), np.nan)
        delay = np.full((len(cases), seeds), np.nan)
        for i, k, r, d in ex.map(_matrix_run, jobs):
            rms[i, k], delay[i, k] = r, d
        per_seed = " ".join(f"{100 * v:.1f}" for v in rms.max(axis=0))
        per_case = " ".join(f"{100 * v:.1f}" for v in np.median(rms, axis=1))
        print(
            f"{name}: position RMS median {100 * np.median(rms):.1f} %; runs over 10 %: "
            f"{int(np.sum(rms > 0.10))}/{rms.size}; contact more than a cycle off: "
            f"{int(np.sum(delay > 1.0))}/{delay.size}\n"
            f"    worst per seed [%]: {per_seed}\n"
            f"    median per case [%]: {per_case}"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="report", required=True)
    s = sub.add_parser("seeds")
    s.add_argument("--seeds", type=positive_int, default=12)
    t = sub.add_parser("stiffness")
    t.add_argument("--factors", type=float, nargs="+", default=[0.9, 1.0, 1.1])
    m = sub.add_parser("matrix")
    m.add_argument("--seeds", type=positive_int, default=8)
    m.add_argument(
        "--variants",
        nargs="+",
        default=["nominal"],
        choices=[
            *ECU_VARIANTS,
            *(f"{v}_adapted" for v in ECU_VARIANTS[1:]),
            *(f"{v}_bank" for v in ECU_VARIANTS),
            *(f"{v}_adapted_bank" for v in ECU_VARIANTS[1:]),
        ],
    )
    m.add_argument(
        "--members",
        default=None,
        help="the model bank's members as K:J,... (stiffness x, engine inertia x) for the "
        "_bank variants; 1.1:1,0.9:1 is the stiffness-only bank (default: the calibration's)",
    )
    args = ap.parse_args()
    if args.report == "stiffness":
        try:  # an ECU the loader's checks refuse is an error before any run
            for f in args.factors:
                mismatched_ecu(load_params(), stiffness=f)
        except ConfigError as e:
            ap.error(f"--factors {f:g}: {e}")
    with ProcessPoolExecutor(2) as ex:
        if args.report == "matrix":
            try:
                _matrix(ex, args.variants, args.seeds, args.members)
            except (ValueError, ConfigError) as e:
                ap.error(str(e))
        elif args.report == "seeds":
            jobs = [(n, k) for n in SETTLED_FROM_S for k in range(args.seeds)]
            for name, seed, worst, median in ex.map(_seed_run, jobs):
                print(
                    f"{name:15s} seed {seed:2d}: size error worst {100 * worst:4.1f} %, "
                    f"median {100 * median:4.1f} %"
                )
        else:
            jobs2 = [(n, f) for n in ("load_reversals", "wear_step") for f in args.factors]
            for line in ex.map(_stiffness_run, jobs2):
                print(line)


if __name__ == "__main__":
    main()
