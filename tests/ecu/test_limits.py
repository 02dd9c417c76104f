"""Limiters report when they limited."""

from __future__ import annotations

import math

from hypothesis import given
from hypothesis import strategies as st

from ecu.limits import clip, rate_limit

finite = st.floats(-1e6, 1e6, allow_nan=False)


@given(finite, finite, finite)
def test_clip_inside_bounds_and_flag_means_changed(v: float, a: float, b: float) -> None:
    lo, hi = min(a, b), max(a, b)
    out, limited = clip(v, lo, hi)
    assert lo <= out <= hi
    assert limited == (out != v)


def test_clip_nan_goes_to_lower_bound_and_is_flagged() -> None:
    assert clip(math.nan, 0.0, 10.0) == (0.0, True)


@given(finite, finite, st.floats(0.0, 1e4))
def test_rate_limit_moves_at_most_one_step(v: float, last: float, step: float) -> None:
    out, limited = rate_limit(v, last, step)
    assert abs(out - last) <= step + 1e-9 * max(1.0, abs(last))
    assert limited == (out != v)
