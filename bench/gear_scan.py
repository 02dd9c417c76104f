"""Both controller targets over every forward gear, three masses and three torque levels.

The acceptance matrix (gears 4, 10, 13) and the results page's suite (gears 2, 4, 7, 10,
13 at 1500 Nm) are samples. This scans tip-ins (coasting at -150 Nm, step to the level)
and tip-outs (driving at the level, lift off) at 1100 rpm in ``--gears`` x ``--trucks``
x ``--levels``, observer against baseline on the same sensor noise (the bench suite's
cases, ``hil.bench.suite.Case``), and prints per situation the p-p cut and the t90
ratio, then the situations where t90 is over the 1.10x target and the median cut, and
the observer's position RMS in the crossings (fraction of the gap) where it is over 10 %,
with the ECU cycles it is taken over and the gaps they fall in (the crossing and any
rebound that reopened the gap: most outliers are crossings of 1-4 cycles, or a rebound
in gears 1-2 read from the twist of the contact before it, docs/ecu.md), and the
observer runs whose size observer went invalid.
``--clutch-cap off`` runs the observer without the drive hand-back's clutch-rate cap
(docs/ecu.md, "Hand-back rate at the clutch"); ``--set SECTION.FIELD=VALUE[,VALUE...]``
changes any other value of the observer ECU's calibration (a list for a tuple field), e.g.
``--set observer_controller.handback_shape_levels=1.53,0.35,1.67,0.78`` (the first push
before the scan) or ``--set observer_controller.handback_rate_clutch_max_total_ratio=12``
(the cap down to gear 8).

    .venv/bin/python bench/gear_scan.py [--gears 1 2 ... 14] [--levels 1000 1500 2000]
        [--trucks light_15t default_40t heavy_60t] [--kinds tip_in tip_out]
        [--clutch-cap off] [--json]

About 1 min on 2 cores with the defaults. ``--json`` prints one JSON object as the last
line: ``{"clutch_cap_off", "sets", "rows": [{"gear", "truck", "kind", "level_nm", "cut",
"t90_ratio", "baseline_pp_nm", "observer_pp_nm", "position_rms_fraction",
"gap_cycles", "gaps", "size_observer_invalid"}],
"t90_misses": [index into rows], "cut_median"}`` (cuts and RMS as fractions).
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

CAP_FIELD = "observer_controller.handback_rate_clutch_nm_per_s"
T90_TARGET = 1.10
POSITION_TARGET = 0.10
SHORT_CROSSING_CYCLES = 4  # a crossing this short is a few samples of the RMS
TRUCKS = ("light_15t", "default_40t", "heavy_60t")


Sets = tuple[tuple[str, float | tuple[float, ...]], ...]


def parse_set(text: str) -> tuple[str, float | tuple[float, ...]]:
    """``SECTION.FIELD=V`` as (path, V), ``SECTION.FIELD=V,V,...`` as (path, (V, ...)) for a
    tuple field; a one-line error when malformed."""
    path, eq, values = text.partition("=")
    try:
        if not eq or path.count(".") != 1:
            raise ValueError
        numbers = tuple(float(v) for v in values.split(","))
    except ValueError:
        raise ValueError(f"--set wants SECTION.FIELD=VALUE[,VALUE...], got {text!r}") from None
    return path, numbers[0] if len(numbers) == 1 else numbers


def _run(
    job: tuple[int, str, str, float, str, Sets],
) -> tuple[tuple[Any, ...], float, float, float, int, int, bool]:
    from ecu.signals import Fault
    from hil.bench.runner import simulate
    from hil.bench.suite import apply_ecu_sets, build_params, scan_case
    from hil.metrics import GAP, manoeuvre_metrics

    gear, truck, kind, level, controller, sets = job
    case = scan_case(kind, gear, truck, level, controller)
    params = apply_ecu_sets(build_params(case), sets) if controller == "observer" else None
    run = simulate(case, params=params)
    m = manoeuvre_metrics(run)
    size_invalid = bool(np.any(run.ecu["ecu_faults"].astype(int) & Fault.SIZE_OBSERVER_INVALID))
    # the ECU cycles the RMS is taken over (in a true final-drive gap), and the gaps
    in_gap = run.ecu["true_fd_mode"] == GAP
    gaps = int(np.count_nonzero(in_gap[1:] & ~in_gap[:-1]) + int(in_gap[0]))
    return (
        job,
        m.pp_torque_nm,
        m.t90_s,
        m.position_rms_fraction,
        int(np.count_nonzero(in_gap)),
        gaps,
        size_invalid,
    )


def scan(
    gears: list[int],
    trucks: list[str],
    levels: list[float],
    kinds: list[str],
    cap_off: bool = False,
    sets: Sets = (),
) -> list[dict[str, Any]]:
    """One row per (gear, truck, kind, level): the observer's cut and t90 ratio, the
    observer ECU's calibration with ``sets`` (and the clutch cap lifted if ``cap_off``)."""
    from ecu.params import load_params
    from hil.bench.suite import apply_ecu_sets
    from plant_sim.params import load_truck

    if cap_off:
        sets = (*sets, (CAP_FIELD, 1.0e9))
    apply_ecu_sets(load_params(), sets)  # a bad set is an error before any run

    for truck in trucks:
        load_truck(truck)  # an unknown name is the loader's one-line error, before any run
    if any(not 1 <= g <= 14 for g in gears):
        raise ValueError(
            f"gears must be within 1-14 (the default truck's forward gears), got {gears}"
        )
    if any(not 0.0 < v <= 3000.0 for v in levels):
        raise ValueError(f"levels must be within (0, 3000] Nm, got {levels}")
    if any(k not in ("tip_in", "tip_out") for k in kinds):
        raise ValueError(f"kinds must be tip_in or tip_out, got {kinds}")
    keys = [(g, t, k, v) for g in gears for t in trucks for k in kinds for v in levels]
    jobs = [(*key, c, sets) for key in keys for c in ("baseline", "observer")]
    with ProcessPoolExecutor(2) as ex:
        res = {job[:5]: out for job, *out in ex.map(_run, jobs)}
    rows = []
    for g, t, k, v in keys:
        (b_pp, b_t90, *_), (o_pp, o_t90, rms, gap_cycles, gaps, size_invalid) = (
            res[(g, t, k, v, "baseline")],
            res[(g, t, k, v, "observer")],
        )
        rows.append(
            {
                "gear": g,
                "truck": t,
                "kind": k,
                "level_nm": v,
                "cut": 1.0 - o_pp / b_pp,
                "t90_ratio": o_t90 / b_t90,
                "baseline_pp_nm": b_pp,
                "observer_pp_nm": o_pp,
                "position_rms_fraction": rms,
                "gap_cycles": gap_cycles,
                "gaps": gaps,
                "size_observer_invalid": size_invalid,
            }
        )
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--gears", type=int, nargs="+", default=list(range(1, 15)))
    ap.add_argument("--trucks", nargs="+", default=list(TRUCKS))
    ap.add_argument("--levels", type=float, nargs="+", default=[1000.0, 1500.0, 2000.0])
    ap.add_argument("--kinds", nargs="+", default=["tip_in", "tip_out"])
    ap.add_argument("--clutch-cap", choices=("on", "off"), default="on")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=V[,V...]")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    from ecu.errors import ConfigError
    from plant_sim.errors import PlantError

    try:
        sets = tuple(parse_set(text) for text in args.set)
        rows = scan(
            args.gears, args.trucks, args.levels, args.kinds, args.clutch_cap == "off", sets
        )
    except (ValueError, ConfigError, PlantError) as e:  # PlantError: a --trucks name
        ap.error(str(e))
    extra = "".join(f", {text}" for text in args.set)
    print(f"cut / t90 ratio, observer against baseline (clutch cap {args.clutch_cap}{extra})")
    head = "".join(f"  {k} {v:>6.0f}" + " " * 4 for k in args.kinds for v in args.levels)
    print(f"{'gear truck':20s}{head}")
    for g in args.gears:
        for t in args.trucks:
            cells = ""
            for k in args.kinds:
                for v in args.levels:
                    r = next(
                        r
                        for r in rows
                        if (r["gear"], r["truck"], r["kind"], r["level_nm"]) == (g, t, k, v)
                    )
                    flag = "!" if r["t90_ratio"] > T90_TARGET else " "
                    cells += f"   {100 * r['cut']:4.0f} % / {r['t90_ratio']:.2f}x{flag}"
            print(f"g{g:<3d}{t:16s}{cells}")
    misses = [i for i, r in enumerate(rows) if r["t90_ratio"] > T90_TARGET]
    median = float(np.median([r["cut"] for r in rows]))
    print(
        f"cut median {100 * median:.1f} % over {len(rows)} situations; "
        f"t90 over {T90_TARGET}x: {len(misses)}"
    )
    for i in misses:
        r = rows[i]
        print(
            f"  {r['kind']} g{r['gear']} {r['truck']} {r['level_nm']:g} Nm: "
            f"{r['t90_ratio']:.2f}x (cut {100 * r['cut']:.0f} %)"
        )
    rms = [
        r["position_rms_fraction"]
        for r in rows
        if r["position_rms_fraction"] == r["position_rms_fraction"]
    ]
    over = [r for r in rows if r["position_rms_fraction"] > POSITION_TARGET]
    print(
        f"position RMS in the crossings (observer): median {100 * float(np.median(rms)):.1f} %, "
        f"over {100 * POSITION_TARGET:.0f} % of the gap in {len(over)} of {len(rows)}"
    )
    for r in sorted(over, key=lambda r: -r["position_rms_fraction"])[:10]:
        print(
            f"  {r['kind']} g{r['gear']} {r['truck']} {r['level_nm']:g} Nm: "
            f"{100 * r['position_rms_fraction']:.1f} % over {r['gap_cycles']} "
            f"cycle{'s' if r['gap_cycles'] != 1 else ''} "
            f"in {r['gaps']} gap{'s' if r['gaps'] != 1 else ''}"
        )
    short = sum(1 for r in over if r["gap_cycles"] <= SHORT_CROSSING_CYCLES)
    print(
        f"  ({short} of the {len(over)} over at most {SHORT_CROSSING_CYCLES} cycles in the gap, "
        f"the other {len(over) - short} over more)"
    )
    invalid = [r for r in rows if r["size_observer_invalid"]]
    print(f"observer runs with the size observer invalid at some cycle: {len(invalid)}")
    for r in invalid:
        print(f"  {r['kind']} g{r['gear']} {r['truck']} {r['level_nm']:g} Nm")
    if args.json:
        print(
            json.dumps(
                {
                    "clutch_cap_off": args.clutch_cap == "off",
                    "sets": args.set,
                    "rows": rows,
                    "t90_misses": misses,
                    "cut_median": median,
                }
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
