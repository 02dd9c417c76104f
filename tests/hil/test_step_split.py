"""bench/step_split.py: the in-place timing of the step's parts, and the count of numpy
products a step, which no machine moves."""

from __future__ import annotations

from collections.abc import Callable
from types import ModuleType


def test_the_split_times_the_named_calls_and_leaves_them_as_they_were(
    bench_script: Callable[[str], ModuleType],
) -> None:
    from ecu.kalman import GuardedEkf
    from ecu.position_observer import BacklashPositionObserver

    update, step = GuardedEkf.update, BacklashPositionObserver.step
    mod = bench_script("step_split")
    r = mod.measure(repeat=1)
    assert r["steps"] == 1600
    calls = r["calls_per_step"]
    # every cycle runs both observers once, each with a finite check and a prediction
    assert calls["BacklashPositionObserver.step"] == calls["BacklashSizeObserver.step"] == 1.0
    assert calls["GuardedEkf.check"] == 2.0
    assert calls["GuardedEkf.predict"] >= 2.0 and calls["GuardedEkf.update"] >= 2.0
    us = r["us_per_step"]
    assert (
        0.0
        < us["GuardedEkf.update"]
        < us["BacklashPositionObserver.step"] + us["BacklashSizeObserver.step"]
        <= r["step_us"]
    )
    # the wrappers are gone afterwards
    assert GuardedEkf.update is update and BacklashPositionObserver.step is step


def test_the_step_makes_at_most_24_numpy_products(
    bench_script: Callable[[str], ModuleType],
) -> None:
    """The step's cost on these machines is mostly its numpy calls (each ~1 µs, most of it
    the call), and their count does not move with the machine: 30.2 products a step
    before the fifteenth session's whitened update (K y = G v, P − G Gᵀ), 23.2 after."""
    from ecu.commands.bench import record_inputs

    mod = bench_script("step_split")
    assert mod._dot_calls(record_inputs("load_reversals")) <= 24.0
