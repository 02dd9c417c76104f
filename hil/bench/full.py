"""`hil bench` (full): suite + sweeps + Monte Carlo + system figures -> docs/results.md.

:func:`run_full_bench` is the one entry point: it builds the case list (a pure
function of the configuration), runs it through the given executor, draws the
figures, writes the page and returns the JSON summary (keys documented on the
page and in :data:`JSON_KEYS`).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ecu.params import load_params
from hil.bench import (
    aggregate,
    plots,
    sample_faults,
    sweep,
    system,
    targets,
    torque_report,
    tradeoff,
)
from hil.bench.progress import Progress
from hil.bench.runner import RunResult, fingerprint, run_case, run_cases, simulate
from hil.bench.suite import Case, Manoeuvre, full_suite, quick_suite
from plant_sim.params import load_truck

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_PAGE = REPO_ROOT / "docs" / "results.md"
DEFAULT_IMG = REPO_ROOT / "docs" / "img" / "results"
NOMINAL_SITUATIONS = ("tip_in g10 (2.01) 40t", "tip_out g10 (2.01) 40t")
SHAPED_SITUATION = "tip_in g4 (9.16) 40t, shaped hand-back"

JSON_KEYS: dict[str, str] = {
    "command": "the command line that produced the page",
    "commit": "git commit of the tree (with -dirty when it had local changes)",
    "runs": "closed-loop runs executed (suite + sweeps + Monte Carlo)",
    "wall_s": "wall time of the whole bench, s",
    "workers": "executor workers (ProcessPoolExecutor) used",
    "headline": "{controller: {metric: {median, worst}}} over the acceptance groups "
    "(gears, mass), SI units as in hil/metrics.py",
    "suite": "the same over every suite group",
    "ratios": "{pp_observer_over_baseline, t90_observer_over_baseline, "
    "pp_observer_over_oracle}: {median, worst} of per-situation ratios (acceptance groups)",
    "bound": "{controller: {median, worst, n} of time in the gap / bound at full clutch "
    "capacity over commanded crossings}",
    "bound_used": "the same against the bound at the peak clutch torque the controller "
    "transmitted in each crossing (missing: impact speed unreachable with that torque)",
    "rebounds": "{controller: {rebounds, manoeuvres}}: crossings that were not commanded "
    "(teeth bouncing apart after a contact)",
    "targets": "[{key, source, target, measured, met, diagnosis}] for every target on the page",
    "monte_carlo": "{trucks, observer_wins_pp: trucks where observer p-p < baseline p-p}",
    "handback_tradeoff": "{situation: [{rate_wheel_nm_per_s, pp_cut, t90_ratio}]}: the "
    "observer's hand-back rate sweep against the baseline of the same situation",
    "system": "{figure name: {values..., target, meets, source, error}}",
    "deterministic_recheck": "true when re-running sample cases in this process gave "
    "results identical to the executor's",
    "failed_runs": "[{case, error}] runs that raised (left out of every table; the command "
    "then exits with status 1)",
    "sample_faults": "{spikes, drops}: {runs, hurt, invalid, by_signal, by_phase, cases} of the "
    "one-bad-or-missing-sample sweeps (hil/bench/sample_faults.py; null with --small)",
    "torque_report": "{error: {gain, offset_nm, mass_factor, torque_resolution_pct, "
    "cut_median, cut_worst, t90_ratio_worst, rms_fraction_worst, rms_fraction_median, "
    "contact_delay_cycles_worst, invalid_runs, learned_compliance_scale, "
    "learned_engine_inertia_scale, worst_rms_case}}: the 12 acceptance manoeuvres with "
    "EEC1's torques off by a gain or an offset, or at 1 % (no SPN 4154), or the mass "
    "estimate off or not sent (hil/bench/torque_report.py; null with --small)",
}


@dataclass
class BenchConfig:
    page: Path = DEFAULT_PAGE
    img_dir: Path = DEFAULT_IMG
    workers: int = 2
    monte_carlo: int = 60
    monte_carlo_seed: int = 2017
    include_bus: bool = True
    small: bool = False  # tiny suite (development): quick_suite, short sweeps, 4 MC trucks
    command: str = "hil bench"
    executor: Executor | None = None  # None: ProcessPoolExecutor(workers)
    extra: dict[str, Any] = field(default_factory=dict)


def _commit() -> str:
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=REPO_ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        # the bench's own outputs do not make the tree dirty
        dirty = subprocess.run(
            [
                "git",
                "status",
                "--porcelain",
                "--untracked-files=no",
                "--",
                ".",
                ":!docs/results.md",
                ":!docs/img/results",
            ],
            cwd=REPO_ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        return rev + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def build_cases(cfg: BenchConfig) -> tuple[list[Case], list[Case], list[Case]]:
    if cfg.small:
        return (
            quick_suite(),
            sweep.sweep_cases(
                gears=(10,), size_errors=(-0.3, 0.0, 0.3), factors=(0.9, 1.1), noise_scales=(0, 4)
            )
            + tradeoff.tradeoff_cases(gears=(4,), rates=(120_000.0, 360_000.0)),
            sweep.monte_carlo_cases(4, cfg.monte_carlo_seed),
        )
    return (
        full_suite(),
        sweep.sweep_cases() + tradeoff.tradeoff_cases(),
        sweep.monte_carlo_cases(cfg.monte_carlo, cfg.monte_carlo_seed),
    )


def _stat_dict(s: aggregate.Stat) -> dict[str, float | None]:
    def clean(v: float) -> float | None:
        return v if math.isfinite(v) else None

    return {"median": clean(s.median), "worst": clean(s.worst), "n": s.n, "missing": s.missing}


def _per_controller_json(results: list[RunResult], groups: Any) -> dict[str, Any]:
    agg = aggregate.per_controller(results, groups)
    return {c: {k: _stat_dict(s) for k, s in m.items()} for c, m in agg.items()}


def is_nominal(r: RunResult) -> bool:
    """The nominal situation: default 40 t truck, gear 10, tip-in or tip-out, nothing varied."""
    c = r.case
    return (
        c.truck == "default_40t"
        and not c.manoeuvre.bundled
        and c.manoeuvre.gear == 10
        and c.manoeuvre.grade_percent == 0.0
        and not c.truck_scale
        and not c.truck_set
        and c.noise_scale == 1.0
        and c.size_scale == 1.0
        and c.group == "gears"
    )


def bound_stats(results: list[RunResult], used: bool = False) -> dict[str, aggregate.Stat]:
    """Per controller: time in the gap / bound over commanded crossings.

    ``used`` False: the bound at the clutch's full capacity; True: the bound at the peak
    clutch torque the controller transmitted in that crossing (NaN, counted as missing,
    when the rigid model cannot reach the impact speed with that torque).
    """
    out = {}
    for c in ("baseline", "observer", "oracle"):
        vals = []
        for r in results:
            if r.case.controller != c:
                continue
            for x in r.crossings:
                b = x.bound_used_s if used else x.bound_full_s
                if x.commanded:
                    vals.append(x.duration_s / b if math.isfinite(b) and b > 0 else math.nan)
        out[c] = aggregate.stat(vals)
    return out


def rebounds(results: list[RunResult]) -> dict[str, tuple[int, int]]:
    """Per controller: (rebound crossings, manoeuvres) — the teeth bouncing apart again."""
    return {
        c: (
            sum(
                1 for r in results if r.case.controller == c for x in r.crossings if not x.commanded
            ),
            sum(len(r.manoeuvres) for r in results if r.case.controller == c),
        )
        for c in ("baseline", "observer", "oracle")
    }


def _recheck(results: list[RunResult], every: int = 50) -> bool:
    """Re-run a sample of cases in this process; their results must equal the executor's."""
    return all(fingerprint(run_case(r.case)) == fingerprint(r) for r in results[::every])


