"""The ECU's memory over a long drive: does anything grow cycle by cycle?

A vehicle gateway PC runs ``ecu run`` for days (8.6 million cycles a day at 10 ms), so a
list that gains one entry a cycle, a cache keyed by cycle or a histogram that keeps its
samples would end the process, slowly, on the truck. This bench drives the ECU's runtime
object (``ecu.shell.EcuShell``: the CAN decoder, the input parser and the core, built as
``ecu run`` builds them) through hours of bus traffic and prints what it holds:

1. One ``load_reversals`` drive (16 s, ten load reversals) is run in lockstep on an
   in-process python-can ``virtual`` bus: the plant node and an ECU thread, as
   ``tests/runtime`` wire them; every frame the plant sends is recorded.
2. A fresh shell is fed those frames lap after lap, the SimTick cycle numbers counting
   on (the ECU sees each lap's end jump back to the drive's start: a speed step its
   input screens and observers must ride out, so the fault paths run too), for
   ``--minutes`` of simulated driving.
3. Every ``--every-min`` simulated minutes, after a full garbage collection: the blocks
   Python's allocator holds (``sys.getallocatedblocks``), the tracked objects
   (``gc.get_objects``) and the process's resident set (``/proc/self/statm``).

Targets (this project's; the brief sets none): from the checkpoint at ``--warm-up-min``
(every matrix cached, every path run, the allocator's pools filled) to the last, per
simulated hour, at most ``MAX_BLOCKS_PER_HOUR`` allocator blocks (a list that gains an
entry every cycle would add 360 000) and ``MAX_RSS_MIB_PER_HOUR`` MiB of resident set.

    .venv/bin/python bench/memory.py                  # 60 simulated minutes, ~1 min here
    .venv/bin/python bench/memory.py --minutes 240 --json

``--json`` prints one JSON object as the last line: ``minutes``, ``cycles``,
``warm_up_min``, ``wall_s``, ``checkpoints`` (a list of {``minute``, ``blocks``,
``objects``, ``rss_mib``}), ``blocks_per_hour``, ``objects_per_hour``,
``rss_mib_per_hour`` (growth from the warm-up checkpoint to the last, per simulated
hour), ``max_rss_mib`` (the process's peak, the recording included),
``target_blocks_per_hour``, ``target_rss_mib_per_hour`` and ``ok`` (both targets met).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import sys
import threading
import time
import uuid
from dataclasses import replace
from typing import Any

import can

from dbc.arguments import whole_number
from dbc.bus import BusChoice, SafeBus, open_bus
from dbc.codec import create_sim_tick
from ecu.loop import LoopConfig, StopFlag, run_lockstep
from ecu.run_command import build_shell, peak_rss_mib
from ecu.shell import is_sim_tick, parse_sim_tick
from plant_sim.node import NodeConfig, PlantNode
from plant_sim.scenario import load_scenario

#: growth allowed from the first checkpoint to the last, per simulated hour of driving
MAX_BLOCKS_PER_HOUR = 2000  # ~100 KiB of small objects: no per-cycle growth (360 k cycles)
MAX_RSS_MIB_PER_HOUR = 1.0
PERIOD_S = 0.01


def record_drive(
    scenario_name: str = "load_reversals", duration_s: float | None = None
) -> list[can.Message]:
    """Every frame the plant node sends in one lockstep drive of ``scenario_name`` (its
    own duration unless ``duration_s``)."""
    scenario = load_scenario(scenario_name)
    if duration_s is not None:
        scenario = replace(scenario, duration_s=duration_s)
    choice = BusChoice("virtual", f"memory-bench-{uuid.uuid4().hex[:8]}", None, "bench")
    with open_bus(choice) as ecu_raw, open_bus(choice) as plant_raw, open_bus(choice) as tap:
        shell = build_shell(None, "observer")
        stop = StopFlag()
        ecu = threading.Thread(
            target=run_lockstep,
            args=(SafeBus(ecu_raw), shell, LoopConfig(freeze_gc=False), stop),
            daemon=True,
        )
        ecu.start()
        node = PlantNode(
            scenario, scenario.build_plant(), SafeBus(plant_raw), NodeConfig(), record_trace=False
        )
        node.run()
        ecu.join(timeout=30)
        frames = []
        while (msg := tap.recv(0.0)) is not None:
            if msg.arbitration_id & 0xFF != 0x5A:  # the plant's, not the ECU's answers
                frames.append(msg)
    if not any(is_sim_tick(m) for m in frames):
        raise SystemExit("memory bench: the recorded drive has no SimTick")
    return frames


def _rss_mib() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _checkpoint(minute: float) -> dict[str, float]:
    gc.collect()
    return {
        "minute": round(minute, 3),
        "blocks": sys.getallocatedblocks(),
        "objects": len(gc.get_objects()),
        "rss_mib": round(_rss_mib(), 3),
    }


def drive(
    frames: list[can.Message],
    minutes: float,
    every_min: float,
    warm_up_min: float,
    shell: Any = None,
) -> dict[str, Any]:
    """``shell`` (a fresh ``ecu run`` shell by default) fed ``frames`` lap after lap for
    ``minutes`` of simulated time; growth from the first checkpoint at or after
    ``warm_up_min`` to the last."""
    shell = build_shell(None, "observer") if shell is None else shell
    lap_cycles = 1 + max(t.cycle for m in frames if (t := parse_sim_tick(m)) is not None)
    total = round(minutes * 60.0 / PERIOD_S)
    every = max(1, round(every_min * 60.0 / PERIOD_S))
    checkpoints = []
    cycle = 0
    started = time.perf_counter()
    while cycle < total:
        for msg in frames:
            tick = parse_sim_tick(msg)
            if tick is None:
                shell.buffer(msg)
                continue
            shell.on_tick(create_sim_tick(cycle=cycle + tick.cycle))
            if (cycle + tick.cycle + 1) % every == 0:
                checkpoints.append(_checkpoint((cycle + tick.cycle + 1) * PERIOD_S / 60.0))
            if cycle + tick.cycle + 1 >= total:
                break
        cycle += lap_cycles
    wall_s = time.perf_counter() - started
    first = next(c for c in checkpoints if c["minute"] >= warm_up_min)
    last = checkpoints[-1]
    hours = (last["minute"] - first["minute"]) / 60.0
    out: dict[str, Any] = {
        "minutes": minutes,
        "warm_up_min": first["minute"],
        "cycles": total,
        "wall_s": round(wall_s, 2),
        "checkpoints": checkpoints,
        "blocks_per_hour": round((last["blocks"] - first["blocks"]) / hours, 1),
        "objects_per_hour": round((last["objects"] - first["objects"]) / hours, 1),
        "rss_mib_per_hour": round((last["rss_mib"] - first["rss_mib"]) / hours, 3),
        "max_rss_mib": round(peak_rss_mib(), 1),
    }
    out["target_blocks_per_hour"] = MAX_BLOCKS_PER_HOUR
    out["target_rss_mib_per_hour"] = MAX_RSS_MIB_PER_HOUR
    out["ok"] = bool(
        out["blocks_per_hour"] <= MAX_BLOCKS_PER_HOUR
        and out["rss_mib_per_hour"] <= MAX_RSS_MIB_PER_HOUR
    )
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=whole_number(10, 10_000), default=60, help="simulated driving")
    p.add_argument("--every-min", type=whole_number(1, 600), default=5, help="checkpoint interval")
    p.add_argument(
        "--warm-up-min",
        type=whole_number(0, 600),
        default=10,
        help="growth is counted from the checkpoint at this simulated minute",
    )
    p.add_argument("--json", action="store_true", help="one JSON object as the last line")
    args = p.parse_args(argv)
    if args.warm_up_min + args.every_min > args.minutes or args.every_min > args.warm_up_min:
        p.error(
            "need --every-min <= --warm-up-min and --warm-up-min + --every-min <= --minutes "
            "(a checkpoint at the warm-up and one after it)"
        )
    frames = record_drive()
    out = drive(frames, float(args.minutes), float(args.every_min), float(args.warm_up_min))
    print(f"{'minute':>8} {'blocks':>10} {'objects':>10} {'RSS MiB':>9}")
    for c in out["checkpoints"]:
        print(f"{c['minute']:>8g} {c['blocks']:>10} {c['objects']:>10} {c['rss_mib']:>9.2f}")
    print(
        f"{out['cycles']} cycles ({args.minutes} simulated min) in {out['wall_s']:.0f} s; "
        f"growth per simulated hour from minute {out['warm_up_min']:g}: "
        f"{out['blocks_per_hour']:g} blocks (target <= {MAX_BLOCKS_PER_HOUR}), "
        f"{out['objects_per_hour']:g} objects, {out['rss_mib_per_hour']:g} MiB RSS "
        f"(target <= {MAX_RSS_MIB_PER_HOUR:g}); peak RSS {out['max_rss_mib']:g} MiB: "
        f"{'met' if out['ok'] else 'MISSED'}"
    )
    if args.json:
        print(json.dumps(out, sort_keys=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
