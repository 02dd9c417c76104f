"""Where the ECU step's time goes: the Kalman calls and the observers, timed in place.

A profiler's overhead lands on every Python call, so its shares overstate the small
calls; this times only the calls it names, each wrapped in ``perf_counter_ns``, while
the same ``load_reversals`` inputs as `ecu bench` are replayed into a fresh observer
ECU (one BLAS thread as `ecu run`, GC frozen, the median of ``--repeat`` replays).
Each figure is µs a step (the wrapper's own ~0.1 µs a call included); the observers'
figures include the Kalman calls they make. It also counts the numpy products
(``ndarray.dot``) a step makes, which no machine moves: on these machines each costs
a microsecond or more inside the step, most of it the call.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/step_split.py [--repeat 3] [--json]

About 10 s. ``--json`` prints one JSON object as the last line: ``steps``,
``step_us`` (the whole step), ``calls_per_step`` {name: calls}, ``us_per_step``
{name: µs}, ``dot_calls_per_step``.
"""

from __future__ import annotations

import argparse
import gc
import json
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

from dbc.arguments import positive_int


def _wrapped(owner: Any, name: str, acc: dict[str, list[int]]) -> Callable[[], None]:
    """Wrap ``owner.name`` to add its time and calls into ``acc``; returns the undo."""
    original = getattr(owner, name)
    key = f"{owner.__name__}.{name}"
    slot = acc.setdefault(key, [0, 0])

    def timed(*args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter_ns()
        try:
            return original(*args, **kwargs)
        finally:
            slot[0] += time.perf_counter_ns() - t0
            slot[1] += 1

    setattr(owner, name, timed)
    return lambda: setattr(owner, name, original)


def _dot_calls(recorded: list[Any]) -> float:
    """``ndarray.dot`` calls a step, counted with a C-call profile hook on one replay."""
    from ecu.commands.bench import replay

    calls = 0

    def hook(frame: Any, event: str, arg: Any) -> None:
        nonlocal calls
        if event == "c_call" and getattr(arg, "__qualname__", "") == "ndarray.dot":
            calls += 1

    sys.setprofile(hook)
    try:
        replay(recorded)  # a fresh observer ECU through the inputs (its build makes no products)
    finally:
        sys.setprofile(None)
    return calls / len(recorded)


def measure(repeat: int = 3) -> dict[str, Any]:
    from ecu.commands.bench import record_inputs
    from ecu.kalman import GuardedEkf
    from ecu.position_observer import BacklashPositionObserver
    from ecu.size_observer import BacklashSizeObserver
    from hil.closed_loop import build_ecu

    recorded = record_inputs("load_reversals")
    targets = [
        (GuardedEkf, "predict"),
        (GuardedEkf, "update"),
        (GuardedEkf, "check"),
        (BacklashPositionObserver, "step"),
        (BacklashSizeObserver, "step"),
    ]
    runs: list[tuple[float, dict[str, list[int]]]] = []
    for _ in range(max(1, repeat)):
        acc: dict[str, list[int]] = {}
        undo = [_wrapped(owner, name, acc) for owner, name in targets]
        try:
            ecu, _ = build_ecu("observer")
            gc.collect()
            gc.freeze()
            gc.disable()
            t0 = time.perf_counter_ns()
            for j, inputs in enumerate(recorded):
                ecu.step(inputs, j)
            total = time.perf_counter_ns() - t0
        finally:
            gc.enable()
            gc.unfreeze()
            for u in undo:
                u()
        runs.append((total, acc))
    n = len(recorded)
    middle = sorted(runs, key=lambda r: r[0])[len(runs) // 2]  # the median replay
    return {
        "steps": n,
        "step_us": round(statistics.median(r[0] for r in runs) / n / 1e3, 1),
        "calls_per_step": {k: round(v[1] / n, 2) for k, v in middle[1].items()},
        "us_per_step": {k: round(v[0] / n / 1e3, 1) for k, v in middle[1].items()},
        "dot_calls_per_step": round(_dot_calls(recorded), 2),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=positive_int, default=3, help="replays (median)")
    ap.add_argument("--json", action="store_true", help="one JSON object as the last line")
    args = ap.parse_args(argv)
    out = measure(args.repeat)
    print(f"ECU step over {out['steps']} steps (load_reversals): {out['step_us']} us, of it")
    for key, us in out["us_per_step"].items():
        print(f"  {key:32s} {us:6.1f} us  ({out['calls_per_step'][key]} calls a step)")
    print(f"  ndarray.dot calls a step: {out['dot_calls_per_step']}")
    if args.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
