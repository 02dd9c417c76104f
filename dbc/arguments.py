"""Argument types of the ``python -m dbc`` (truck-can) commands: a bad value is one line.

Each raises ``argparse.ArgumentTypeError`` naming what the value must be, so argparse
prints ``... error: argument --x: must be ...`` and exits 2 before anything runs.
"""

from __future__ import annotations

import argparse

#: Classic CAN (ISO 11898-1) tops out at 1 Mbit/s; J1939 trucks run 250 or 500 kbit/s.
MAX_CLASSIC_CAN_BITRATE = 1_000_000


def positive_int(text: str) -> int:
    """A whole number >= 1 (cycle and run counts)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 1, got {text!r}")
    return value


def bitrate(text: str) -> int:
    """A classic CAN bitrate in bit/s: 1 .. 1 000 000."""
    what = f"a bitrate in bit/s from 1 to {MAX_CLASSIC_CAN_BITRATE} (classic CAN's maximum)"
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}") from None
    if not 1 <= value <= MAX_CLASSIC_CAN_BITRATE:
        raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
    return value
