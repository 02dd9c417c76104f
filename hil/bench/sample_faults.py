"""One bad or missing sample: what a single-cycle fault on one CAN speed does to the ECU.

Pulse-timing speed sensors and their CAN frames do glitch: a missed or doubled pulse
gives one sample far off, and a frame can be lost. :func:`sweep` puts a one-cycle spike
on each speed the observers read (engine, output shaft, both wheels: two amplitudes of
each sign) or drops the frame carrying it for one or two cycles (EEC1, ETC1, the wheel
speeds: the ECU holds the last values), at ten instants around the demand step (steady
contact 0.1 s before it; the unloading, gap and impact; the hand-back after), in the
gear 4 / gear 10 tip-in and tip-out acceptance manoeuvres at 40 t: closed-loop runs of
the observer ECU with sensor noise on (480 spike runs, 240 drop runs). A run is *hurt*
when an observer went invalid (the ECU then crosses on its baseline fallback), the
crossing's position RMS error rose more than 5 points of the gap over the clean run's,
or a contact was flagged more than a cycle off. ``bench/spike_faults.py`` prints it;
``hil bench`` puts both on the results page.
"""

from __future__ import annotations

import math
from collections import Counter
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import replace
from typing import Any

SIGNALS: dict[str, tuple[str, ...]] = {
    "engine": ("engine_speed_rad_s",),
    "output_shaft": ("output_shaft_speed_rad_s",),
    "wheels": ("wheel_speed_left_rad_s", "wheel_speed_right_rad_s"),
}
#: spike sizes per signal, rad/s at the sensor: ~50x and ~300x the engine speed noise, a
#: few and ~20 pulse-timing quanta at the output shaft, 0.2 and 1 rad/s at the wheels
AMPLITUDES: dict[str, tuple[float, float]] = {
    "engine": (5.0, 30.0),
    "output_shaft": (0.5, 3.0),
    "wheels": (0.2, 1.0),
}
#: the frames a drop loses, and the inputs each carries
FRAMES: dict[str, tuple[str, ...]] = {
    "EEC1": ("engine_speed_rad_s", "engine_torque_nm", "demand_torque_nm"),
    "ETC1": ("output_shaft_speed_rad_s",),
    "wheels": ("wheel_speed_left_rad_s", "wheel_speed_right_rad_s"),
}
DROP_CYCLES = (1, 2)
MANOEUVRES = ("tip_in g4 40t", "tip_out g4 40t", "tip_in g10 40t", "tip_out g10 40t")
#: ECU cycles (10 ms) of the spike; the demand steps at cycle 100
CYCLES = (90, 100, 102, 104, 106, 108, 111, 115, 120, 130)
RMS_MARGIN = 0.05  # of the gap, over the clean run's RMS


def phase(cycle: int) -> str:
    """Where the spike falls, by its cycle (the demand steps at cycle 100)."""
    if cycle < 100:
        return "steady contact"
    if cycle <= 108:
        return "unloading, gap, impact"
    return "hand-back"


def _run(job: tuple[str, str, float, int | None]) -> tuple[Any, ...]:
    import numpy as np

    from ecu.signals import EcuInputs, Fault
    from hil.closed_loop import acceptance_case, run_closed_loop
    from hil.metrics import observer_errors

    label, signal, rad_s, at = job
    case = acceptance_case(label)

    def spike(cycle: int, inputs: EcuInputs) -> EcuInputs:
        if signal in FRAMES:  # a drop of rad_s cycles (the frame not received)
            if at is None or not at <= cycle < at + rad_s:
                return inputs
            return replace(inputs, **dict.fromkeys(FRAMES[signal]))
        if cycle != at:
            return inputs
        return replace(inputs, **{f: getattr(inputs, f) + rad_s for f in SIGNALS[signal]})

    run = run_closed_loop(
        case.scenario, "observer", truck=case.truck, fault=None if at is None else spike
    )
    faults = run.ecu["ecu_faults"].astype(int)
    bad = int(Fault.SIZE_OBSERVER_INVALID | Fault.POSITION_OBSERVER_INVALID)
    rms, delay = observer_errors(run)
    return label, signal, rad_s, at, int(np.count_nonzero(faults & bad)), rms, delay


