"""System figures: ECU step cost, decoder cost, plant speed, closed-loop speeds, bus load,
ECU memory, jitter.

Each figure comes from the owning package's own measuring function when it
exists (``ecu bench``, ``python -m dbc bench``/``busload``, ``plant-sim
bench``, ``hil rehearse``); where one does not exist yet the fallback is
named in the figure's ``source``. Timing figures are reported, never
asserted (these machines are noisy); targets are stated next to them.
"""

from __future__ import annotations

import importlib
import json
import math
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[2]


@dataclass
class Figure:
    """One system figure: value(s), unit, target text, where it came from, error if any."""

    name: str
    values: dict[str, float | int | str | None]
    target: str
    meets: bool | None
    source: str
    error: str | None = None
    notes: list[str] = field(default_factory=list)


def _safe(name: str, target: str, fn: Callable[[], Figure]) -> Figure:
    try:
        return fn()
    except Exception as err:  # a missing or broken figure must not stop the page
        return Figure(name, {}, target, None, "not measured", f"{type(err).__name__}: {err}")


# ------------------------------------------------------------------ ECU step cost
ECU_STEP_TARGET = "median <= 100 us, p99 <= 300 us (issue 4)"


#: fresh interpreters a per-process timing figure is measured in: on these VMs one
#: process's speed is bimodal (ECU step median ~90 or ~130-150 us, plant ~60x or ~40x
#: real time), fixed for the process's life whatever the CPU, hash seed or address
#: layout, so one process is one draw; the page quotes the median of three
FRESH_PROCESSES = 3


def _json_from_fresh_process(module: str, *args: str, timeout_s: float = 600) -> dict[str, Any]:
    """Run ``python -m module args --json`` (``module`` may be a script's path, run as
    ``python path``) with one BLAS thread; its last line, parsed."""
    from ecu.run_command import SINGLE_THREAD_ENV

    env = {**os.environ, **SINGLE_THREAD_ENV}  # as `ecu run` / `plant-sim node` run
    target = [module] if module.endswith(".py") else ["-m", module]
    out = subprocess.run(
        [sys.executable, *target, *args, "--json"],
        capture_output=True,
        text=True,
        check=True,
        cwd=REPO_ROOT,
        env=env,
        timeout=timeout_s,
    )
    res: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    return res


def _ecu_bench_once() -> dict[str, Any]:
    return _json_from_fresh_process("ecu.cli", "bench")


def ecu_step_cost(processes: int = FRESH_PROCESSES) -> Figure:
    from ecu.commands.bench import TARGET_MEDIAN_US, TARGET_P99_US

    runs = [_ecu_bench_once() for _ in range(max(1, processes))]
    medians = sorted(float(r["median_us"]) for r in runs)
    med = statistics.median(medians)
    p99 = statistics.median([float(r["p99_us"]) for r in runs])
    return Figure(
        "ECU step cost",
        {
            "median_us": med,
            "p99_us": p99,
            "max_us": max(float(r["max_us"]) for r in runs),
            "steps": sum(int(r["steps"]) for r in runs),
            "process_medians_us": ", ".join(f"{m:g}" for m in medians),
        },
        ECU_STEP_TARGET,
        med <= TARGET_MEDIAN_US and p99 <= TARGET_P99_US,
        f"`ecu bench --json` in {len(runs)} fresh processes, one BLAS thread (median of "
        f"their medians and p99s; {runs[0]['scenario']} inputs replayed, gc frozen)",
    )


# ------------------------------------------------------------------ decoder, bus load
def decoder_cost() -> Figure:
    from dbc.bench import result_dict, run_bench

    res = result_dict(run_bench(cycles=1000, runs=5))
    return Figure(
        "CAN decoder cost per frame",
        {k: float(v) for k, v in res.items()},
        "none set (reported)",
        None,
        "`.venv/bin/truck-can bench` (dbc.bench.run_bench)",
    )


def bus_load() -> Figure:
    from dbc.busload import bus_load as _bus_load

    rep = _bus_load()
    return Figure(
        "bus load at 250 kbit/s (worst-case stuffing)",
        {
            "vehicle_load_percent": 100 * rep.vehicle_load,
            "bench_load_percent": 100 * rep.bench_load,
        },
        f"vehicle bus <= {100 * rep.target_load:.0f} % (issue 3)",
        rep.vehicle_load <= rep.target_load,
        "`.venv/bin/truck-can busload` (dbc.busload.bus_load)",
    )


