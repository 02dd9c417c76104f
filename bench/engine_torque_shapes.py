"""What an engine torque request (TSC1) could buy: the figures docs/ecu.md quotes.

Each run is a closed-loop acceptance manoeuvre with the observer controller, unchanged,
while the plant's engine follows a shaped torque request instead of the driver's demand
for a while (:meth:`plant_sim.plant.Plant.set_engine_torque_request`, the plant side of a
TSC1 torque-control request), against the baseline of the same situation without one:
p-p post-contact oscillation cut and t90 ratio, the two issue-4 controller targets
(cut >= 60 %, t90 <= 1.10x).

A shape is a list of segments ``(start level, end level, duration x T)``, T the first
driveline mode's period (``hil.metrics.first_mode_period_s``); a level is the fraction
of the demand change still held back: request = new demand + level x (old demand - new
demand), so 1 is the torque before the step, 0 the new demand, below 0 beyond it. The
request starts ``--delay-cycles`` ECU cycles after the demand step (1: an ECU that sees
the step on its next cycle; 0: a request in place at the step, an upper bound) and ends
with the last segment (the engine then follows the driver's demand).

* ``table``: named shapes (ramps, a posicast, zero torque held then a ramp) over the 12
  acceptance manoeuvres;
* ``search``: random shapes of one to three segments for one manoeuvre: the best cut
  with t90 <= 1.1x, and the best cut at any t90.

    .venv/bin/python bench/engine_torque_shapes.py table
    .venv/bin/python bench/engine_torque_shapes.py search --case "tip_out g10 40t"
    .venv/bin/python bench/engine_torque_shapes.py search --case "tip_in g13 40t"

About 15 s (table) and 10 s (search, 80 samples) on 2 cores. Deterministic: the same
arguments print the same figures.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from dbc.arguments import non_negative_int, positive_int

Segment = tuple[float, float, float]  # (start level, end level, duration x T)
T90_LIMIT = 1.10
CUT_TARGET = 0.60
ZERO = "zero"  # a level placeholder: the level at which the request is 0 Nm


def named_shapes() -> dict[str, list[tuple[float | str, float | str, float]]]:
    """The table's shapes (``ZERO``: the level that requests 0 Nm, per manoeuvre)."""
    return {
        "ramp T/2": [(1.0, 0.0, 0.5)],
        "ramp T": [(1.0, 0.0, 1.0)],
        "ramp 2T": [(1.0, 0.0, 2.0)],
        "posicast T/2": [(0.5, 0.5, 0.5)],
        "zero T/2, ramp T": [(ZERO, ZERO, 0.5), (ZERO, 0.0, 1.0)],
        "zero T/4, ramp T/2": [(ZERO, ZERO, 0.25), (ZERO, 0.0, 0.5)],
    }


def request_function(
    t_step_s: float, before_nm: float, after_nm: float, period_s: float, shape: list[Segment]
) -> Callable[[float], float | None]:
    """Plant time (s) -> engine torque request (Nm), or None, for a shape from ``t_step_s``."""
    edges = np.cumsum([0.0] + [d * period_s for _, _, d in shape])

    def request(t_s: float) -> float | None:
        tt = t_s - t_step_s
        if tt < 0.0 or tt >= edges[-1]:
            return None
        i = int(np.searchsorted(edges, tt, side="right")) - 1
        a, b, _ = shape[i]
        frac = (tt - edges[i]) / (edges[i + 1] - edges[i])
        level = a + (b - a) * frac
        return float(after_nm + level * (before_nm - after_nm))

    return request


def _run(job: tuple[str, str, list[Segment] | None, int]) -> tuple[float, float]:
    """(p-p Nm, t90 s) of one acceptance manoeuvre with an optional engine request shape."""
    from hil.closed_loop import acceptance_case, run_closed_loop
    from hil.metrics import first_mode_period_s, manoeuvre_metrics

    label, controller, shape, delay_cycles = job
    case = acceptance_case(label)
    sc = case.scenario
    hook = None
    if shape is not None:
        from ecu.params import load_params

        times, values = sc.demand.times_s, sc.demand.values
        k = next(i for i, v in enumerate(values) if v != values[0])
        t_step = times[k] + delay_cycles * load_params().period_s
        period = first_mode_period_s(case.truck, sc.gear)
        hook = request_function(t_step, values[0], values[-1], period, shape)
    run = run_closed_loop(sc, controller, truck=case.truck, engine_request=hook)  # type: ignore[arg-type]
    m = manoeuvre_metrics(run)
    return m.pp_torque_nm, m.t90_s


