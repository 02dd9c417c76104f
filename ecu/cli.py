"""`ecu` command line. Subcommands live in ``ecu/commands`` (one module each, with
``add_subparser``); add a module to :data:`SUBCOMMANDS` to extend it (e.g. ``run``)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from types import ModuleType

from ecu import run_command
from ecu.commands import bench
from ecu.errors import EcuError

SUBCOMMANDS: list[ModuleType] = [bench, run_command]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ecu", description="Backlash-aware clutch torque ECU.")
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
    except EcuError as err:
        if args.debug:
            raise
        print(f"ecu: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
