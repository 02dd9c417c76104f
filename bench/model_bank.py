"""What the model bank (ecu.model_bank, off by default) buys and what it costs.

Buys: the position observer's RMS error over ``hil bench --quick``'s 12 acceptance
manoeuvres for the cold ECU variants (shafts or gap-side inertias 10 % off), bank off
and on, and the gear 10 tip-out at 40 t on its own; the same for the results page's
``bank`` situations (the plant off by ±10 %, the ECU nominal). Costs: the ECU step
(``ecu bench --json`` on ``load_reversals``) in fresh processes, bank off and on in turn
(``--pairs`` of them), median of each; in process, how many steps ran in a window, the
median step inside and outside one, and what a member costs to clone and to refill.

    .venv/bin/python bench/model_bank.py [--pairs 3] [--members 1.1:1,0.9:1] [--json]

``--members K:J,...``: the bank's members as (stiffness factor, engine inertia factor)
pairs instead of the calibration's (``1.1:1,0.9:1`` is the stiffness-only bank,
``1.1:1.1,0.9:0.9`` a diagonal one; docs/ecu.md, "Model bank"). The step cost is always
the calibration's bank. About 2 min. ``--json`` prints one JSON object as the last line:
``members`` [[k, j], ...]; ``position`` {variant: {off, on}: {rms_fraction_worst,
rms_fraction_median, contact_delay_cycles_worst}}; ``tip_out_g10_40t`` {variant: {off,
on}: RMS fraction}; ``suite`` {situation: {off, on}: RMS fraction}; ``step`` {off, on}:
{median_us, p99_us} (medians over the processes); ``process_medians_us`` {off, on};
``window_step_fraction``, ``windows``, ``window_step_us``, ``outside_step_us``,
``clone_us``, ``refill_us`` (load_reversals, bank on, in process).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from dbc.arguments import positive_int
from ecu.errors import ConfigError
from ecu.params import EcuParams, load_params
from hil.closed_loop import ecu_variant, parse_bank_members, with_bank_members

ROOT = Path(__file__).resolve().parents[1]
COLD = ("nominal", "stiffness_+10%", "stiffness_-10%", "inertia_+10%", "inertia_-10%")


def _position(base: EcuParams) -> tuple[dict[str, Any], dict[str, Any]]:
    from hil.closed_loop import acceptance_case, ecu_variant, run_closed_loop
    from hil.metrics import observer_errors
    from hil.quick import position_figures

    figures = position_figures([n for name in COLD for n in (name, f"{name}_bank")], base)
    matrix = {name: {"off": figures[name], "on": figures[f"{name}_bank"]} for name in COLD}
    case = acceptance_case("tip_out g10 40t")
    single: dict[str, Any] = {}
    for name in COLD:
        single[name] = {}
        for state, variant in (("off", name), ("on", f"{name}_bank")):
            params, _ = ecu_variant(variant, base)
            run = run_closed_loop(case.scenario, "observer", params=params, truck=case.truck)
            single[name][state] = observer_errors(run)[0]
    return matrix, single


def _suite(base: EcuParams) -> dict[str, Any]:
    """The results page's ``bank`` situations (observer), bank off and on."""
    from hil.bench.runner import simulate
    from hil.bench.suite import build_params, full_suite
    from hil.metrics import observer_errors

    out: dict[str, Any] = {}
    for case in full_suite():
        if case.group != "bank" or case.controller != "observer":
            continue
        on = with_bank_members(build_params(case), _members_of(base))
        off = replace(on, position_observer=replace(on.position_observer, model_bank=False))
        name = case.situation.removesuffix(", model bank on")
        out[name] = {
            state: observer_errors(simulate(case, params=p))[0]
            for state, p in (("off", off), ("on", on))
        }
    return out


def _members_of(params: EcuParams) -> list[tuple[float, float]]:
    po = params.position_observer
    return list(zip(po.model_bank_stiffness_factors, po.model_bank_inertia_factors, strict=True))


