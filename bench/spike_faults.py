"""One bad speed sample: what a single-cycle spike on one CAN speed signal does to the ECU.

Pulse-timing speed sensors and their CAN frames do glitch: a missed or doubled pulse
gives one sample far off. This sweeps a one-cycle spike on each speed the observers read
(engine, output shaft, both wheels) over two amplitudes of each sign, ten instants around
the demand step (steady contact 0.1 s before it; the unloading, gap and impact; the
hand-back after) and the four gear 4 / gear 10 tip-in and tip-out acceptance manoeuvres
at 40 t, 480 closed-loop runs of the observer ECU with sensor noise on. A run is *hurt*
when an observer went invalid (the ECU then crosses on its baseline fallback), the
crossing's position RMS error rose more than 5 points of the gap over the clean run's,
or a contact was flagged more than a cycle off.

    .venv/bin/python bench/spike_faults.py [--json]
    .venv/bin/python bench/spike_faults.py --drops [--json]

About 50 s on 2 cores. ``--drops``: instead of spikes, the frame carrying each speed
(EEC1: engine speed and torques; ETC1: output shaft; the wheel-speed frame: both
wheels) is not received for one or two cycles from the same ten instants (240 runs,
about 25 s); the ECU holds the last values. ``--json`` prints one JSON object as the
last line: ``runs``, ``hurt`` (count), ``invalid`` (count), ``by_signal`` {signal or
frame: hurt}, ``by_phase`` {phase: hurt}, ``cases`` (every hurt run: manoeuvre,
signal, rad_s (spikes) or cycles (drops), cycle, invalid cycles, rms, clean rms,
delay). docs/observer-model.md ("Speed spikes") quotes it.
"""

from __future__ import annotations

import argparse
import json
import math
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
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


def sweep(workers: int = 2, drops: bool = False) -> dict[str, Any]:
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
    with ProcessPoolExecutor(workers) as ex:
        clean = {r[0]: r[5] for r in ex.map(_run, [(m, "engine", 0.0, None) for m in MANOEUVRES])}
        results = list(ex.map(_run, jobs, chunksize=4))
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true", help="one JSON object as the last line")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--drops", action="store_true", help="frames not received, not spikes")
    args = ap.parse_args()
    out = sweep(args.workers, args.drops)
    what = "frames dropped for 1 or 2 cycles" if args.drops else "one-cycle speed spikes"
    print(
        f"{what}: {out['hurt']} of {out['runs']} runs hurt "
        f"({out['invalid']} with an observer invalid: baseline fallback)"
    )
    groups = FRAMES if args.drops else SIGNALS
    runs_per_signal = out["runs"] // len(groups)
    for signal in groups:
        print(f"  {signal:13s} {out['by_signal'].get(signal, 0):3d} of {runs_per_signal}")
    for name in ("steady contact", "unloading, gap, impact", "hand-back"):
        print(f"  {name:23s} {out['by_phase'].get(name, 0):3d}")
    print("worst (position RMS / gap):")
    for h in sorted(out["cases"], key=lambda h: -h["rms"])[:10]:
        size = f"{h['cycles']} cycles" if args.drops else f"{h['rad_s']:+6.1f} rad/s"
        print(
            f"  {h['manoeuvre']:16s} {h['signal']:13s} {size} at cycle "
            f"{h['cycle']:3d}: {100 * h['rms']:5.1f} % (clean {100 * h['clean_rms']:.1f} %), "
            f"invalid {h['invalid_cycles']} cycles, delay {h['delay_cycles']}"
        )
    if args.json:
        print(json.dumps(out))


if __name__ == "__main__":
    main()
