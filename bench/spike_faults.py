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
    .venv/bin/python bench/spike_faults.py --clean-holds [--tight] [--json]
    .venv/bin/python bench/spike_faults.py --guard-counts [--json]

About 50 s on 2 cores. ``--drops``: instead of spikes, the frame carrying each speed
(EEC1: engine speed and torques; ETC1: output shaft; the wheel-speed frame: both wheels)
is not received for one or two cycles from the same ten instants (240 runs, about 25 s);
the ECU holds the last values. ``--clean-holds``: no faults at all, the engine-speed
screen's false alarms on clean runs (hil.bench.sample_faults.clean_holds; ``--tight``
with its margins at their tightest; about a minute). ``--guard-counts``: no faults
either, what the spike guard (ecu.spike_guard) copies, holds and takes back over the
gear scan's observer runs and ``load_reversals`` (about 30 s). ``--json`` prints one JSON object
as the last line: ``runs``, ``hurt`` (count), ``invalid`` (count), ``by_signal`` {signal
or frame: hurt}, ``by_phase`` {phase: hurt}, ``cases`` (every hurt run: manoeuvre,
signal, rad_s (spikes) or cycles (drops), cycle, invalid cycles, rms, clean rms, delay).
docs/observer-model.md ("Speed spikes") quotes it.
"""

from __future__ import annotations

import argparse
import json

from dbc.arguments import whole_number
from hil.bench.sample_faults import FRAMES, SIGNALS, clean_holds, guard_counts, sweep

#: --workers: as hil bench's (1-64 processes; 0 made ProcessPoolExecutor raise)
WORKERS = whole_number(1, 64)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true", help="one JSON object as the last line")
    ap.add_argument("--workers", type=WORKERS, default=2, help="worker processes, 1-64")
    ap.add_argument("--drops", action="store_true", help="frames not received, not spikes")
    ap.add_argument(
        "--clean-holds",
        action="store_true",
        help="no faults: count the engine samples the screen holds in clean runs (false alarms)",
    )
    ap.add_argument("--tight", action="store_true", help="with --clean-holds: tightest margins")
    ap.add_argument(
        "--guard-counts",
        action="store_true",
        help="no faults: what the spike guard copies and holds on clean runs",
    )
    args = ap.parse_args()
    if args.guard_counts:
        counts = guard_counts(args.workers)
        print(
            f"spike guard on clean runs: {counts['runs']} gear scan runs, {counts['steps']} "
            f"ECU steps, {counts['copies']} copied, {counts['held']} held, "
            f"{counts['reinstated']} of them taken back; load_reversals: "
            f"{counts['reversals_steps']} steps, {counts['reversals_copies']} copied, "
            f"{counts['reversals_held']} held, {counts['reversals_reinstated']} taken back"
        )
        if args.json:
            print(json.dumps(counts))
        return
    if args.clean_holds:
        held = clean_holds(args.workers, args.tight)
        margins = "tightest margins" if args.tight else "calibrated margins"
        print(
            f"engine-speed screen on clean runs ({margins}): {held['held']} samples held "
            f"in {held['steps']} ECU steps of {held['runs']} runs"
        )
        if args.json:
            print(json.dumps(held))
        return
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