def representative_traces(img_dir: Path) -> list[tuple[str, Path | None, str]]:
    """Re-simulate a few situations (cheap) and draw thesis-style trace figures.

    A situation whose run raises gets no figure (path None) and the error as its caption.
    """
    specs: list[tuple[str, str, list[Case], tuple[float, float]]] = []
    for name, situation, m, window in (
        ("tip_in_g10", NOMINAL_SITUATIONS[0], Manoeuvre("tip_in", 10), (0.8, 2.8)),
        (
            "tip_out_g10",
            NOMINAL_SITUATIONS[1],
            Manoeuvre("tip_out", 10, drive_nm=1200.0),
            (0.8, 2.8),
        ),
        # the shaped hand-back (two pushes on the slipping driveline's mode) against the
        # baseline's fast ramp, where the ramp hand-back was 1.6x slower than the baseline
        ("tip_in_g4", SHAPED_SITUATION, Manoeuvre("tip_in", 4, drive_nm=1500.0), (0.8, 3.3)),
    ):
        cases = [Case("gears", situation, m, c) for c in ("baseline", "observer", "oracle")]
        specs.append((name, situation, cases, window))
    for name, duration in (("load_reversals", 16.0), ("wear_step", 34.0)):
        case = Case("reversals", name, Manoeuvre(name), "observer")
        specs.append((name, f"{name} (observer)", [case], (0.0, duration)))
    out: list[tuple[str, Path | None, str]] = []
    for name, title, cases, window in specs:
        try:
            runs = [simulate(c) for c in cases]
            path = plots.plot_traces(runs, img_dir / f"trace_{name}.png", window, title)
            out.append((name, path, title))
        except Exception as err:  # the page says what is missing instead of stopping
            out.append(
                (name, None, f"{title}: no trace, the run raised {type(err).__name__}: {err}")
            )
    return out


