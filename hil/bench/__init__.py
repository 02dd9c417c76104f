"""`hil bench`: the evidence — scenario suite, bound, sweeps, Monte Carlo, system figures.

``hil bench`` (full) regenerates docs/results.md and docs/img/results/*.png;
``hil bench --quick`` is the ECU core's quick controller comparison. Both take
``--json`` (one JSON object as the last stdout line; keys in docs/results.md).
"""

from __future__ import annotations

from typing import Any


def add_subparser(subparsers: Any) -> None:
    """Register ``hil bench`` (imported lazily: worker processes import only what they run)."""
    from hil.bench.command import add_subparser as add

    add(subparsers)
