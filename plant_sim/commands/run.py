"""`plant-sim run`: one scenario open loop (clutch closed or the scenario's clutch profile)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from plant_sim.commands.arguments import seed
from plant_sim.errors import OutputError
from plant_sim.outputs import check_file, check_folder
from plant_sim.params import load_truck
from plant_sim.runner import run_open_loop, summary
from plant_sim.scenario import load_scenario


def add_subparser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "run",
        help="run a scenario open loop and write its trace and plot",
        description="Run a scenario open loop: the clutch stays fully closed unless the "
        "scenario gives a clutch_request_nm profile. Writes trace.npz (or .csv) and trace.png.",
    )
    p.add_argument("--scenario", default="tip_in_coast", help="bundled name or TOML file")
    p.add_argument("--truck", help="bundled truck name or TOML file (default: the scenario's)")
    p.add_argument("--seed", type=seed, help="sensor-noise seed (default: the scenario's)")
    p.add_argument("--out", type=Path, default=Path("out/plant"), help="output folder")
    p.add_argument("--format", choices=("npz", "csv"), default="npz", help="trace file format")
    p.add_argument("--no-plot", action="store_true", help="skip the PNG plot")
    p.add_argument("--no-trace", action="store_true", help="skip the trace file (plot only)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON line")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    truck = load_truck(args.truck) if args.truck else None
    outputs = [] if args.no_trace else [("trace", args.out / f"trace.{args.format}")]
    outputs += [] if args.no_plot else [("plot", args.out / "trace.png")]
    if outputs:  # before the run: a bad --out must not cost the run
        check_folder(args.out, "--out")
        for _, path in outputs:
            check_file(path, "--out")
    trace = run_open_loop(scenario, truck, args.seed)
    summ = summary(trace)
    failed: list[str] = []
    for key, path in outputs:
        try:
            if key == "trace":
                summ[key] = str(trace.save(path))
            else:
                from plant_sim.plot import plot_trace

                summ[key] = str(plot_trace(trace, path))
        except OutputError as err:
            failed.append(str(err))
    if args.json:
        print(json.dumps(summ, sort_keys=True))
    else:
        width = max(len(k) for k in summ)
        for key, value in summ.items():
            shown = f"{value:.4g}" if isinstance(value, float) else str(value)
            print(f"{key:<{width}}  {shown}")
    if failed:  # the summary above is printed either way
        raise OutputError("; ".join(failed))
    return 0
