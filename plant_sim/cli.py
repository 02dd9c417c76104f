"""`plant-sim` command line: scenarios open loop, benchmarks, listings (and the bus node)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from plant_sim.commands import bench, listing, node, run
from plant_sim.errors import PlantError

SUBCOMMANDS = [run, bench, listing, node]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="plant-sim", description="Heavy-truck driveline simulator with physical backlash."
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", required=True)
    for module in SUBCOMMANDS:
        module.add_subparser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except PlantError as err:
        if args.debug:
            raise
        print(f"plant-sim: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