# ------------------------------------------------------------------ ECU memory
#: simulated minutes the page's memory figure drives (about 40 s here); the bench script
#: runs an hour by default and takes --minutes for days
MEMORY_MINUTES = 30


def ecu_memory(minutes: int = MEMORY_MINUTES) -> Figure:
    """``bench/memory.py`` in a fresh process with one BLAS thread, as ``ecu run`` runs:
    growth over a long drive, and the peak."""
    script = REPO_ROOT / "bench" / "memory.py"
    res = _json_from_fresh_process(str(script), "--minutes", str(minutes), timeout_s=900)
    return Figure(
        "ECU memory over a long drive",
        {
            "blocks_per_hour": float(res["blocks_per_hour"]),
            "objects_per_hour": float(res["objects_per_hour"]),
            "rss_mib_per_hour": float(res["rss_mib_per_hour"]),
            "peak_rss_mib": float(res["max_rss_mib"]),
            "simulated_min": int(res["minutes"]),
        },
        f"growth <= {res['target_blocks_per_hour']:g} allocator blocks and <= "
        f"{res['target_rss_mib_per_hour']:g} MiB resident per hour of driving (this project)",
        bool(res["ok"]),
        f"`bench/memory.py --minutes {minutes}` (the ECU's shell fed a load_reversals "
        f"drive lap after lap; growth from minute {res['warm_up_min']:g}, after a full "
        "collection; the peak includes the recording's plant)",
    )


# ------------------------------------------------------------------ plant, closed loops
def _plant_bench_once() -> dict[str, Any]:
    return _json_from_fresh_process(
        "plant_sim.cli", "bench", "--scenario", "tip_in_coast", "--runs", "5"
    )


def plant_speed(processes: int = FRESH_PROCESSES) -> Figure:
    from plant_sim.commands.bench import TARGET_REALTIME_FACTOR

    runs = [_plant_bench_once() for _ in range(max(1, processes))]
    factors = sorted(float(r["realtime_factor_median"]) for r in runs)
    factor = statistics.median(factors)
    return Figure(
        "plant speed (open loop, 1 ms steps)",
        {
            "realtime_factor_median": factor,
            "us_per_step_median": statistics.median([float(r["us_per_step_median"]) for r in runs]),
            "process_factors": ", ".join(f"{f:.1f}" for f in factors),
        },
        f">= {TARGET_REALTIME_FACTOR:.0f}x real time (issue 2)",
        factor >= TARGET_REALTIME_FACTOR,
        f"`plant-sim bench --json` in {len(runs)} fresh processes (median of their medians; "
        "tip_in_coast, 5 timed runs each)",
    )


def in_process_speed(sim_s: float, wall_s: float, runs: int) -> Figure:
    """From the suite's own runs: simulated seconds per worker wall second."""
    return Figure(
        "in-process closed loop speed (plant 1 ms + ECU 10 ms, one worker)",
        {"realtime_factor": sim_s / wall_s if wall_s > 0 else math.nan, "runs": runs},
        "none set (reported)",
        None,
        "this bench's runs (simulated time / summed worker wall time)",
    )


def lockstep_bus_speed() -> Figure:
    """One lockstep rehearsal through the bus (separate processes), timed end to end."""
    rehearse = importlib.import_module("hil.rehearse")
    from plant_sim.scenario import load_scenario

    with tempfile.TemporaryDirectory(prefix="hil-bench-") as tmp:
        cfg = rehearse.RehearsalConfig(out=Path(tmp), timing="lockstep", plots=False)
        t0 = time.perf_counter()
        res = rehearse.rehearse(cfg, say=lambda *_: None)
        wall = time.perf_counter() - t0
        sim = load_scenario(cfg.scenario).duration_s
        frames = res.frames_logged
    plant_wall = float((res.plant_summary or {}).get("wall_s") or math.nan)
    factor = sim / plant_wall
    return Figure(
        "lockstep closed loop through the bus (separate processes)",
        {
            "realtime_factor": factor,
            "loop_wall_s": plant_wall,
            "sim_s": sim,
            "total_wall_s_incl_startup": wall,
            "frames_logged": frames,
            "bus": res.bus,
        },
        "faster than real time (issue 5)",
        factor > 1.0,
        f"`hil rehearse --timing lockstep` ({cfg.scenario}, observer; factor = simulated time / "
        "the plant node's loop wall time, start-up excluded)",
    )