def sweep(
    workers: int = 2, drops: bool = False, executor: Executor | None = None
) -> dict[str, Any]:
    """Every spike (or, with ``drops``, every frame drop) run and its verdict: ``runs``,
    ``hurt``, ``invalid`` (hurt through the baseline fallback), ``by_signal``,
    ``by_phase``, ``cases`` (every hurt run)."""
    if drops:
        jobs = [
            (label, frame, float(n), at)
            for label in MANOEUVRES
            for frame in FRAMES
            for n in DROP_CYCLES
            for at in CYCLES
        ]
    else:
        jobs = [
            (label, signal, sign * amp, at)
            for label in MANOEUVRES
            for signal, amps in AMPLITUDES.items()
            for amp in amps
            for sign in (1.0, -1.0)
            for at in CYCLES
        ]
    ex = executor or ProcessPoolExecutor(workers)
    try:
        clean = {r[0]: r[5] for r in ex.map(_run, [(m, "engine", 0.0, None) for m in MANOEUVRES])}
        results = list(ex.map(_run, jobs, chunksize=4))
    finally:
        if executor is None:
            ex.shutdown()
    hurt = []
    for label, signal, rad_s, at, invalid, rms, delay in results:
        worse = not rms <= clean[label] + RMS_MARGIN  # NaN counts as hurt
        if invalid or worse or not delay <= 1.0:
            hurt.append(
                {
                    "manoeuvre": label,
                    "signal": signal,
                    ("cycles" if drops else "rad_s"): int(rad_s) if drops else rad_s,
                    "cycle": at,
                    "invalid_cycles": invalid,
                    "rms": round(rms, 4),
                    "clean_rms": round(clean[label], 4),
                    "delay_cycles": delay if math.isfinite(delay) else None,
                }
            )
    return {
        "runs": len(results),
        "hurt": len(hurt),
        "invalid": sum(1 for h in hurt if h["invalid_cycles"]),
        "by_signal": dict(Counter(h["signal"] for h in hurt)),
        "by_phase": dict(Counter(phase(h["cycle"]) for h in hurt)),
        "cases": hurt,
    }


#: ECU variants and sensor seeds of the clean-run check of the engine-speed screen
CLEAN_VARIANTS = ("nominal", "inertia_+10%", "inertia_-10%", "stiffness_+10%", "stiffness_-10%")
CLEAN_SEEDS = (0, 1, 2)
#: the screen's margins at their tightest still holding nothing in clean runs: torque
#: margin, capacity factor, speed slack (rad/s; ~6σ of the engine-speed noise difference)
TIGHT_SCREEN = (1.0, 1.0, 0.3)


def _clean_job(job: tuple[str, str, int, str, bool]) -> tuple[int, int]:
    """(ECU steps, engine samples the screen held) of one clean closed-loop run: cycles
    flagged RANGE_INPUT while every input was inside its range (a range fault proper is
    the monitor's: a gear 4 tip-in's engine passes 500 rad/s by the end of its run)."""
    import numpy as np

    from ecu.signals import EcuInputs, Fault
    from hil.bench.runner import simulate
    from hil.bench.suite import build_params, full_suite
    from hil.closed_loop import acceptance_case, ecu_variant, run_closed_loop
    from plant_sim.scenario import load_scenario

    kind, name, seed, controller, tight = job
    params, _ = ecu_variant(name if kind == "acceptance" else "nominal")
    if kind == "suite":
        case = full_suite()[seed]
        params = build_params(case) if case.ecu_set else params
    if tight:
        sp = replace(
            params.supervisor,
            engine_screen_torque_margin_nm=TIGHT_SCREEN[0],
            engine_screen_capacity_factor=TIGHT_SCREEN[1],
            engine_screen_speed_margin_rad_s=TIGHT_SCREEN[2],
        )
        params = replace(params, supervisor=sp)
    v_max, t_max = params.supervisor.max_speed_rad_s, params.supervisor.max_torque_nm
    in_range: list[bool] = []

    def watch(cycle: int, inputs: EcuInputs) -> EcuInputs:
        speeds = (
            inputs.engine_speed_rad_s,
            inputs.output_shaft_speed_rad_s,
            inputs.wheel_speed_left_rad_s,
            inputs.wheel_speed_right_rad_s,
        )
        torques = (inputs.engine_torque_nm, inputs.demand_torque_nm)
        in_range.append(
            all(v is None or abs(v) <= v_max for v in speeds)
            and all(t is None or abs(t) <= t_max for t in torques)
        )
        return inputs

    if kind == "acceptance":
        label, ctl = controller.split("|")
        acc = acceptance_case(label)
        run = run_closed_loop(
            acc.scenario,
            ctl,  # type: ignore[arg-type]
            params=params,
            truck=acc.truck,
            seed=seed,
            fault=watch,
        )
    elif kind == "scenario":
        run = run_closed_loop(load_scenario(name), "observer", params=params, fault=watch)
    else:
        run = simulate(case, params, fault=watch)
    faults = run.ecu["ecu_faults"].astype(int)
    flagged = (faults & int(Fault.RANGE_INPUT)) != 0
    return len(faults), int(np.count_nonzero(flagged & np.asarray(in_range[: len(faults)])))


