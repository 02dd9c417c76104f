"""The shaped hand-back's experiments: the figures docs/ecu.md ("Shaped hand-back") quotes.

Each run is a closed-loop tip-in with the observer controller whose drive-side hand-back
is a list of levels (x the lock-share torque F) for fractions of the slipping driveline's
mode period T, then F (``observer_controller.handback_shape_levels`` / ``_periods``),
against the baseline of the same situation: p-p post-contact oscillation cut and t90
ratio, the two issue-4 controller targets (cut >= 60 %, t90 <= 1.10x).

* ``grid3``: three-level shapes (push, dip, F) in gear 4 at 40 and 15 t (the acceptance
  tip-ins), optionally with the supervisor's rate limit widened (``--rate``, Nm a cycle):
  the best smallest cut of the two with t90 <= 1.1x;
* ``search4``: random four-level shapes around the calibration over the bench suite's
  tip-ins in gears 2, 4, 7 (40 t) and gear 4 at 15 and 60 t: the best shapes by their
  smallest cut, and the calibration's own figures.

    .venv/bin/python bench/handback_shapes.py grid3
    .venv/bin/python bench/handback_shapes.py grid3 --rate 2000
    .venv/bin/python bench/handback_shapes.py search4 --samples 60 --seed 3

About 40 s (grid3) and 50 s (search4, 60 samples) on 2 cores.
"""

from __future__ import annotations

import argparse
import itertools
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace

import numpy as np

from dbc.arguments import non_negative_int, positive_int
from ecu.params import EcuParams, load_params

Shape = tuple[tuple[float, ...], tuple[float, ...]]  # (levels x F, durations x T)


def _params(shape: Shape, rate_nm_per_cycle: float | None) -> EcuParams:
    base = load_params()
    oc = replace(
        base.observer_controller, handback_shape_levels=shape[0], handback_shape_periods=shape[1]
    )
    p = replace(base, observer_controller=oc)
    if rate_nm_per_cycle is not None:
        rate = rate_nm_per_cycle / p.period_s
        p = replace(p, supervisor=replace(p.supervisor, rate_limit_nm_per_s=rate))
    return p


def _acceptance_run(job: tuple[int, str, Shape | None, float | None]) -> tuple[float, float]:
    """(p-p Nm, t90 s) of an acceptance gear 4 tip-in (index 0: 40 t, 1: 15 t)."""
    from hil.closed_loop import acceptance_cases, run_closed_loop
    from hil.metrics import manoeuvre_metrics

    index, controller, shape, rate = job
    case = [c for c in acceptance_cases(quick=True) if c.label.startswith("tip_in g4")][index]
    params = None if shape is None else _params(shape, rate)
    run = run_closed_loop(case.scenario, controller, params=params, truck=case.truck)  # type: ignore[arg-type]
    m = manoeuvre_metrics(run)
    return m.pp_torque_nm, m.t90_s


JOINT = (("gears", "tip_in g2"), ("gears", "tip_in g4"), ("gears", "tip_in g7"))
JOINT += (("mass", "tip_in g4 light"), ("mass", "tip_in g4 heavy"))


def _suite_run(job: tuple[int, str, Shape | None]) -> tuple[float, float]:
    """(p-p Nm, t90 s) of one of the JOINT bench-suite tip-ins."""
    from hil.bench.runner import simulate
    from hil.bench.suite import full_suite
    from hil.metrics import manoeuvre_metrics

    index, controller, shape = job
    group, prefix = JOINT[index]
    case = next(
        c
        for c in full_suite()
        if c.group == group and c.controller == controller and c.situation.startswith(prefix)
    )
    m = manoeuvre_metrics(simulate(case, None if shape is None else _params(shape, None)))
    return m.pp_torque_nm, m.t90_s


def _score(
    base: list[tuple[float, float]], obs: list[tuple[float, float]]
) -> tuple[list[float], list[float]]:
    cuts = [1.0 - o[0] / b[0] for b, o in zip(base, obs, strict=True)]
    ratios = [o[1] / b[1] for b, o in zip(base, obs, strict=True)]
    return cuts, ratios


