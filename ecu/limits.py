"""Limiters that say whether they limited (openpilot style: ``(value, was_limited)``)."""

from __future__ import annotations


def clip(value: float, lower: float, upper: float) -> tuple[float, bool]:
    """``value`` clipped to [lower, upper]; NaN maps to ``lower`` and counts as limited."""
    if value != value:
        return lower, True
    if value < lower:
        return lower, True
    if value > upper:
        return upper, True
    return value, False


def rate_limit(value: float, last: float, max_step: float) -> tuple[float, bool]:
    """``value`` moved at most ``max_step`` (>= 0) away from ``last``."""
    if value > last + max_step:
        return last + max_step, True
    if value < last - max_step:
        return last - max_step, True
    return value, False