def run_full_bench(cfg: BenchConfig) -> dict[str, Any]:
    """Run everything, write the page and its figures, return the JSON summary."""
    from hil.bench import page

    t_start = time.perf_counter()
    commit = _commit()  # before anything is written
    suite_cases, sweep_cases, mc_cases = build_cases(cfg)
    cases = suite_cases + sweep_cases + mc_cases
    progress = Progress(len(cases), "hil bench")
    own = cfg.executor is None
    executor = cfg.executor or ProcessPoolExecutor(max_workers=cfg.workers)
    try:
        results = run_cases(cases, executor, progress=progress)
    finally:
        progress.close()
        if own:
            executor.shutdown()
    n_suite, n_sweep = len(suite_cases), len(sweep_cases)
    failed = [r for r in results if r.error is not None]
    # analyses see only runs that produced metrics; failures are listed on the page
    suite_res = [r for r in results[:n_suite] if r.error is None]
    sweep_res = [r for r in results[n_suite : n_suite + n_sweep] if r.error is None]
    mc_res = [r for r in results[n_suite + n_sweep :] if r.error is None]
    sim_s = sum(_sim_seconds(r) for r in results)
    worker_wall = sum(r.wall_s for r in results)
    sample = torques = None
    if not cfg.small:
        print("hil bench: one bad or missing sample (720 runs)", file=sys.stderr)
        own_faults = cfg.executor is None
        ex = cfg.executor or ProcessPoolExecutor(max_workers=cfg.workers)
        try:
            sample = {
                "spikes": sample_faults.sweep(executor=ex),
                "drops": sample_faults.sweep(drops=True, executor=ex),
            }
            print("hil bench: the torque report and mass estimate off (275 runs)", file=sys.stderr)
            torques = torque_report.study(executor=ex)
        finally:
            if own_faults:
                ex.shutdown()
    print("hil bench: re-checking determinism, system figures, plots", file=sys.stderr)
    deterministic = _recheck(results)
    figures = system.system_figures(include_bus=cfg.include_bus)
    figures.insert(3, system.in_process_speed(sim_s, worker_wall, len(results)))
    cfg.img_dir.mkdir(parents=True, exist_ok=True)
    truck = load_truck("default_40t")
    plots.plot_bound(
        suite_res,
        truck,
        10,
        _bound_torques(truck),
        cfg.img_dir / "bound.png",
        is_nominal,
    )
    plots.plot_sweeps(sweep_res, cfg.img_dir / "sweeps.png")
    plots.plot_monte_carlo(mc_res, cfg.img_dir / "monte_carlo.png")
    calibrated_rate = load_params().observer_controller.handback_rate_wheel_nm_per_s
    plots.plot_tradeoff(sweep_res, cfg.img_dir / "tradeoff.png", calibrated_rate)
    traces = representative_traces(cfg.img_dir)
    tgs = (
        targets.control_targets(suite_res + sweep_res)
        + targets.observer_targets(suite_res)
        + targets.system_targets(figures)
    )
    wall = time.perf_counter() - t_start
    tgs.append(targets.runtime_target(wall))
    wins = sweep.monte_carlo_wins(mc_res)
    summary: dict[str, Any] = {
        "command": cfg.command,
        "commit": commit,
        "runs": len(results),
        "wall_s": wall,
        "workers": cfg.workers if own else None,
        "headline": _per_controller_json(suite_res, targets.ACCEPTANCE_GROUPS),
        "suite": _per_controller_json(suite_res, None),
        "ratios": {
            name: _stat_dict(
                aggregate.stat(
                    aggregate.paired_ratios(suite_res, key, a, b, targets.ACCEPTANCE_GROUPS)
                )
            )
            for name, key, a, b in (
                ("pp_observer_over_baseline", "pp_torque_nm", "observer", "baseline"),
                ("t90_observer_over_baseline", "t90_s", "observer", "baseline"),
                ("pp_observer_over_oracle", "pp_torque_nm", "observer", "oracle"),
            )
        },
        "bound": {c: _stat_dict(s) for c, s in bound_stats(suite_res).items()},
        "bound_used": {c: _stat_dict(s) for c, s in bound_stats(suite_res, True).items()},
        "rebounds": {
            c: {"rebounds": a, "manoeuvres": b} for c, (a, b) in rebounds(suite_res).items()
        },
        "targets": [t.__dict__ for t in tgs],
        "monte_carlo": {"trucks": wins[1], "observer_wins_pp": wins[0]},
        "handback_tradeoff": {
            situation: [
                {"rate_wheel_nm_per_s": rate, "pp_cut": cut, "t90_ratio": ratio}
                for rate, cut, ratio in points
            ]
            for situation, points in tradeoff.frontier(sweep_res).items()
        },
        "system": {f.name: _figure_json(f) for f in figures},
        "deterministic_recheck": deterministic,
        "failed_runs": [{"case": r.case.key, "error": r.error} for r in failed],
        "sample_faults": sample,
        "torque_report": torques,
    }
    text = page.render(
        cfg=cfg,
        summary=summary,
        suite=suite_res,
        sweeps=sweep_res,
        monte_carlo=mc_res,
        figures=figures,
        targets=tgs,
        traces=traces,
        sim_s=sim_s,
        worker_wall_s=worker_wall,
    )
    cfg.page.parent.mkdir(parents=True, exist_ok=True)
    cfg.page.write_text(text, encoding="utf-8")
    return summary


def _bound_torques(truck: Any) -> tuple[float, ...]:
    """Allowed clutch torques drawn in the bound plot: the crossing law's min and cap, full."""
    from hil.bench.bound import crossing_law_torques

    return (*crossing_law_torques(), truck.clutch.max_torque_nm)


def _figure_json(f: system.Figure) -> dict[str, Any]:
    extra = {"target": f.target, "meets": f.meets, "source": f.source, "error": f.error}
    return {**f.values, **extra}


def _sim_seconds(r: RunResult) -> float:
    from hil.bench.suite import MANOEUVRE_DURATION_S

    if r.case.manoeuvre.bundled:
        from plant_sim.scenario import load_scenario

        return load_scenario(r.case.manoeuvre.kind).duration_s
    return MANOEUVRE_DURATION_S


def default_workers() -> int:
    return min(2, os.cpu_count() or 1)
