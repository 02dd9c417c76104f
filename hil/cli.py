"""`hil` command line: one module per subcommand, each with ``add_subparser()``."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from dbc.errors import CanInterfaceError
from ecu.errors import EcuError
from hil import bench, rehearse, replay
from plant_sim.errors import PlantError

SUBCOMMANDS = [rehearse, replay, bench]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hil", description="Bench rehearsals of the ECU against the plant simulator."
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", required=True)
    for module in SUBCOMMANDS:
        module.add_subparser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except (EcuError, PlantError, CanInterfaceError, RuntimeError) as err:
        if args.debug:
            raise
        print(f"hil: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
