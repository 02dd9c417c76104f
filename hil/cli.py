"""`hil` command line: one module per subcommand, each with ``add_subparser()``."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Sequence
from types import FrameType

from dbc.errors import CanInterfaceError
from ecu.errors import EcuError
from hil import bench, rehearse, replay, rerun
from plant_sim.errors import PlantError

SUBCOMMANDS = [rehearse, replay, rerun, bench]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hil", description="Bench rehearsals of the ECU against the plant simulator."
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", required=True)
    for module in SUBCOMMANDS:
        module.add_subparser(sub)
    return parser


class Terminated(Exception):
    """SIGTERM arrived: unwind, so every child process, broker and recorder the command
    started is stopped by its own ``finally``."""


def _on_sigterm(signum: int, _frame: FrameType | None) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a second one must not cut the clean-up
    raise Terminated(signal.Signals(signum).name)


def _on_sigint(_signum: int, _frame: FrameType | None) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C must not cut it either
    raise KeyboardInterrupt


def _where(stop: BaseException) -> str:
    """The notes the rehearsal added on the way out (where the run so far is)."""
    return "".join(f"; {note}" for note in getattr(stop, "__notes__", ()))


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _on_sigterm) if main_thread else None
    previous_int = signal.signal(signal.SIGINT, _on_sigint) if main_thread else None
    try:
        return int(args.func(args))
    except Terminated as stop:
        print(
            f"hil: stopped by {stop}: its nodes and broker were stopped{_where(stop)}",
            file=sys.stderr,
        )
        return 128 + signal.SIGTERM
    except (EcuError, PlantError, CanInterfaceError, RuntimeError) as err:
        if args.debug:
            raise
        print(f"hil: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as stop:
        print(
            f"hil: stopped by SIGINT: its nodes and broker were stopped{_where(stop)}",
            file=sys.stderr,
        )
        return 128 + signal.SIGINT
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)
            signal.signal(signal.SIGINT, previous_int)


if __name__ == "__main__":
    sys.exit(main())