def clean_holds(workers: int = 2, tight: bool = False) -> dict[str, int]:
    """The engine-speed screen on clean runs (sensor noise only): ``steps`` and ``held``
    over the acceptance cases (observer and baseline ECUs) for :data:`CLEAN_VARIANTS` x
    :data:`CLEAN_SEEDS`, every bundled scenario and the whole ``hil bench`` suite; with
    ``tight``, the screen's margins at :data:`TIGHT_SCREEN`. A held sample here is a
    false alarm."""
    from hil.bench.suite import full_suite
    from hil.closed_loop import acceptance_cases
    from plant_sim.scenario import bundled_scenarios

    jobs: list[tuple[str, str, int, str, bool]] = [
        ("acceptance", v, seed, f"{c.label}|{ctl}", tight)
        for v in CLEAN_VARIANTS
        for seed in CLEAN_SEEDS
        for c in acceptance_cases(quick=False)
        for ctl in ("observer", "baseline")
    ]
    jobs += [("scenario", name, 0, "observer", tight) for name in bundled_scenarios()]
    jobs += [("suite", "", i, "", tight) for i in range(len(full_suite()))]
    with ProcessPoolExecutor(workers) as ex:
        results = list(ex.map(_clean_job, jobs, chunksize=8))
    return {
        "runs": len(results),
        "steps": sum(r[0] for r in results),
        "held": sum(r[1] for r in results),
    }


def _guard_job(job: tuple[int, str, str, float]) -> tuple[int, int, int, int]:
    from ecu.core import Ecu
    from hil.bench.runner import simulate
    from hil.bench.suite import scan_case
    from plant_sim.plant import Plant

    gear, truck, kind, level = job
    seen: list[Ecu] = []

    def probe(cycle: int, ecu: Ecu, plant: Plant) -> None:
        if not seen:
            seen.append(ecu)

    run = simulate(scan_case(kind, gear, truck, level, "observer"), after_step=probe)
    guard = seen[0].spike_guard
    return len(run.ecu["ecu_t_s"]), guard.copies, guard.holds, guard.reinstated


def guard_counts(workers: int = 2) -> dict[str, int]:
    """The spike guard (ecu.spike_guard) on clean runs, sensor noise only: over the gear
    scan's observer runs (bench/gear_scan.py: gears 1-14, 15/40/60 t, tip-in and tip-out
    from 1000, 1500 and 2000 Nm), the ECU ``steps``, the cycles whose state was copied
    before the step (``copies``), the cycles ``held`` and how many of those the next
    sample showed real (``reinstated``); and the same three on ``load_reversals`` as
    `ecu bench` replays it (``reversals_*``)."""
    from ecu.commands.bench import record_inputs
    from hil.closed_loop import build_ecu

    jobs = [
        (gear, truck, kind, level)
        for truck in ("light_15t", "default_40t", "heavy_60t")
        for gear in range(1, 15)
        for kind in ("tip_in", "tip_out")
        for level in (1000.0, 1500.0, 2000.0)
    ]
    with ProcessPoolExecutor(workers) as ex:
        results = list(ex.map(_guard_job, jobs, chunksize=8))
    ecu, _ = build_ecu("observer")
    recorded = record_inputs("load_reversals")
    for j, inputs in enumerate(recorded):
        ecu.step(inputs, j)
    g = ecu.spike_guard
    return {
        "runs": len(results),
        "steps": sum(r[0] for r in results),
        "copies": sum(r[1] for r in results),
        "held": sum(r[2] for r in results),
        "reinstated": sum(r[3] for r in results),
        "reversals_steps": len(recorded),
        "reversals_copies": g.copies,
        "reversals_held": g.holds,
        "reversals_reinstated": g.reinstated,
    }