# ------------------------------------------------------------------ real-time jitter
JITTER_TARGET = "p99 period jitter <= 2 ms, zero overruns at 10 ms (issue 5)"


def _number(cell: str) -> float | None:
    """The leading number of a table cell ("24 534", "0.25 ms", "19 (53 skipped)"), else None."""
    m = re.match(r"\s*([0-9]+(?: [0-9]{3})*(?:\.[0-9]+)?)(?:\s*ms)?(?:\s|\(|$)", cell)
    return float(m.group(1).replace(" ", "")) if m else None


def jitter_table(text: str) -> list[dict[str, Any]]:
    """Rows of the first markdown table whose header names interval jitter and overruns.

    Each row: ``run`` (first cell) and every other column by its header, numbers as floats
    (ms columns in ms), cells that are not numbers (e.g. placeholders) as None.
    """
    lines = text.splitlines()
    for i, line in enumerate(lines):
        low = line.lower()
        if line.lstrip().startswith("|") and "jitter" in low and "overrun" in low:
            header = [c.strip().lower() for c in line.strip().strip("|").split("|")]
            rows = []
            for row in lines[i + 2 :]:
                if not row.lstrip().startswith("|"):
                    break
                cells = [c.strip() for c in row.strip().strip("|").split("|")]
                entry: dict[str, Any] = {"run": cells[0].replace("**", "")}
                for name, cell in zip(header[1:], cells[1:], strict=False):
                    entry[name] = _number(cell)
                rows.append(entry)
            return rows
    return []


def realtime_jitter(runtime_doc: Path = REPO_ROOT / "docs" / "runtime.md") -> Figure:
    """The runtime's real-time rehearsal figures, read from docs/runtime.md's timing table.

    A 10-minute real-time run does not fit in this bench's budget, so the page quotes
    the runtime documentation and says so; placeholders there are reported as missing.
    """
    source = "quoted from docs/runtime.md (the runtime's real-time rehearsal table)"
    if not runtime_doc.exists():
        return Figure(
            "real-time loop jitter", {}, JITTER_TARGET, None, source, "no docs/runtime.md"
        )
    rows = jitter_table(runtime_doc.read_text(encoding="utf-8"))
    values: dict[str, Any] = {}
    verdicts = []
    missing = []
    for row in rows:
        jit = next((v for k, v in row.items() if "jitter" in k), None)
        over = row.get("overruns")
        lag = row.get("lag p99")
        label = row["run"]
        if jit is None or over is None:
            missing.append(label)
            continue
        lag_text = "–" if lag is None else f"{lag:g} ms"
        values[label] = f"jitter p99 {jit:g} ms, lag p99 {lag_text}, overruns {over:g}"
        verdicts.append(jit <= 2.0 and over == 0)
    meets = any(verdicts) if verdicts else None
    notes = [f"not yet measured in docs/runtime.md: {m}" for m in missing]
    return Figure(
        "real-time loop jitter",
        values,
        JITTER_TARGET,
        meets,
        source,
        None if values else "no measured rows in docs/runtime.md's timing table",
        notes,
    )


def system_figures(*, include_bus: bool = True) -> list[Figure]:
    """All system figures except the in-process speed (that one comes from the suite)."""
    figs = [
        _safe("ECU step cost", ECU_STEP_TARGET, ecu_step_cost),
        _safe("CAN decoder cost per frame", "none set", decoder_cost),
        _safe("plant speed", ">= 50x real time", plant_speed),
        _safe("bus load", "<= 30 %", bus_load),
        _safe("ECU memory over a long drive", "no growth per hour", ecu_memory),
    ]
    if include_bus:
        figs.append(
            _safe(
                "lockstep closed loop through the bus", "faster than real time", lockstep_bus_speed
            )
        )
    figs.append(_safe("real-time loop jitter", JITTER_TARGET, realtime_jitter))
    return figs
