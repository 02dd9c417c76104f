"""Evaluation-only hooks: the oracle's truth feed and deliberate size errors.

Nothing here is reachable from a configuration file. A vehicle build
constructs ``Ecu(params)``; only test benches pass an :class:`Evaluation`
object in code, e.g. ``Ecu(params, evaluation=Evaluation(oracle=OracleFeed()))``.
"""

from __future__ import annotations

from dataclasses import dataclass


class OracleFeed:
    """The plant's true final-drive backlash state, written by the bench before every step."""

    def __init__(self) -> None:
        self.position_rad = 0.0  # at the pinion
        self.half_gap_rad = 0.0  # at the pinion
        self.contact_side = 1  # +1 / -1 contact, 0 gap

    def set(self, position_rad: float, half_gap_rad: float, contact_side: int) -> None:
        self.position_rad = position_rad
        self.half_gap_rad = half_gap_rad
        self.contact_side = contact_side


@dataclass(frozen=True)
class Evaluation:
    """Bench-only options. ``size_scale`` multiplies the half-gap estimate the ECU uses."""

    oracle: OracleFeed | None = None
    size_scale: float = 1.0

    def __post_init__(self) -> None:
        if not self.size_scale > 0.0:
            raise ValueError(f"size_scale must be > 0, got {self.size_scale!r}")
