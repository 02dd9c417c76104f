"""What the model bank (ecu.model_bank, off by default) buys and what it costs.

Buys: the position observer's RMS error over ``hil bench --quick``'s 12 acceptance
manoeuvres for the cold ECU variants (shafts or gap-side inertias 10 % off), bank off
and on. Costs: the ECU step (``ecu bench --json`` on ``load_reversals``) in fresh
processes, bank off and on in turn (``--pairs`` of them), median of each; and how many
of the steps ran in a window.

    .venv/bin/python bench/model_bank.py [--pairs 3] [--json]

About 2 min. ``--json`` prints one JSON object as the last line: ``position``
{variant: {off, on}: {rms_fraction_worst, rms_fraction_median,
contact_delay_cycles_worst}}, ``step`` {off, on}: {median_us, p99_us} (medians over the
processes) and ``process_medians_us`` {off, on}, ``window_step_fraction``,
``windows`` (load_reversals, bank on).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
COLD = ("nominal", "stiffness_+10%", "stiffness_-10%", "inertia_+10%", "inertia_-10%")


def _position() -> dict[str, dict[str, Any]]:
    from hil.quick import position_figures

    figures = position_figures([n for name in COLD for n in (name, f"{name}_bank")])
    return {name: {"off": figures[name], "on": figures[f"{name}_bank"]} for name in COLD}


def _ecu_bench(config: Path | None) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "ecu.cli", "bench", "--json"]
    if config is not None:
        cmd += ["--ecu-config", str(config)]
    env = {"OPENBLAS_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"}
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env=env, check=True)
    result: dict[str, Any] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def _windows() -> tuple[float, int]:
    from ecu.commands.bench import record_inputs
    from ecu.params import load_params
    from hil.closed_loop import build_ecu

    params = load_params()
    params = replace(params, position_observer=replace(params.position_observer, model_bank=True))
    recorded = record_inputs("load_reversals", params)
    ecu, _ = build_ecu("observer", params)
    in_window = 0
    for j, inputs in enumerate(recorded):
        was = ecu.bank.open
        ecu.step(inputs, j)
        in_window += was or ecu.bank.open
    return in_window / len(recorded), ecu.bank.windows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=3, help="fresh `ecu bench` processes per state")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    position = _position()
    runs: dict[str, list[dict[str, Any]]] = {"off": [], "on": []}
    with tempfile.TemporaryDirectory() as tmp:
        on = Path(tmp) / "bank_on.toml"
        on.write_text("[position_observer]\nmodel_bank = true\n")
        for _ in range(args.pairs):  # in turn: the machine's slow minutes hit both
            runs["off"].append(_ecu_bench(None))
            runs["on"].append(_ecu_bench(on))
    step = {
        k: {
            "median_us": statistics.median(r["median_us"] for r in v),
            "p99_us": statistics.median(r["p99_us"] for r in v),
        }
        for k, v in runs.items()
    }
    fraction, windows = _windows()
    print("position observer RMS over the 12 acceptance manoeuvres, worst / median (of the gap):")
    for name, v in position.items():
        off, on_ = v["off"], v["on"]
        print(
            f"  {name:15s} bank off {off['rms_fraction_worst']:.3f} / "
            f"{off['rms_fraction_median']:.3f}   on {on_['rms_fraction_worst']:.3f} / "
            f"{on_['rms_fraction_median']:.3f}"
        )
    for k in ("off", "on"):
        meds = ", ".join(f"{r['median_us']:.1f}" for r in runs[k])
        print(
            f"ECU step, bank {k:3s}: median {step[k]['median_us']:.1f} us, p99 "
            f"{step[k]['p99_us']:.0f} us (processes {meds}; targets 100 / 300 us)"
        )
    print(f"load_reversals, bank on: {windows} windows, {100 * fraction:.0f} % of the steps in one")
    if args.json:
        print(
            json.dumps(
                {
                    "position": position,
                    "step": step,
                    "process_medians_us": {k: [r["median_us"] for r in v] for k, v in runs.items()},
                    "window_step_fraction": fraction,
                    "windows": windows,
                }
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