def _fmt(shape: Shape, cuts: list[float], ratios: list[float]) -> str:
    levels = ", ".join(f"{v:g}" for v in shape[0])
    spans = ", ".join(f"{v:g}" for v in shape[1])
    pairs = "  ".join(f"{100 * c:.0f} %/{r:.2f}x" for c, r in zip(cuts, ratios, strict=True))
    return f"levels ({levels}) x F, ({spans}) x T: {pairs}"


def grid3(ex: ProcessPoolExecutor, rate: float | None) -> None:
    shapes: list[Shape] = [
        ((a1, a2), (p1, p2))
        for a1, p1, a2, p2 in itertools.product(
            (1.3, 1.6, 2.0, 2.5), (0.08, 0.16, 0.24, 0.32), (0.0, 0.5), (0.08, 0.16, 0.24)
        )
    ]
    base = list(ex.map(_acceptance_run, [(i, "baseline", None, None) for i in (0, 1)]))
    jobs = [(i, "observer", s, rate) for s in shapes for i in (0, 1)]
    res = list(ex.map(_acceptance_run, jobs, chunksize=4))
    rows = []
    for k, shape in enumerate(shapes):
        cuts, ratios = _score(base, res[2 * k : 2 * k + 2])
        rows.append((min(cuts), max(ratios), shape, cuts, ratios))
    ok = sorted((r for r in rows if r[1] <= 1.10), key=lambda r: -r[0])
    print(f"three-level shapes, gear 4 tip-in 40 t / 15 t, rate limit {rate or 600:g} Nm a cycle")
    print(f"{len(ok)} of {len(rows)} shapes with t90 <= 1.10x; the best by the smaller cut:")
    for r in ok[:5]:
        print("  " + _fmt(r[2], r[3], r[4]))


def search4(ex: ProcessPoolExecutor, samples: int, seed: int) -> None:
    p = load_params().observer_controller
    center: Shape = (p.handback_shape_levels, p.handback_shape_periods)
    rng = np.random.default_rng(seed)
    shapes = [center]
    for _ in range(samples):
        lv = tuple(round(max(0.0, a + float(rng.normal(0, 0.12))), 2) for a in center[0])
        sp = tuple(round(max(0.04, a + float(rng.normal(0, 0.025))), 3) for a in center[1])
        shapes.append((lv, sp))
    n = len(JOINT)
    base = list(ex.map(_suite_run, [(i, "baseline", None) for i in range(n)]))
    jobs = [(i, "observer", s) for s in shapes for i in range(n)]
    res = list(ex.map(_suite_run, jobs, chunksize=4))
    rows = []
    for k, shape in enumerate(shapes):
        cuts, ratios = _score(base, res[n * k : n * k + n])
        rows.append((min(cuts), max(ratios), shape, cuts, ratios))
    print(f"tip-ins: {', '.join(f'{g} {s}' for g, s in JOINT)}")
    print("calibration: " + _fmt(*rows[0][2:]))
    ok = sorted((r for r in rows if r[1] <= 1.10), key=lambda r: -r[0])
    print(f"{len(ok)} of {len(rows)} shapes with t90 <= 1.10x; the best by the smallest cut:")
    for r in ok[:5]:
        print("  " + _fmt(r[2], r[3], r[4]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="report", required=True)
    g = sub.add_parser("grid3")
    g.add_argument("--rate", type=float, help="supervisor rate limit, Nm a cycle (600)")
    s = sub.add_parser("search4")
    s.add_argument("--samples", type=positive_int, default=60)
    s.add_argument("--seed", type=non_negative_int, default=3)
    args = ap.parse_args()
    if args.report == "grid3" and args.rate is not None:
        from ecu.errors import ConfigError

        p = load_params()
        try:  # a rate limit the calibration's checks refuse is an error before any run
            replace(p, supervisor=replace(p.supervisor, rate_limit_nm_per_s=args.rate / p.period_s))
        except ConfigError as e:
            ap.error(f"--rate {args.rate:g} Nm a cycle: {e}")
    with ProcessPoolExecutor(2) as ex:
        if args.report == "grid3":
            grid3(ex, args.rate)
        else:
            search4(ex, args.samples, args.seed)


if __name__ == "__main__":
    main()
