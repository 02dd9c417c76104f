"""`hil bench` command line: the full bench (default) or the ECU core's quick comparison.

``hil bench`` runs the suite, the sweeps, the Monte Carlo and the system
figures and (re)writes docs/results.md with docs/img/results/*.png;
``--json`` prints one JSON object as the last stdout line (keys documented on
the page). ``hil bench --quick`` runs the ECU core's quick in-process
controller comparison instead.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path
from typing import Any

from dbc.arguments import non_negative_int, whole_number
from hil.bench.full import DEFAULT_IMG, DEFAULT_PAGE, BenchConfig, default_workers, run_full_bench
from hil.metrics import jsonable


def add_subparser(subparsers: Any) -> None:
    """Register ``bench``; if another module registered it first (the quick comparison), take
    that parser over and add the full bench's options to it (argparse forbids two)."""
    p = subparsers.choices.get("bench")
    if p is None:
        p = subparsers.add_parser(
            "bench",
            help="benchmark suite and results page (docs/results.md); --quick: quick comparison",
            description=__doc__,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
    options: list[tuple[str, dict[str, Any]]] = [
        ("--quick", {"action": "store_true", "help": "only the quick controller comparison"}),
        ("--json", {"action": "store_true", "help": "end with one JSON object on stdout"}),
        (
            "--workers",
            {"type": whole_number(1, 64), "default": default_workers(), "help": "worker processes"},
        ),
        (
            "--monte-carlo",
            {"type": non_negative_int, "default": 60, "help": "random trucks (x 3 controllers)"},
        ),
        ("--seed", {"type": non_negative_int, "default": 2017, "help": "Monte Carlo seed"}),
        ("--no-bus", {"action": "store_true", "help": "skip the lockstep rehearsal timing"}),
        ("--small", {"action": "store_true", "help": "a tiny suite (development only)"}),
        ("--page", {"type": Path, "default": DEFAULT_PAGE, "help": "results page to write"}),
        ("--img-dir", {"type": Path, "default": DEFAULT_IMG, "help": "where the PNGs go"}),
    ]
    for flag, kw in options:
        if flag not in p._option_string_actions:
            p.add_argument(flag, **kw)
    # what each full-bench option defaults to, so run() can tell one given with --quick
    p.set_defaults(
        func=run,
        **{f"_default_{name}": p.get_default(name) for name in FULL_ONLY},
    )


def _quick(args: argparse.Namespace) -> int:
    from hil import quick

    return int(quick.run(args))


def check_outputs(page: Path, img_dir: Path) -> None:
    """Before minutes of runs: the page can be written and the image folder made
    (plant_sim.outputs' checks: one OutputError line naming the option and path)."""
    from plant_sim.outputs import check_file, check_folder

    check_file(page, "--page")
    check_folder(img_dir, "--img-dir")


#: the full bench's own options: --quick runs a fixed comparison and takes none of them
FULL_ONLY = ("workers", "monte_carlo", "seed", "no_bus", "small", "page", "img_dir")


def run(args: argparse.Namespace) -> int:
    if args.quick:
        given = [  # (an option given at its default value cannot be told apart)
            name
            for name in FULL_ONLY
            if hasattr(args, f"_default_{name}")
            and getattr(args, name) != getattr(args, f"_default_{name}")
        ]
        if given:
            flags = ", ".join("--" + name.replace("_", "-") for name in given)
            raise RuntimeError(f"--quick runs a fixed comparison: {flags} belong to the full bench")
        return _quick(args)
    check_outputs(args.page, args.img_dir)
    argv = ["hil", "bench", *sys.argv[2:]] if len(sys.argv) > 1 else ["hil", "bench"]
    cfg = BenchConfig(
        page=args.page,
        img_dir=args.img_dir,
        workers=args.workers,
        monte_carlo=args.monte_carlo,
        monte_carlo_seed=args.seed,
        include_bus=not args.no_bus,
        small=args.small,
        command=shlex.join(argv),
    )
    summary = run_full_bench(cfg)
    for t in summary["targets"]:
        mark = {True: "met   ", False: "MISSED", None: "  -   "}[t["met"]]
        print(f"{mark} {t['target']}: {t['measured']}")
    print(
        f"hil bench: {summary['runs']} runs in {summary['wall_s'] / 60:.1f} min; "
        f"wrote {cfg.page} and {cfg.img_dir}/"
    )
    if summary["failed_runs"]:
        print(f"hil bench: {len(summary['failed_runs'])} runs failed (listed on the page)")
    if args.json:
        print(json.dumps(jsonable(summary), sort_keys=True))
    return 1 if summary["failed_runs"] else 0
