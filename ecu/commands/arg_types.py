"""argparse types for the ``ecu`` subcommands' numeric options: a value outside its range
is a one-line usage error naming the option (argparse adds it), never a traceback or a
silent clamp later on."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def number(
    minimum: float = 0.0,
    maximum: float = math.inf,
    *,
    inclusive: bool = False,
    unit: str = "",
) -> Callable[[str], float]:
    """A finite float above ``minimum`` (or at least it, ``inclusive``) and at most
    ``maximum``; ``unit`` is said in the error."""
    low = ">=" if inclusive else ">"
    bound = f"{low} {minimum:g}" if maximum == math.inf else f"within {minimum:g}-{maximum:g}"
    bound += f" {unit}" if unit else ""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        above = value >= minimum if inclusive else value > minimum
        if not (math.isfinite(value) and above and value <= maximum):
            raise argparse.ArgumentTypeError(f"must be a finite number {bound}, got {text!r}")
        return value

    return parse


def whole_number(low: int, high: int | None = None) -> Callable[[str], int]:
    """An int within [low, high] (no upper bound: ``high`` None)."""
    bound = f">= {low}" if high is None else f"within {low}-{high}"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
        if value < low or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"must be a whole number {bound}, got {text!r}")
        return value

    return parse
