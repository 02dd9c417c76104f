"""The one-bad-or-missing-sample section of the results page (hil/bench/sample_faults.py)."""

from __future__ import annotations

from typing import Any

from hil.bench.page import _sample_faults_section
from hil.bench.sample_faults import FRAMES, SIGNALS, _guard_job, phase


def _case(signal: str, cycle: int, rms: float, invalid: int = 0, **size: Any) -> dict[str, Any]:
    return {
        "manoeuvre": "tip_in g4 40t",
        "signal": signal,
        "cycle": cycle,
        "invalid_cycles": invalid,
        "rms": rms,
        "clean_rms": 0.02,
        "delay_cycles": 0.5,
        **size,
    }


def test_phases_follow_the_demand_step_at_cycle_100() -> None:
    assert [phase(c) for c in (90, 99, 100, 108, 109, 130)] == [
        "steady contact",
        "steady contact",
        "unloading, gap, impact",
        "unloading, gap, impact",
        "hand-back",
        "hand-back",
    ]


def test_the_section_counts_hurt_runs_per_fault_and_phase_and_lists_the_worst() -> None:
    spikes = {
        "runs": 480,
        "cases": [
            _case("output_shaft", 104, 0.50, rad_s=3.0),
            _case("output_shaft", 120, 0.07, invalid=31, rad_s=-3.0),
            _case("engine", 90, 0.12, rad_s=5.0),
        ],
    }
    drops = {"runs": 240, "cases": [_case("ETC1", 108, 0.104, cycles=2)]}
    text = _sample_faults_section({"spikes": spikes, "drops": drops})
    rows = {line.split(" | ")[0]: line for line in text.splitlines() if line.startswith("| ")}
    assert rows["| spike: output shaft"].endswith("| 160 | 2 | 1 | 0 | 1 | 1 |")
    assert rows["| spike: engine"].endswith("| 160 | 1 | 0 | 1 | 0 | 0 |")
    assert rows["| spike: wheels"].endswith("| 160 | 0 | 0 | 0 | 0 | 0 |")
    assert rows["| drop: ETC1"].endswith("| 80 | 1 | 0 | 0 | 1 | 0 |")
    assert len([r for r in rows if r.startswith("| drop: ")]) == len(FRAMES)
    assert len([r for r in rows if r.startswith("| spike: ")]) == len(SIGNALS)
    worst = [line for line in text.splitlines() if line.startswith("- ")]
    assert worst[0].startswith("- tip_in g4 40t, output shaft +3 rad/s at cycle 104: 50.0 %")
    assert "ETC1 2 cycles lost at cycle 108: 10.4 %" in worst[2]
    assert "observer invalid 31 cycles" in worst[3]


def test_a_small_bench_says_the_sweeps_were_not_run() -> None:
    assert "Not run in this bench" in _sample_faults_section(None)


def test_the_clean_run_count_tells_screen_holds_from_range_faults() -> None:
    """The gear 4 tip-in at 40 t ends with its engine past the monitor's 500 rad/s limit
    (RANGE_INPUT in its last five cycles, a range fault proper): the clean-run count of
    the engine-speed screen's holds leaves those out and finds none."""
    import numpy as np

    from ecu.signals import Fault
    from hil.bench.sample_faults import _clean_job
    from hil.closed_loop import acceptance_case, run_closed_loop

    case = acceptance_case("tip_in g4 40t")
    run = run_closed_loop(case.scenario, "observer", truck=case.truck, seed=0)
    faults = run.ecu["ecu_faults"].astype(int)
    assert np.count_nonzero(faults & int(Fault.RANGE_INPUT)) == 5
    steps, held = _clean_job(("acceptance", "nominal", 0, "tip_in g4 40t|observer", False))
    assert (steps, held) == (len(faults), 0)


def test_the_guard_counts_of_a_clean_run_are_its_guards() -> None:
    """bench/spike_faults.py --guard-counts, one of its runs: the clean gear 4 tip-out at
    15 t from 2000 Nm, where the guard holds a sample of the unloading and the next one
    does not show it again (docs/observer-model.md, "Speed spikes")."""
    steps, copies, held, reinstated = _guard_job((4, "light_15t", "tip_out", 2000.0))
    assert steps > 300
    assert copies >= held >= 1
    assert reinstated < held  # a sample the next one did not confirm stayed held
