"""`ecu` command line: one module per subcommand, each with ``add_subparser()``."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from dbc.errors import CanInterfaceError
from ecu import run_command
from ecu.errors import EcuError

SUBCOMMANDS = [run_command]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ecu", description="Backlash-aware clutch torque ECU.")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", required=True)
    for module in SUBCOMMANDS:
        module.add_subparser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except (EcuError, CanInterfaceError) as err:
        if args.debug:
            raise
        print(f"ecu: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