def _ecu_bench(config: Path | None) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "ecu.cli", "bench", "--json"]
    if config is not None:
        cmd += ["--ecu-config", str(config)]
    env = {"OPENBLAS_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"}
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env=env, check=True)
    result: dict[str, Any] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def _windows() -> dict[str, float]:
    """load_reversals with the calibration's bank on, in process: the steps in a window,
    their median cost and the others', and a member's clone and refill."""
    from ecu.commands.bench import record_inputs
    from ecu.model_bank import clone, copy_into
    from hil.closed_loop import build_ecu

    params, _ = ecu_variant("nominal_bank")
    recorded = record_inputs("load_reversals", params)
    ecu, _ = build_ecu("observer", params)
    inside: list[float] = []
    outside: list[float] = []
    for j, inputs in enumerate(recorded):
        was = ecu.bank.open
        t0 = time.perf_counter_ns()
        ecu.step(inputs, j)
        dt = (time.perf_counter_ns() - t0) / 1e3
        (inside if was or ecu.bank.open else outside).append(dt)
    obs = ecu.position
    member = clone(obs)
    t0 = time.perf_counter_ns()
    for _ in range(100):
        clone(obs)
    clone_us = (time.perf_counter_ns() - t0) / 1e5
    t0 = time.perf_counter_ns()
    for _ in range(1000):
        copy_into(member, obs)
    refill_us = (time.perf_counter_ns() - t0) / 1e6
    return {
        "window_step_fraction": len(inside) / len(recorded),
        "windows": ecu.bank.windows,
        "window_step_us": statistics.median(inside),
        "outside_step_us": statistics.median(outside),
        "clone_us": clone_us,
        "refill_us": refill_us,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--pairs", type=positive_int, default=3, help="fresh `ecu bench` processes per state"
    )
    ap.add_argument("--members", default=None, help="K:J,... (default: the calibration's)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    try:
        asked = parse_bank_members(args.members) if args.members else None
        base = with_bank_members(load_params(), asked)
    except (ValueError, ConfigError) as e:
        ap.error(str(e))
    position, single = _position(base)
    suite = _suite(base)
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
    win = _windows()
    members = _members_of(base)
    print(f"members (stiffness x, engine inertia x): {members}")
    print("position RMS over the 12 acceptance manoeuvres, worst / median, and the gear 10")
    print("tip-out at 40 t alone (fractions of the gap):")
    for name, v in position.items():
        off, on_ = v["off"], v["on"]
        print(
            f"  {name:15s} bank off {off['rms_fraction_worst']:.3f} / "
            f"{off['rms_fraction_median']:.3f} ({single[name]['off']:.4f})   on "
            f"{on_['rms_fraction_worst']:.3f} / {on_['rms_fraction_median']:.3f} "
            f"({single[name]['on']:.4f})"
        )
    print("the results page's bank situations (plant off, ECU nominal):")
    for name, v in suite.items():
        print(f"  {name:28s} bank off {v['off']:.3f}   on {v['on']:.3f}")
    for k in ("off", "on"):
        meds = ", ".join(f"{r['median_us']:.1f}" for r in runs[k])
        print(
            f"ECU step, calibration's bank {k:3s}: median {step[k]['median_us']:.1f} us, p99 "
            f"{step[k]['p99_us']:.0f} us (processes {meds}; targets 100 / 300 us)"
        )
    print(
        f"load_reversals, bank on: {win['windows']:.0f} windows, "
        f"{100 * win['window_step_fraction']:.0f} % of the steps in one; step median "
        f"{win['window_step_us']:.0f} us in a window, {win['outside_step_us']:.0f} us outside; "
        f"a member's clone {win['clone_us']:.0f} us, its refill {win['refill_us']:.1f} us"
    )
    if args.json:
        out = {
            "members": members,
            "position": position,
            "tip_out_g10_40t": single,
            "suite": suite,
            "step": step,
            "process_medians_us": {k: [r["median_us"] for r in v] for k, v in runs.items()},
            **win,
        }
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
