"""The suite table does not depend on the executor or the order runs complete in."""

from __future__ import annotations

import math
import threading
from concurrent.futures import Executor, Future, ProcessPoolExecutor, ThreadPoolExecutor
from typing import Any

import pytest

from hil.bench.aggregate import METRICS, comparison_table
from hil.bench.runner import RunResult, fingerprint, run_case, run_cases
from hil.bench.suite import Case, Manoeuvre, for_controllers


def fake_run(case: Case) -> RunResult:
    """Deterministic stand-in for a closed-loop run (fast): metrics from the case alone."""
    h = case.seed % 1000
    k = {"baseline": 3.0, "observer": 1.0, "oracle": 0.9}[case.controller]
    m = {s.key: math.nan for s in METRICS}
    m.update(pp_torque_nm=k * (1000.0 + h), t90_s=0.1 + h * 1e-4 * k)
    return RunResult(case, (m,), (), (), math.nan, math.nan, wall_s=float(h))


class ReverseCompletionExecutor(Executor):
    """Runs every task in its own thread; task i finishes only after task i+1 has finished,
    so completion order is exactly the reverse of submission order."""

    def __init__(self, n: int) -> None:
        self._done = [threading.Event() for _ in range(n + 1)]
        self._done[n].set()
        self._i = 0
        self._pool = ThreadPoolExecutor(max_workers=n)

    def submit(self, fn: Any, /, *args: Any, **kwargs: Any) -> Future[Any]:
        i = self._i
        self._i += 1

        def task() -> Any:
            self._done[i + 1].wait(timeout=30)
            try:
                return fn(*args, **kwargs)
            finally:
                self._done[i].set()

        return self._pool.submit(task)

    def shutdown(self, wait: bool = True, **_: Any) -> None:
        self._pool.shutdown(wait=wait)


def tiny_cases() -> list[Case]:
    cases = []
    for gear in (4, 10, 13):
        for kind in ("tip_in", "tip_out"):
            cases += for_controllers("gears", f"{kind} g{gear}", manoeuvre=Manoeuvre(kind, gear))
    return cases


def test_results_come_back_in_case_order_whatever_the_completion_order() -> None:
    cases = tiny_cases()
    serial = run_cases(cases, None, fn=fake_run)
    with ReverseCompletionExecutor(len(cases)) as ex:
        reversed_ = run_cases(cases, ex, fn=fake_run)
    with ThreadPoolExecutor(max_workers=4) as ex:
        threaded = run_cases(cases, ex, fn=fake_run)
    assert [r.case for r in reversed_] == cases
    assert [fingerprint(r) for r in reversed_] == [fingerprint(r) for r in serial]
    assert comparison_table(reversed_) == comparison_table(serial) == comparison_table(threaded)


def test_progress_counts_every_result() -> None:
    import io

    from hil.bench.progress import Progress

    cases = tiny_cases()
    stream = io.StringIO()
    progress = Progress(len(cases), "t", stream=stream)
    with ThreadPoolExecutor(max_workers=3) as ex:
        run_cases(cases, ex, progress=progress, fn=fake_run)
    progress.close()
    assert progress.done == len(cases)
    assert stream.getvalue().splitlines()[-1].startswith(f"t: {len(cases)}/{len(cases)} runs")


@pytest.mark.slow
def test_real_closed_loop_table_is_identical_in_process_and_in_a_process_pool() -> None:
    """Two real situations x three controllers (~4 s): same table from either executor."""
    cases = for_controllers("gears", "tip_in g10", manoeuvre=Manoeuvre("tip_in", 10)) + (
        for_controllers("gears", "tip_out g10", manoeuvre=Manoeuvre("tip_out", 10, drive_nm=1200.0))
    )
    serial = run_cases(cases, None)
    with ProcessPoolExecutor(max_workers=2) as ex:
        pooled = run_cases(cases, ex)
    assert [fingerprint(r) for r in pooled] == [fingerprint(r) for r in serial]
    assert comparison_table(pooled) == comparison_table(serial)
    # and the controllers of one situation saw the same noise seed
    assert len({c.seed for c in cases[:3]}) == 1
    assert fingerprint(run_case(cases[0])) == fingerprint(serial[0])


def test_a_failing_case_is_reported_not_raised() -> None:
    bad = Case("gears", "no such truck", Manoeuvre("tip_in", 10), "observer", truck="no_such_truck")
    r = run_case(bad)
    assert r.error is not None and "no_such_truck" in r.error
    assert r.manoeuvres == () and r.crossings == ()
    assert fingerprint(r) == fingerprint(run_case(bad))
