"""Run cases: one case -> one :class:`RunResult`, many cases through any Executor.

:func:`run_case` is a pure function of its case (seeded noise, in-process
lockstep closed loop of :mod:`hil.closed_loop`, metrics of :mod:`hil.metrics`).
:func:`run_cases` fans cases out through a ``concurrent.futures.Executor``
(a ``ProcessPoolExecutor`` here, or e.g. ``dask.distributed.Client(...)
.get_executor()`` for large sweeps) and puts every result back at its case's
index, so the output never depends on completion order.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, as_completed
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ecu.params import EcuParams
from hil.bench.bound import two_inertia_bound
from hil.bench.progress import Progress
from hil.bench.suite import Case, build_params, build_scenario, build_truck
from hil.closed_loop import ClosedLoopRun, run_closed_loop
from hil.metrics import manoeuvre_metrics, size_errors_after_reversals
from plant_sim.model import STICK
from plant_sim.runner import Trace, crossings

if TYPE_CHECKING:
    from ecu.core import Ecu
    from plant_sim.plant import Plant

SIZE_TOLERANCE = 0.05  # issue 4: size within 5 % of the true gap
SIZE_AFTER_REVERSALS = 5  # issue 4: ... after 5 load reversals
RECONVERGE_WITHIN = 10  # issue 4: back within 5 % within 10 reversals after a +30 % step
REVERSAL_WINDOW_S = 1.0  # metrics window after each reversal (reversals are 1.5 s apart)


@dataclass(frozen=True)
class CrossingRecord:
    """One true final-drive crossing (gap entered -> contact), pinion frame.

    ``bound_full_s``: least time at the same impact speed with the clutch's
    full capacity; ``bound_used_s``: the same with the largest clutch torque
    the controller actually transmitted during this crossing. Crossings that
    are not ``commanded`` are rebounds (the teeth bouncing apart after a hard
    contact, driven by shaft energy rather than the clutch): the bound does not
    apply to them, they are counted instead.
    """

    direction: int
    duration_s: float
    impact_speed_rad_s: float
    entry_speed_rad_s: float
    peak_clutch_torque_nm: float
    bound_full_s: float
    bound_used_s: float
    commanded: bool  # the first crossing after a demand sign change, towards the new sign
    locked_fraction: float  # share of the time in the gap with the clutch stuck (no slip)
    capacity_at_entry_nm: float  # clutch capacity when the gap opened
    #: |α̂ in use - α| / α, mean over the ECU cycles of the crossing (nan: none there):
    #: the half-gap the position observer pinned its contacts at, not the size estimate
    half_gap_in_use_error: float = math.nan


@dataclass(frozen=True)
class RunResult:
    """What a case produced. ``wall_s`` is timing: reported, never part of the tables."""

    case: Case
    manoeuvres: tuple[dict[str, float], ...]
    crossings: tuple[CrossingRecord, ...]
    size_errors: tuple[float, ...]  # |α̂ - α| / α after each true contact
    size_error_after_n: float  # after SIZE_AFTER_REVERSALS contacts (nan if fewer)
    reconverge_reversals: float  # after the scenario's gap-change event (nan if none)
    wall_s: float
    error: str | None = None  # the run raised: no metrics, listed on the page


def fingerprint(r: RunResult) -> str:
    """Exact text of everything a result contributes to the tables (repr is round-trip exact,
    and NaN compares equal as text), used to check determinism."""
    return repr(
        (
            r.error,
            r.case,
            r.manoeuvres,
            r.crossings,
            r.size_errors,
            r.size_error_after_n,
            r.reconverge_reversals,
        )
    )


def _slice(run: ClosedLoopRun, t0: float, t1: float) -> ClosedLoopRun:
    t = run.trace["t_s"]
    sel = (t >= t0) & (t < t1)
    tr = Trace(run.trace.channels, run.trace.data[sel], run.trace.scenario, run.trace.truck, 0)
    te = run.ecu["ecu_t_s"]
    se = (te >= t0) & (te < t1)
    ecu = {k: v[se] for k, v in run.ecu.items()}
    return ClosedLoopRun(run.scenario, run.controller, tr, ecu, run.ecu_period_s, run.truck)


def _demand_changes(run: ClosedLoopRun) -> list[float]:
    d = np.sign(run.trace["demand_nm"])
    t = run.trace["t_s"]
    return [float(t[k]) for k in np.flatnonzero(d[1:] != d[:-1]) + 1]


PHASES = {1: "crossing_phase_s", 2: "handback_phase_s", 3: "slow_ramp_s", 4: "fast_ramp_s"}
"""Time the controller spent in each non-contact phase (ecu.controllers.Phase), per manoeuvre."""


FALLBACK_MODES = {2: "baseline_mode_s", 3: "pass_through_mode_s"}
"""Time the ECU ran in a degraded controller mode (ecu.signals.ControllerMode) after start-up."""
STARTUP_S = 0.5  # the supervisor starts in pass-through and upgrades within ~0.4 s


def _with_phases(metrics: dict[str, float], run: ClosedLoopRun) -> dict[str, float]:
    phase = run.ecu["ecu_phase"]
    for value, key in PHASES.items():
        metrics[key] = float(np.count_nonzero(phase == value)) * run.ecu_period_s
    after = run.ecu["ecu_t_s"] >= STARTUP_S
    mode = run.ecu["ecu_mode"][after]
    for value, key in FALLBACK_MODES.items():
        n = np.count_nonzero(mode == value) if run.controller != "baseline" or value == 3 else 0
        metrics[key] = float(n) * run.ecu_period_s
    return metrics


def _manoeuvres(run: ClosedLoopRun, case: Case) -> list[dict[str, float]]:
    if not case.manoeuvre.bundled:
        return [_with_phases(manoeuvre_metrics(run).as_dict(), run)]
    out = []
    for t_change in _demand_changes(run):
        end = t_change + REVERSAL_WINDOW_S + 0.5
        if end > float(run.trace["t_s"][-1]):
            break
        sub = _slice(run, t_change - 0.5, end)
        out.append(_with_phases(manoeuvre_metrics(sub, window_s=REVERSAL_WINDOW_S).as_dict(), sub))
    return out


def _crossings(run: ClosedLoopRun, case: Case) -> list[CrossingRecord]:
    tr = run.trace
    t = tr["t_s"]
    dt = float(t[1] - t[0])
    pos = tr["fd_gap_position_rad"]
    half = tr["fd_half_gap_rad"]
    clutch = np.abs(tr["clutch_torque_nm"])
    changes = _demand_changes(run)
    signs = [int(np.sign(tr["demand_nm"][int(np.searchsorted(t, tc))])) for tc in changes]
    claimed: set[int] = set()
    out = []
    for c in crossings(tr):
        # commanded: the first crossing towards the sign of the latest demand change
        i = int(np.searchsorted(changes, c.start_s, side="right")) - 1
        commanded = i >= 0 and i not in claimed and signs[i] == c.direction
        if commanded:
            claimed.add(i)
        k0 = int(np.searchsorted(t, c.start_s))
        k1 = int(np.searchsorted(t, c.contact_s))
        if k1 <= k0 or k0 + 1 >= len(t):
            continue
        entry = max(0.0, c.direction * float(pos[k0 + 1] - pos[k0]) / dt)
        impact = abs(c.impact_speed_rad_s)
        peak = float(np.max(clutch[k0 : k1 + 1]))
        locked = float(np.mean(tr["clutch_mode"][k0:k1] == STICK))
        capacity = float(tr["clutch_capacity_nm"][k0])
        gear = int(tr["gear"][k0])
        speed = float(tr["vehicle_speed_m_s"][k0])
        kw = {
            "speed_m_s": speed,
            "grade_percent": case.manoeuvre.grade_percent,
            "half_gap_pinion_rad": float(half[k0]),
        }
        e = run.ecu
        inside = (e["ecu_t_s"] >= c.start_s) & (e["ecu_t_s"] <= c.contact_s)
        in_use = (
            float(
                np.mean(np.abs(e["ecu_half_gap_rad"][inside] / e["true_half_gap_rad"][inside] - 1))
            )
            if inside.any()
            else math.nan
        )
        full = two_inertia_bound(run.truck, gear, direction=c.direction, **kw)
        used = two_inertia_bound(
            run.truck, gear, direction=c.direction, clutch_torque_nm=max(peak, 1.0), **kw
        )
        out.append(
            CrossingRecord(
                direction=c.direction,
                duration_s=c.contact_s - c.start_s,
                impact_speed_rad_s=impact,
                entry_speed_rad_s=entry,
                peak_clutch_torque_nm=peak,
                bound_full_s=full.min_time_s(impact, entry),
                bound_used_s=used.min_time_s(impact, entry),
                commanded=commanded,
                locked_fraction=locked,
                capacity_at_entry_nm=capacity,
                half_gap_in_use_error=in_use,
            )
        )
    return out


def _gap_change_time(case: Case) -> float | None:
    if not case.manoeuvre.bundled:
        return None
    from plant_sim.scenario import load_scenario

    for ev in load_scenario(case.manoeuvre.kind).events:
        if ev.fd_half_gap_rad is not None:
            return ev.t_s
    return None


def _reconvergence(run: ClosedLoopRun, t_change: float) -> float:
    """Reversals (true contacts) after the gap change until the size is within tolerance."""
    from hil.metrics import contacts

    e = run.ecu
    t_e = e["ecu_t_s"]
    n = 0
    for t_c, _, _ in contacts(run):
        if t_c <= t_change:
            continue
        n += 1
        k = int(np.searchsorted(t_e, t_c + 0.4))
        if k >= len(t_e):
            break
        est, true = e["ecu_half_gap_estimate_rad"][k], e["true_half_gap_rad"][k]
        if abs(est - true) <= SIZE_TOLERANCE * true:
            return float(n)
    return math.inf


def simulate(
    case: Case,
    params: EcuParams | None = None,
    fault: object | None = None,
    after_step: Callable[[int, Ecu, Plant], None] | None = None,
) -> ClosedLoopRun:
    """The closed-loop run of a case (also used to draw representative traces); ``params``
    replaces the case's ECU calibration (experiments with values ``ecu_set`` cannot hold);
    ``fault`` and ``after_step``: :func:`hil.closed_loop.run_closed_loop`'s bus-view hook
    and probe."""
    truck = build_truck(case)
    scenario = build_scenario(case, truck)
    if params is None and case.ecu_set:
        params = build_params(case)
    return run_closed_loop(
        scenario,
        case.controller,  # type: ignore[arg-type]
        params=params,
        truck=truck,
        seed=case.seed,
        size_scale=case.size_scale,
        send_mass=case.send_mass,
        fault=fault,
        after_step=after_step,
    )


def run_case(case: Case) -> RunResult:
    """Run one case and reduce it to metrics (top-level so worker processes can import it).

    A run that raises gives a result with ``error`` set and no metrics, so one broken
    case (an extreme Monte Carlo truck, an ECU mid-change) cannot stop the page.
    """
    t0 = time.perf_counter()
    try:
        return _run_case(case, t0)
    except Exception as err:
        return RunResult(
            case,
            (),
            (),
            (),
            math.nan,
            math.nan,
            time.perf_counter() - t0,
            f"{type(err).__name__}: {err}",
        )


def _run_case(case: Case, t0: float) -> RunResult:
    run = simulate(case)
    size_errors = tuple(size_errors_after_reversals(run))
    after_n = (
        size_errors[SIZE_AFTER_REVERSALS - 1]
        if len(size_errors) >= SIZE_AFTER_REVERSALS
        else math.nan
    )
    t_change = _gap_change_time(case)
    reconv = _reconvergence(run, t_change) if t_change is not None else math.nan
    return RunResult(
        case=case,
        manoeuvres=tuple(_manoeuvres(run, case)),
        crossings=tuple(_crossings(run, case)),
        size_errors=size_errors,
        size_error_after_n=float(after_n),
        reconverge_reversals=reconv,
        wall_s=time.perf_counter() - t0,
    )


def run_cases(
    cases: Sequence[Case],
    executor: Executor | None = None,
    *,
    progress: Progress | None = None,
    fn: Callable[[Case], RunResult] = run_case,
) -> list[RunResult]:
    """Results in case order. ``executor`` None runs in this process, one after another."""
    results: list[RunResult | None] = [None] * len(cases)
    if executor is None:
        for i, case in enumerate(cases):
            results[i] = fn(case)
            if progress is not None:
                progress.update()
    else:
        futures = {executor.submit(fn, case): i for i, case in enumerate(cases)}
        for fut in as_completed(futures):
            results[futures[fut]] = fut.result()
            if progress is not None:
                progress.update()
    return [r for r in results if r is not None]
