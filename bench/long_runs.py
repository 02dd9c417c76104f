"""The observers over whole drives: the figures docs/observer-model.md quotes for them.

Two reports, both on the bundled ``load_reversals`` (10 reversals, 16 s) and
``wear_step`` (22 reversals, final-drive gap +30 % at 15.5 s) scenarios, observer
controller, in process:

* ``seeds``: the size observer's worst and median error (fraction of the true gap)
  after the first reversals have settled (``wear_step``: from 15 s after the step;
  ``load_reversals``: from 7.5 s), per sensor-noise seed;
* ``stiffness``: with the ECU's shafts ``--factors`` x the truck's stiffness, the
  position observer's RMS error over the whole run (fraction of the gap), its worst
  contact delay (ECU cycles), the size error after each reversal (%) and the shaft
  compliance λ the size observer ends with.

    .venv/bin/python bench/long_runs.py seeds --seeds 12
    .venv/bin/python bench/long_runs.py stiffness --factors 0.9 1.0 1.1

The "before" figures in the docs were measured with the same command on the commit
they name. About 10 s (seeds, 12) and 10 s (stiffness) on 2 cores.
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from ecu.params import load_params
from hil.closed_loop import mismatched_ecu, run_closed_loop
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="report", required=True)
    s = sub.add_parser("seeds")
    s.add_argument("--seeds", type=int, default=12)
    t = sub.add_parser("stiffness")
    t.add_argument("--factors", type=float, nargs="+", default=[0.9, 1.0, 1.1])
    args = ap.parse_args()
    with ProcessPoolExecutor(2) as ex:
        if args.report == "seeds":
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