def _resolve(shape: list[tuple[float | str, float | str, float]], label: str) -> list[Segment]:
    from hil.closed_loop import acceptance_case

    case = acceptance_case(label)
    before, after = case.scenario.demand.values[0], case.scenario.demand.values[-1]
    zero = after / (after - before)  # request = 0 Nm

    def lv(v: float | str) -> float:
        return zero if v == ZERO else float(v)

    return [(lv(a), lv(b), d) for a, b, d in shape]


def table(ex: ProcessPoolExecutor, delay_cycles: int) -> None:
    from hil.closed_loop import acceptance_cases

    labels = [c.label for c in acceptance_cases(quick=True)]
    shapes = named_shapes()
    base = list(ex.map(_run, [(lab, "baseline", None, 0) for lab in labels]))
    jobs: list[tuple[str, str, list[Segment] | None, int]] = [
        (lab, "observer", None, 0) for lab in labels
    ]
    for shape in shapes.values():
        jobs += [(lab, "observer", _resolve(shape, lab), delay_cycles) for lab in labels]
    res = list(ex.map(_run, jobs))
    names = ["no request", *shapes]
    print(f"engine torque request from {delay_cycles} ECU cycle(s) after the demand step;")
    print("per manoeuvre: cut / t90 ratio against the baseline without a request")
    print(f"{'case':16s} " + " ".join(f"{n:>18s}" for n in names))
    met = dict.fromkeys(names, 0)
    for i, lab in enumerate(labels):
        cells = []
        for j, n in enumerate(names):
            pp, t90 = res[j * len(labels) + i]
            cut, ratio = 1.0 - pp / base[i][0], t90 / base[i][1]
            met[n] += cut >= CUT_TARGET and ratio <= T90_LIMIT
            cells.append(f"{cut:6.0%} / {ratio:5.2f}x")
        print(f"{lab:16s} " + " ".join(f"{c:>18s}" for c in cells))
    print(
        f"{'both targets met':16s} "
        + " ".join(f"{f'{met[n]} of {len(labels)}':>18s}" for n in names)
    )


def search(ex: ProcessPoolExecutor, label: str, samples: int, seed: int, delay: int) -> None:
    rng = np.random.default_rng(seed)
    shapes: list[list[Segment]] = []
    for _ in range(samples):
        shape: list[Segment] = []
        for _ in range(int(rng.integers(1, 4))):
            level, span = float(rng.uniform(-0.15, 1.0)), float(rng.uniform(0.05, 0.8))
            start = shape[-1][1] if shape and rng.random() < 0.3 else level
            shape.append((start, level, span))
        shapes.append(shape)
    (base_pp, base_t90), *_ = ex.map(_run, [(label, "baseline", None, 0)])
    res = list(ex.map(_run, [(label, "observer", s, delay) for s in shapes]))
    rows = [
        (1.0 - pp / base_pp, t90 / base_t90, s) for (pp, t90), s in zip(res, shapes, strict=True)
    ]
    ok = sorted((r for r in rows if r[1] <= T90_LIMIT), key=lambda r: -r[0])
    print(
        f"{label}: {samples} random engine torque shapes (seed {seed}), request from "
        f"{delay} ECU cycle(s) after the step; baseline p-p {base_pp:.0f} Nm, t90 {base_t90:.3f} s"
    )
    print(f"with t90 <= {T90_LIMIT:.2f}x: {len(ok)} shapes; the best:")
    for cut, ratio, s in ok[:3]:
        print(f"  cut {cut:5.0%}  t90 {ratio:4.2f}x  {_fmt(s)}")
    best = max(rows, key=lambda r: r[0])
    print(f"best cut at any t90: {best[0]:.0%} at t90 {best[1]:.2f}x  {_fmt(best[2])}")


def _fmt(shape: list[Segment]) -> str:
    return " ".join(f"({a:.2f}->{b:.2f}, {d:.2f}T)" for a, b, d in shape)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("table", help="named shapes over the 12 acceptance manoeuvres")
    t.add_argument("--delay-cycles", type=positive_int, default=1)
    s = sub.add_parser("search", help="random shapes for one manoeuvre")
    s.add_argument("--case", required=True, help='an acceptance label, e.g. "tip_out g10 40t"')
    s.add_argument("--samples", type=positive_int, default=80)
    s.add_argument("--seed", type=non_negative_int, default=1)
    s.add_argument("--delay-cycles", type=positive_int, default=1)
    args = ap.parse_args()
    if args.delay_cycles < 0:
        ap.error("--delay-cycles must be >= 0")
    from hil.closed_loop import acceptance_case

    if args.cmd == "search":
        try:
            acceptance_case(args.case)
        except ValueError as exc:
            ap.error(f"--case: {exc}")
    with ProcessPoolExecutor(2) as ex:
        if args.cmd == "table":
            table(ex, args.delay_cycles)
        else:
            search(ex, args.case, args.samples, args.seed, args.delay_cycles)


if __name__ == "__main__":
    main()
