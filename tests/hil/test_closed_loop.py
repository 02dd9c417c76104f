"""Closed-loop acceptance of the ECU core against the plant (issue 4), in process.

Targets that the current design meets are asserted; targets it misses are
``xfail`` with the measured reason (see the report in docs/ecu.md), and a
regression floor at the measured level is asserted instead.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import replace
from types import ModuleType

import numpy as np
import pytest

from ecu.core import Ecu
from ecu.params import EcuParams, load_params
from ecu.position_observer import GAP
from ecu.signals import EcuInputs, Fault
from hil.closed_loop import (
    ClosedLoopRun,
    acceptance_case,
    acceptance_cases,
    calibrate_baseline,
    ecu_inputs_from,
    ecu_variant,
    learned_compliance_scale,
    learned_engine_inertia_scale,
    mismatched_ecu,
    run_closed_loop,
    with_stored_compliance,
    with_stored_engine_inertia,
)
from hil.metrics import (
    ManoeuvreMetrics,
    contacts,
    manoeuvre_metrics,
    observer_errors,
    size_errors_after_reversals,
)
from plant_sim.params import load_truck
from plant_sim.scenario import Timeline, load_scenario

pytestmark = pytest.mark.slow

CONTROLLERS = ("baseline", "observer", "oracle")


@pytest.fixture(scope="module")
def matrix() -> dict[str, dict[str, tuple[ManoeuvreMetrics, ClosedLoopRun]]]:
    out: dict[str, dict[str, tuple[ManoeuvreMetrics, ClosedLoopRun]]] = {}
    for case in acceptance_cases():
        out[case.label] = {}
        for ctl in CONTROLLERS:
            run = run_closed_loop(case.scenario, ctl, truck=case.truck)  # type: ignore[arg-type]
            out[case.label][ctl] = (manoeuvre_metrics(run), run)
    return out


def _reduction(m: dict[str, tuple[ManoeuvreMetrics, ClosedLoopRun]]) -> float:
    return 1.0 - m["observer"][0].pp_torque_nm / m["baseline"][0].pp_torque_nm


def test_matrix_covers_three_gears_two_masses_tip_in_and_out(
    matrix: dict[str, dict[str, tuple[ManoeuvreMetrics, ClosedLoopRun]]],
) -> None:
    labels = list(matrix)
    assert {lab.split()[1] for lab in labels} == {"g4", "g10", "g13"}
    assert {lab.split()[2] for lab in labels} == {"40t", "15t"}
    assert {lab.split()[0] for lab in labels} == {"tip_in", "tip_out"}


def test_every_request_stays_in_the_envelope(
    matrix: dict[str, dict[str, tuple[ManoeuvreMetrics, ClosedLoopRun]]],
) -> None:
    p = load_params()
    step = p.supervisor.rate_limit_nm_per_s * p.period_s
    for runs in matrix.values():
        for _, run in runs.values():
            req = run.ecu["ecu_request_nm"]
            assert np.all((req >= 0.0) & (req <= p.driveline.max_clutch_torque_nm))
            assert np.all(np.abs(np.diff(req)) <= step + 1e-9)


def test_observer_beats_baseline_on_tip_in_in_gears_4_and_10(
    matrix: dict[str, dict[str, tuple[ManoeuvreMetrics, ClosedLoopRun]]],
) -> None:
    """Where the clutch has authority (hand-back after the contact), the cut is large."""
    for label in ("tip_in g10 40t", "tip_in g10 15t"):
        assert _reduction(matrix[label]) >= 0.60, label
        obs, base = matrix[label]["observer"][0], matrix[label]["baseline"][0]
        assert obs.t90_s <= 1.10 * base.t90_s, label
    # gear 4: the shaped hand-back (two pushes on the slipping driveline's mode, then the
    # lock share of the engine torque, 0.77 at 40 t and 0.57 at 15 t) reaches the
    # acceleration as fast as the baseline's fast ramp: measured 62 % and 58 % at t90
    # 1.01-1.02x (61 % and 59 % with the first push at 1.53 instead of 1.65)
    # (the calibrated ramp: 64 % and 58 % at 1.64x and 1.67x; aiming at the full engine
    # torque: 53 % and 5 %)
    for label, cut in (("tip_in g4 40t", 0.58), ("tip_in g4 15t", 0.56)):
        assert _reduction(matrix[label]) >= cut, label
        obs, base = matrix[label]["observer"][0], matrix[label]["baseline"][0]
        assert obs.t90_s <= 1.10 * base.t90_s, label


def test_high_gear_tip_ins_hand_back_at_the_clutch_rate(
    matrix: dict[str, dict[str, tuple[ManoeuvreMetrics, ClosedLoopRun]]],
) -> None:
    """Gears 10 and 13: the drive hand-back ramps at 10 kNm/s at the clutch, about one
    locked first-mode period in gear 10 and 1.4-2 in gear 13, not the wheel rate's 0.4
    period. Measured cuts 80 % in gear 10 and 18 / 19 % in gear 13 (40 / 15 t) at t90
    0.96-0.98x; at the wheel rate alone 73 % and 4 / 6 % at 0.54-0.72x."""
    for label, cut in (
        ("tip_in g10 40t", 0.77),
        ("tip_in g10 15t", 0.77),
        ("tip_in g13 40t", 0.15),
        ("tip_in g13 15t", 0.15),
    ):
        assert _reduction(matrix[label]) >= cut, label
        obs, base = matrix[label]["observer"][0], matrix[label]["baseline"][0]
        assert obs.t90_s <= 1.10 * base.t90_s, label


def test_tip_outs_lock_up_at_near_zero_slip(
    matrix: dict[str, dict[str, tuple[ManoeuvreMetrics, ClosedLoopRun]]],
) -> None:
    """The coast hand-back ends below 0.25 rad/s of slip and aims at the lock share of the
    drag, so the contact capacity that sticks the clutch is no torque step: measured cuts
    41 / 55 % in gear 4, 10.8 / 10.4 % in gear 10 and 50 / 51 % in gear 13 (40 / 15 t);
    ending at 2 rad/s on the full drag gave 35 / 42 %, 5-6 % and 45-46 %, and the gear 4
    tip-outs bounced their gap open again (contact delay 6.7 cycles, now 0.5 and 0.1)."""
    for label, cut in (
        ("tip_out g4 40t", 0.38),
        ("tip_out g4 15t", 0.50),
        ("tip_out g10 40t", 0.09),
        ("tip_out g10 15t", 0.09),
        ("tip_out g13 40t", 0.48),
        ("tip_out g13 15t", 0.48),
    ):
        assert _reduction(matrix[label]) >= cut, label
    for label in ("tip_out g4 40t", "tip_out g4 15t"):
        _, delay = observer_errors(matrix[label]["observer"][1])
        assert delay <= 1.0, label


def test_tip_out_gaps_hold_the_coast_gap_torque(
    matrix: dict[str, dict[str, tuple[ManoeuvreMetrics, ClosedLoopRun]]],
) -> None:
    """In gear 13 the clutch stays stuck through a tip-out's gap and the engine's drag
    pulls the light gap side onto the coast flank through it: the request there is the
    coast gap torque (10 Nm), not the law's 30-150 Nm. Measured cuts 57 / 60 % (40 / 15 t)
    at t90 1.07x; with the law's torque in the gap 51 / 51 % at 1.00-1.01x. In gear 4 the
    clutch slips the other way (the unwound shafts throw the input side back) and brakes
    the crossing: the law's torque stays (41 / 55 %, as before). The teeth land softer
    than the baseline's, the first crossing here that does: 1.16 / 1.17 rad/s at the pinion
    against 1.42 / 1.46, the contact 11-12 ms later."""
    cap = load_params().observer_controller.coast_gap_torque_nm
    for label in ("tip_out g13 40t", "tip_out g13 15t"):
        assert _reduction(matrix[label]) >= 0.55, label
        obs, base = matrix[label]["observer"][0], matrix[label]["baseline"][0]
        assert obs.t90_s <= 1.10 * base.t90_s, label
        assert obs.impact_speed_rad_s <= 0.9 * base.impact_speed_rad_s, label
        e = matrix[label]["observer"][1].ecu
        gap = (e["ecu_phase"] == 1) & (e["ecu_contact_side"] == 0)
        assert np.count_nonzero(gap) >= 5, label
        # after the rate limit has brought the request down (the first gap cycle may still
        # be on its way from the law's torque)
        assert np.all(e["ecu_request_nm"][np.flatnonzero(gap)[1:]] <= cap + 1e-9), label
    for label, cut in (("tip_out g4 40t", 0.38), ("tip_out g4 15t", 0.50)):
        assert _reduction(matrix[label]) >= cut, label


def test_gear_10_tip_outs_hand_back_on_the_drag(
    matrix: dict[str, dict[str, tuple[ManoeuvreMetrics, ClosedLoopRun]]],
) -> None:
    """The gear 10 tip-outs, the matrix's worst: their coast contact comes while the engine
    torque still passes through zero, and a hand-back aimed at it dipped the capacity below
    the drag while the shafts rang (cut 11 %). Aimed at the drag (the coast demand), the
    clutch keeps the engine on the driveline: 23 % at 40 and 15 t, t90 1.00x."""
    for label in ("tip_out g10 40t", "tip_out g10 15t"):
        assert _reduction(matrix[label]) >= 0.20, label
        obs, base = matrix[label]["observer"][0], matrix[label]["baseline"][0]
        assert obs.t90_s <= 1.10 * base.t90_s, label
        e = matrix[label]["observer"][1].ecu
        handback = np.flatnonzero(e["ecu_phase"] == 2)
        assert handback.size > 0, label
        # from the third hand-back cycle on the request holds at least the drag's share
        # (the first two are still on their way up from the gap's 10 Nm through the ramp)
        assert np.min(e["ecu_request_nm"][handback[2:]]) >= 100.0, label


def test_the_cut_holds_its_measured_level_over_the_whole_matrix(
    matrix: dict[str, dict[str, tuple[ManoeuvreMetrics, ClosedLoopRun]]],
) -> None:
    """The regression floor under the missed 60 % target: measured 56.1 % median and 23 %
    worst (the gear 10 tip-outs) over the twelve acceptance cases."""
    cuts = {label: _reduction(m) for label, m in matrix.items()}
    assert len(cuts) == 12
    assert float(np.median(list(cuts.values()))) >= 0.55
    assert min(cuts.values()) >= 0.20, min(cuts, key=cuts.__getitem__)


def test_observer_never_worse_than_baseline(
    matrix: dict[str, dict[str, tuple[ManoeuvreMetrics, ClosedLoopRun]]],
) -> None:
    for label, m in matrix.items():
        assert _reduction(m) >= -0.01, label


@pytest.mark.xfail(
    reason="measured: p-p cut 23-81 % (median 56 %); tip-in crossings finish ~30-60 ms after "
    "the demand step, before a 10 ms ECU + 40 ms actuator can act, and on tip-out the "
    "clutch comes below the decaying engine torque in time only in the gear 13 gaps (the "
    "coast gap torque); elsewhere only the hand-back is the controller's (docs/ecu.md)",
    strict=True,  # met one day, it fails as XPASS: drop the mark and the floor below
)
def test_target_pp_cut_60_percent_everywhere(
    matrix: dict[str, dict[str, tuple[ManoeuvreMetrics, ClosedLoopRun]]],
) -> None:
    for label, m in matrix.items():
        assert _reduction(m) >= 0.60, label


@pytest.fixture(scope="module")
def wrong_size(
    matrix: dict[str, dict[str, tuple[ManoeuvreMetrics, ClosedLoopRun]]],
) -> dict[tuple[str, float], float]:
    """p-p torque with the size estimate deliberately 30 % low and high."""
    out = {}
    for case in acceptance_cases():
        for scale in (0.7, 1.3):
            run = run_closed_loop(case.scenario, "observer", truck=case.truck, size_scale=scale)
            out[(case.label, scale)] = manoeuvre_metrics(run).pp_torque_nm
    return out


def test_wrong_size_still_close_to_or_better_than_baseline(
    matrix: dict[str, dict[str, tuple[ManoeuvreMetrics, ClosedLoopRun]]],
    wrong_size: dict[tuple[str, float], float],
) -> None:
    for (label, _), pp in wrong_size.items():
        assert pp <= 1.10 * matrix[label]["baseline"][0].pp_torque_nm, label


def test_target_wrong_size_beats_baseline_everywhere(
    matrix: dict[str, dict[str, tuple[ManoeuvreMetrics, ClosedLoopRun]]],
    wrong_size: dict[tuple[str, float], float],
) -> None:
    for (label, scale), pp in wrong_size.items():
        assert pp < matrix[label]["baseline"][0].pp_torque_nm, (label, scale)


def test_target_t90_within_10_percent_everywhere(
    matrix: dict[str, dict[str, tuple[ManoeuvreMetrics, ClosedLoopRun]]],
) -> None:
    for label, m in matrix.items():
        assert m["observer"][0].t90_s <= 1.10 * m["baseline"][0].t90_s, label


def test_observer_close_to_oracle_where_it_runs(
    matrix: dict[str, dict[str, tuple[ManoeuvreMetrics, ClosedLoopRun]]],
) -> None:
    for label, m in matrix.items():
        obs, orc = m["observer"][0].pp_torque_nm, m["oracle"][0].pp_torque_nm
        assert obs <= 1.25 * orc, label


def test_position_observer_on_tip_ins(
    matrix: dict[str, dict[str, tuple[ManoeuvreMetrics, ClosedLoopRun]]],
) -> None:
    rms, delays = [], []
    for label, m in matrix.items():
        r, d = observer_errors(m["observer"][1])
        rms.append(r)
        if label.startswith("tip_in"):
            delays.append(d)
            assert r <= 0.10, label
            if " g13 " in label:
                # 3 cycles in the gap with the gearbox impact inside one: measured 2-2.5 %
                # with that cycle redone from the impact on (19 % before)
                assert r <= 0.05, label
    assert float(np.median(rms)) <= 0.10
    assert max(delays) <= 1.0


def test_target_position_rms_everywhere(
    matrix: dict[str, dict[str, tuple[ManoeuvreMetrics, ClosedLoopRun]]],
) -> None:
    """Measured: worst 5.6 % (gear 4 tip-in at 40 t; the gear 4 tip-out at 15 t, which
    bounced in and out of the gap, 4.7 %: 6.2 % before the coast lock-up, 10.1 % before
    half the overtravel at a contact was credited to the twist)."""
    for label, m in matrix.items():
        r, _ = observer_errors(m["observer"][1])
        assert r <= 0.10, label


def test_target_contact_within_one_cycle_everywhere(
    matrix: dict[str, dict[str, tuple[ManoeuvreMetrics, ClosedLoopRun]]],
) -> None:
    """Measured: <= 0.6 cycle everywhere. Before the coast hand-back locked up at near-zero
    slip and aimed at the lock share of the drag, the gear 4 tip-outs bounced their gap
    open again after the lock-up: 6.7 cycles (1.9 with the near-zero-slip lock-up alone).
    Over sensor seeds 0-7, 4 of 96 runs flag a contact more than a cycle off (docs/ecu.md,
    "Coast lock-up")."""
    for label, m in matrix.items():
        _, d = observer_errors(m["observer"][1])
        assert d <= 1.0, label


@pytest.mark.parametrize("scale", [0.9, 1.1])
@pytest.mark.parametrize("what", ["inertia", "stiffness"])
def test_position_observer_with_model_mismatch(what: str, scale: float) -> None:
    params = mismatched_ecu(load_params(), **{what: scale})
    run = run_closed_loop(load_scenario("tip_in_coast"), "observer", params=params)
    rms, delay = observer_errors(run)
    limit = 0.10 if what == "inertia" else 0.30  # stiffness: measured up to ~22 % (docs/ecu.md)
    assert rms <= limit
    assert delay <= 1.0


def _stiffness_mismatch(scale: float) -> EcuParams:
    return mismatched_ecu(load_params(), stiffness=scale)


@pytest.mark.parametrize("scale", [0.9, 1.1])
def test_size_observer_learns_the_shaft_compliance(scale: float) -> None:
    """ECU shafts ``scale`` x the truck's stiffness: the true twist is ``scale`` x the
    model's, which the size observer's λ learns from the odometry at high twist
    (measured: 0.903 and 1.109 after load_reversals; 1.005 on the nominal truck)."""
    lam = learned_compliance_scale(_stiffness_mismatch(scale))
    assert abs(lam / scale - 1.0) <= 0.02


@pytest.mark.parametrize("scale", [0.9, 1.1])
def test_stored_compliance_takes_the_stiffness_error_out_of_the_tip_out(scale: float) -> None:
    """Gear 10 tip-out, 40 t, ECU shafts 10 % off: with the model's twist split wrong at
    the opening the position is 19 % of the gap off (cold start, nothing learned yet);
    started from the compliance it learned on an earlier drive, the position observer
    runs on the corrected stiffness (measured 0.4 % and 1.5 %, nominal 0.4 %)."""
    case = acceptance_case("tip_out g10 40t")
    params = _stiffness_mismatch(scale)
    cold, _ = observer_errors(
        run_closed_loop(case.scenario, "observer", params=params, truck=case.truck)
    )
    stored = with_stored_compliance(params, learned_compliance_scale(params))
    rms, delay = observer_errors(
        run_closed_loop(case.scenario, "observer", params=stored, truck=case.truck)
    )
    assert cold >= 0.10  # what the stored value is there to fix
    assert rms <= 0.05
    assert delay <= 1.0


@pytest.mark.parametrize("variant", ["stiffness_+10%_adapted", "stiffness_-10%_adapted"])
def test_the_adapted_stiffness_variants_cross_the_bouncing_tip_out_inside_the_target(
    variant: str,
) -> None:
    """Gear 4 tip-out, 15 t, ECU shafts 10 % off and started from the compliance learned
    on `load_reversals`: the acceptance matrix's worst case for these variants, 10.2 %
    RMS (+10 %) while the road load learned in the shafts' unloading too. With the load
    learning only in the gap and in settled contact: 8.2 % and 5.2 % (docs/ecu.md)."""
    params, _ = ecu_variant(variant)
    case = acceptance_case("tip_out g4 15t")
    rms, delay = observer_errors(
        run_closed_loop(case.scenario, "observer", params=params, truck=case.truck)
    )
    assert rms <= 0.10
    assert delay <= 1.0


def test_a_fast_tip_out_is_not_pulled_back_to_the_flank_it_left() -> None:
    """Gear 7 tip-out, 40 t (the bench suite's case): three cycles in the gap, both gaps
    open in the first. The contact-by-likelihood test used to try the drive flank just
    left while the prediction moved away from it; it "touched" it, the torque test opened
    it again, and the estimate sat at the old flank for a cycle, 0.43 of the gap off
    (29 % RMS). Measured now: 9 %."""
    from hil.bench.runner import simulate
    from hil.bench.suite import full_suite

    case = next(
        c
        for c in full_suite()
        if c.group == "gears"
        and c.controller == "observer"
        and c.situation.startswith("tip_out g7")
    )
    rms, delay = observer_errors(simulate(case))
    assert rms <= 0.15
    assert delay <= 1.0


@pytest.mark.parametrize(
    ("key", "load_bound_nm"),
    [
        ("gears/tip_out g4 (9.16) 40t/observer", 1000.0),
        ("gears/tip_out g13 (direct) 40t/observer", 1500.0),
    ],
)
def test_a_coast_impact_leaves_the_road_load_estimate_where_it_was(
    key: str, load_bound_nm: float, bench_script: Callable[[str], ModuleType]
) -> None:
    """Tip-outs at 40 t (bench-suite cases). The coast impact's first contact cycles are
    ungated updates with NIS up to ~2000; they used to carry the position observer's
    random-walk road load far off the truck's (gear 4: from 1.4 to 6.8 kNm at the wheel,
    truth 1.2 kNm, 5.7 kNm off at worst; gear 13: 4.3 kNm off), and in gear 4 the model,
    decelerated by it, then led the truck's shaft torque by 100-380 Nm through the late
    rebound a second later and flagged that contact 2.4 cycles late. Now the load stays
    within 0.9 kNm (gear 4) and 1.3 kNm (gear 13) of the truth from 0.5 s on, the worst in
    the oscillation after the impact, and every contact is flagged within a cycle
    (`bench/road_load.py` prints the figures; on 65637d0, before, the old ones)."""
    from hil.bench.runner import simulate
    from hil.bench.suite import suite_case

    rms, delay = observer_errors(simulate(suite_case(key)))
    assert delay <= 1.0
    assert rms <= 0.10
    # the load itself, from 0.5 s on (converged from its prior), by the bench script the
    # docs quote
    errors = bench_script("road_load").load_errors(key)
    assert errors.position_nm <= load_bound_nm


def test_the_road_load_estimate_holds_through_an_unloading(
    bench_script: Callable[[str], ModuleType],
) -> None:
    """Gear 13 tip-out at 40 t (bench-suite case): the shafts unload from 3.7 kNm to zero
    in 60 ms, in contact. The position observer's road load learns only in the gap and in
    settled contact; before, the unloading's updates (the speeds' and the odometry's)
    carried it 1192 -> 599 Nm while the truck's stayed at 1703 Nm. Now it holds through
    the unloading. Once the coast contact has settled it is as far from the truth as the
    filter itself says it may be (its own standard deviation, still ~1 kN·m here: at 40 t
    a gap's 10 ms wheel samples carry little of the load, and it converges slowly from its
    prior); 0.7 kN·m off with the gap of a 30 Nm crossing torque, 0.93 kN·m with the
    longer gap of the coast gap torque (docs/ecu.md, "Coast gap torque")."""
    errors = bench_script("road_load").load_errors(
        "gears/tip_out g13 (direct) 40t/observer", from_s=0.9
    )
    unloading = [e for t, _, e, shaft, _ in errors.series if t >= 1.0 and shaft > 0.0]
    assert len(unloading) >= 5
    assert max(unloading) - min(unloading) <= 50.0
    settled = [(abs(e - truth), sd) for t, truth, e, _, sd in errors.series if 1.25 <= t <= 1.35]
    assert settled and all(err <= 1.5 * sd for err, sd in settled)


def test_a_contact_just_before_a_sample_is_flagged_at_the_sample_nearest_it() -> None:
    """Gear 2 tip-in, 40 t, and the gear 10 tip-out with the truck's shafts 10 % stiffer
    than the ECU's (bench-suite cases). The teeth met 2 ms and 4 ms before a sample whose
    estimate stood 0.8 % and 8 % of the gap short of the flank: flagged at the sample
    after, 1.2 and 1.4 cycles late. The flag now goes up where the estimate's speed
    reaches the flank within half a cycle: 0.2 and 0.4 cycle. The positions and the
    control are the filter's either way (the RMS errors and the clutch requests do not
    move; the gear 2 tip-in's RMS, 5.12 % then, reads 1.47 % since the locked upstream
    speed's noise is the engine torque's error, docs/observer-model.md)."""
    from hil.bench.runner import simulate
    from hil.bench.suite import full_suite

    keys = (
        "gears/tip_in g2 (crawl 13.28) 40t/observer",
        "mismatch/tip_out g10 stiffness +10 %/observer",
    )
    cases = {c.key: c for c in full_suite()}
    for key, rms_before in zip(keys, (0.0147, 0.1744), strict=True):
        rms, delay = observer_errors(simulate(cases[key]))
        assert delay <= 0.5, key
        assert rms == pytest.approx(rms_before, abs=5e-4), key


@pytest.mark.parametrize("scale", [0.9, 1.0, 1.1])
def test_the_engine_inertia_is_learned_in_the_hand_backs(scale: float) -> None:
    """ECU inertias ``scale`` x the truck's: the engine flaring against the slipping clutch
    in each hand-back of load_reversals measures J_e (measured: 1.105, 0.9915 and 0.906
    of the ECU's nominal for 0.9, 1.0 and 1.1; truth 1/scale)."""
    learned = learned_engine_inertia_scale(mismatched_ecu(load_params(), inertia=scale))
    assert abs(learned * scale - 1.0) <= 0.02


def test_ecu_inertias_10_percent_heavy_stay_inside_the_target_cold_and_adapted() -> None:
    """ECU inertias 10 % above the truck's, the acceptance matrix: started from the engine
    inertia it learned on an earlier drive, every case's position error is inside the
    10 % target (measured worst 4.5 %), and cold too (worst 5.9 %; 12.1 % before a
    re-contact on the flank just left had to lie within the estimate's reach, the gear 13
    tip-out at 15 t). The gearbox's inertias stay 10 % off (only the engine's is
    learned); the measured odometry carries the gaps (docs/observer-model.md)."""
    params = mismatched_ecu(load_params(), inertia=1.1)
    stored = with_stored_engine_inertia(params, learned_engine_inertia_scale(params))
    cases = acceptance_cases(quick=True)
    cold, adapted = (
        [
            observer_errors(run_closed_loop(c.scenario, "observer", params=p, truck=c.truck))[0]
            for c in cases
        ]
        for p in (params, stored)
    )
    assert max(adapted) <= 0.08
    assert max(cold) <= 0.10


def _heavy_ecu_run(label: str) -> tuple[ClosedLoopRun, float, float]:
    """The acceptance case ``label`` with the ECU's inertias 10 % above the truck's (cold):
    the run, its crossing RMS / gap and its worst contact delay (cycles)."""
    case = acceptance_case(label)
    params = mismatched_ecu(load_params(), inertia=1.1)
    run = run_closed_loop(case.scenario, "observer", params=params, truck=case.truck)
    rms, delay = observer_errors(run)
    return run, rms, delay


def test_a_stalled_tip_out_is_not_put_back_on_the_flank_it_left() -> None:
    """Gear 13 tip-out at 15 t, ECU inertias 10 % heavy (cold): the crossing stalls 0.6 of
    the half gap from the drive flank for five cycles, where the output-shaft speed fits
    'in the gap' and 'touched the drive flank' about equally. One 2.4σ sample made the
    likelihood test put the estimate back on the drive flank, 0.27 of α̂ beyond its reach
    (3σ of its position); the gap then re-opened from there, 20-26 % of the gap off for
    three cycles (12.1 % RMS). The flank just left is now tried only within that reach: no
    drive-side flag between the opening and the coast contact, 4.3 % RMS."""
    run, rms, delay = _heavy_ecu_run("tip_out g13 15t")
    assert rms <= 0.06
    assert delay <= 1.0
    side = run.ecu["ecu_contact_side"]
    opened = int(np.flatnonzero((side[:-1] == 1) & (side[1:] == 0))[0]) + 1
    coast = opened + int(np.flatnonzero(side[opened:] == -1)[0])
    assert not (side[opened:coast] == 1).any()


def test_gap_positions_follow_the_measured_odometry_not_the_model_inertias() -> None:
    """The gear 4 crossings of one to four ECU samples with the ECU's inertias 10 % off
    (engine inertia adapted, gearbox inertias not): the position in the gap is read off
    the pulse-timing odometry from the last contact cycle, and the unloading before the
    opening from a settled contact, so the model's inertias no longer set it. Before:
    10.3 % (tip-in, +10 %) and 15.9 % (tip-out, -10 %, the gap opened a cycle early)."""
    for variant, label in (
        ("inertia_+10%_adapted", "tip_in g4 40t"),
        ("inertia_-10%_adapted", "tip_out g4 40t"),
    ):
        params, _ = ecu_variant(variant)
        case = acceptance_case(label)
        rms, delay = observer_errors(
            run_closed_loop(case.scenario, "observer", params=params, truck=case.truck)
        )
        assert rms <= 0.07, (variant, label, rms)
        assert delay <= 1.0, (variant, label, delay)


def test_tip_out_with_a_heavier_ecu_model_follows_the_slipping_clutch() -> None:
    """ECU inertias 10 % above the truck's, gear 4 tip-out, 40 t. The coast impact throws
    the gearbox input side past the engine: the truck's clutch slips the other way for
    ~0.25 s. The model's slip crossed zero, its clutch locked, and a torque share lowered
    by a gearbox gap it kept opening hid the break-away: it stayed locked, drifted 0.3 of
    the gap into a false crossing to the drive side and missed the next coast contact
    (53 % RMS). Measured slip that no gearbox opening explains now unlocks it: 19 %, the
    rest mostly the heavier model's deeper excursion into the gap at 2.6 s."""
    run, rms, delay = _heavy_ecu_run("tip_out g4 40t")
    assert rms <= 0.25
    assert delay <= 5.0
    e = run.ecu
    ringing = (e["ecu_t_s"] > 1.2) & (e["ecu_t_s"] < 1.75)  # loaded coast contact throughout
    # no false crossing to the drive side (one cycle's false opening at 1.25 s remains)
    assert np.all(e["ecu_contact_side"][ringing] != 1)
    assert np.count_nonzero(e["ecu_contact_side"][ringing] == 0) <= 1


def test_tip_out_with_a_softer_ecu_model_still_finds_the_coast_side() -> None:
    """ECU shafts 10 % softer than the truck's, gear 10 tip-out, 40 t. The model's torque
    lags the truck. Measured before the slip-direction check (0ee987f): the model's
    clutch 'broke away' a few cycles early and the wrong way, and the ECU stayed in drive
    contact for good, crossed again every second and held the clutch at 150 Nm. With it,
    the coast contact came ~10 cycles late (RMS 49 % of the gap): the model's locked pair
    needed 662 Nm against a falling 661 Nm capacity, its clutch broke away while the
    truck's held, and the filter diverged. Now a break-away needs 5 % over the capacity
    and one the speeds never show is undone: contact 1.3 cycles late, RMS 19 % (the
    twist split T(1/k - 1/k̂) at the opening, docs/observer-model.md)."""
    case = acceptance_case("tip_out g10 40t")
    run = run_closed_loop(
        case.scenario, "observer", params=_stiffness_mismatch(0.9), truck=case.truck
    )
    rms, delay = observer_errors(run)
    assert delay <= 3.0
    assert rms <= 0.3
    e = run.ecu
    late = e["ecu_t_s"] > 1.5
    assert np.all(e["ecu_contact_side"][late] == -1)
    # handed back (the coast hand-back locks up at near-zero slip: 0.7 s here), one crossing,
    # not crossing again and again
    assert np.all(e["ecu_phase"][e["ecu_t_s"] > 2.0] == 0)
    phase = e["ecu_phase"]
    assert int(np.sum((phase[1:] == 1) & (phase[:-1] != 1))) == 1


def test_size_observer_within_5_percent_after_5_reversals() -> None:
    run = run_closed_loop(load_scenario("load_reversals"), "observer")
    errs = size_errors_after_reversals(run)
    assert len(errs) >= 5
    assert errs[4] <= 0.05
    assert max(errs[4:]) <= 0.08


def test_size_reconverges_after_wear_step() -> None:
    """+30 % gap at 15.5 s: back within 5 % within 10 reversals (measured: after the first)."""
    sc = load_scenario("wear_step")
    run = run_closed_loop(sc, "observer")
    t_step = next(ev.t_s for ev in sc.events if ev.fd_half_gap_rad is not None)
    e = run.ecu
    after = e["ecu_t_s"] > t_step + 10 * 1.5
    err = np.abs(e["ecu_half_gap_estimate_rad"][after] / e["true_half_gap_rad"][after] - 1.0)
    assert float(np.max(err)) <= 0.05
    # and it moved: right after the step it was ~23 % low (the nominal estimate)
    before = (e["ecu_t_s"] > t_step - 1.0) & (e["ecu_t_s"] < t_step)
    assert np.all(np.abs(e["ecu_half_gap_estimate_rad"][before] / 0.026 - 1.0) > 0.15)


@pytest.mark.parametrize("seed", [0, 2, 4])
def test_size_holds_through_a_contact_made_before_the_torque_turned(seed: int) -> None:
    """A fast tip-out can cross the gap before the torque sign has turned, so the new
    contact is already made when the size observer's wait starts. The filter has to stay
    on the contact model then: on the gap model, sensor seed 2 dipped to -23 % for a
    cycle when the offsets came back (measured now: 2.2-3.6 % at worst over 12 seeds).
    """
    sc = load_scenario("wear_step")
    run = run_closed_loop(sc, "observer", seed=seed)
    t_step = next(ev.t_s for ev in sc.events if ev.fd_half_gap_rad is not None)
    e = run.ecu
    after = e["ecu_t_s"] > t_step + 15.0
    err = np.abs(e["ecu_half_gap_estimate_rad"][after] / e["true_half_gap_rad"][after] - 1.0)
    assert float(np.max(err)) <= 0.05


def test_size_observer_learns_a_gap_it_was_not_told() -> None:
    """A truck with +50 % gaps, the ECU starting from its nominal size: learned in 5 reversals."""
    run = run_closed_loop(
        load_scenario("load_reversals"), "observer", truck=load_truck("worn_backlash")
    )
    errs = size_errors_after_reversals(run)
    assert len(errs) >= 5
    assert errs[4] <= 0.05
    assert max(errs[4:]) <= 0.08


def test_the_learned_size_is_used_from_the_second_reversal_on() -> None:
    """+50 % gaps, the ECU told the nominal: the controllers cross on the nominal half-gap
    until the size observer has seen ``valid_after_reversals`` (2) reversals, then on its
    estimate, which ends within 5 % of the truck's. (That the estimate converges is not
    enough: an estimate never declared valid is never used.)"""
    assert load_params().size_observer.valid_after_reversals == 2
    run = run_closed_loop(
        load_scenario("load_reversals"), "observer", truck=load_truck("worn_backlash")
    )
    e = run.ecu
    t = e["ecu_t_s"]
    valid = e["ecu_size_valid"] > 0
    t_contacts = [tc for tc, _, _ in contacts(run)]
    nominal = load_params().driveline.fd_half_gap_rad
    before = t < t_contacts[1]
    assert not np.any(valid[before])
    assert np.all(e["ecu_half_gap_rad"][before] == nominal)
    first = float(t[int(np.argmax(valid))])
    assert t_contacts[1] <= first < t_contacts[2]
    assert np.all(valid[t >= first])
    used = t >= first
    assert np.array_equal(e["ecu_half_gap_rad"][used], e["ecu_half_gap_estimate_rad"][used])
    assert e["ecu_half_gap_rad"][-1] == pytest.approx(e["true_half_gap_rad"][-1], rel=0.05)
    assert e["true_half_gap_rad"][-1] > 1.4 * nominal


def test_baseline_calibration_is_the_documented_procedure() -> None:
    tip_in_s, tip_out_s = calibrate_baseline()
    b = load_params().baseline
    assert math.isclose(tip_in_s, b.tip_in_slow_time_s, abs_tol=1e-9)
    assert math.isclose(tip_out_s, b.tip_out_slow_time_s, abs_tol=1e-9)


def test_baseline_calibration_runs_on_the_truck_it_is_given() -> None:
    # a faster actuator (5 ms dead time + 15 ms lag, bench/faster_hardware.py) moves the
    # tip-out's true contact against the trigger: the calibration is the given truck's
    truck = load_truck("default_40t")
    fast = replace(
        truck, clutch=replace(truck.clutch, actuator_dead_time_s=0.005, actuator_lag_s=0.015)
    )
    default = calibrate_baseline()
    assert calibrate_baseline(truck=truck) == default
    tip_in_s, tip_out_s = calibrate_baseline(truck=fast)
    assert (tip_in_s, tip_out_s) != default
    assert math.isclose(tip_out_s, 0.14, abs_tol=1e-9)


def test_closed_loop_is_bit_identical_run_to_run() -> None:
    sc = replace(load_scenario("tip_in_coast"), duration_s=2.0)
    a = run_closed_loop(sc, "observer")
    b = run_closed_loop(sc, "observer")
    assert np.array_equal(a.trace.data, b.trace.data)
    for k in a.ecu:
        assert np.array_equal(a.ecu[k], b.ecu[k], equal_nan=True), k


def test_oracle_is_only_reachable_through_the_evaluation_hook() -> None:
    from ecu.core import Ecu
    from ecu.errors import ConfigError
    from ecu.params import params_from_dict

    with pytest.raises(ConfigError):
        params_from_dict({"ecu": {"controller": "oracle"}})
    assert Ecu(load_params()).supervisor.preferred.name == "OBSERVER"


_SPIKE_FIELDS = {
    "wheels": ("wheel_speed_left_rad_s", "wheel_speed_right_rad_s"),
    "output_shaft": ("output_shaft_speed_rad_s",),
    "engine": ("engine_speed_rad_s",),
}


def _speed_spike(
    at_cycle: int, rad_s: float = 0.5, signal: str = "wheels"
) -> Callable[[int, EcuInputs], EcuInputs]:
    """A fault: ``signal`` ("wheels": both wheel speeds, "output_shaft", "engine")
    ``rad_s`` high in ECU cycle ``at_cycle`` only."""
    fields = _SPIKE_FIELDS[signal]

    def spike(cycle: int, inputs: EcuInputs) -> EcuInputs:
        if cycle != at_cycle:
            return inputs
        assert all(getattr(inputs, f) is not None for f in fields)
        return replace(inputs, **{f: getattr(inputs, f) + rad_s for f in fields})

    return spike


def test_one_corrupted_wheel_speed_sample_does_not_ruin_the_size() -> None:
    """A +0.5 rad/s wheel-speed sample (250 sigma) in steady drive contact.

    The position observer leaves it out of its updates and of θd, and the size
    observer's odometry drops it too: the size reads as without it at every contact
    (kept in that odometry it was a step in both offsets: 9.9 % at the next contact,
    against 3.5 % clean; the gates bound it and the offsets re-learned from there).
    """
    sc = load_scenario("load_reversals")
    clean = size_errors_after_reversals(run_closed_loop(sc, "observer"))
    errs = size_errors_after_reversals(run_closed_loop(sc, "observer", fault=_speed_spike(620)))
    assert len(errs) == len(clean)
    assert max(abs(a - b) for a, b in zip(errs, clean, strict=True)) <= 0.005


def test_a_tip_in_during_the_coast_hand_back_is_crossed_at_once() -> None:
    """Lift off at 1 s, tip in again 0.3 s later, gear 10, 40 t: the coast hand-back (it
    locks up at near-zero slip) is still running. The ECU starts a new crossing on the
    first cycle that sees the demand, at the crossing law's torque, rather than carrying
    on with a hand-back aimed at the drive torque."""
    sc = load_scenario("tip_in_coast")
    demand = Timeline((0.0, 1.0, 1.0, 1.3, 1.3), (1200.0, 1200.0, -150.0, -150.0, 1500.0))
    run = run_closed_loop(replace(sc, name="tip_out_then_in", demand=demand, duration_s=2.5))
    e = run.ecu
    t, phase, req = e["ecu_t_s"], e["ecu_phase"], e["ecu_request_nm"]
    k = int(np.searchsorted(t, 1.3 + 1e-9))  # the first cycle that sees the new demand
    assert phase[k - 1] == 2  # still handing back the coast side
    assert phase[k] == 1
    crossing = np.flatnonzero(phase[k:] == 1) + k
    cap = load_params().observer_controller.max_crossing_torque_nm
    assert np.all(req[crossing[1:]] <= cap + 1e-9)  # after the rate-limited first cycle
    assert np.any(phase[crossing[-1] + 1 :] == 2)  # ... and hands back after the contact


def test_an_unknown_acceptance_case_is_a_one_line_error() -> None:
    with pytest.raises(ValueError, match=r"unknown acceptance case 'tip_in g99 40t' \(known: "):
        acceptance_case("tip_in g99 40t")
    assert acceptance_case("tip_out g10 40t").label == "tip_out g10 40t"


def test_a_wheel_speed_outlier_in_an_unloading_does_not_move_the_opening() -> None:
    """Gear 4 tip-out, 40 t, ECU inertias 10 % low (engine inertia adapted): the twist
    follows the measured odometry from the settled drive contact while the shafts unload.
    A one-cycle +0.5 rad/s wheel-speed outlier in the unloading is beyond 8 sigma of its
    prediction, so the odometry takes the model's cycle mean for that sample: kept, it
    would pull the twist 10 ms x 0.5 rad/s off (the gap opened early: 17 % RMS against
    6 %, measured with the outlier kept)."""
    params, _ = ecu_variant("inertia_-10%_adapted")
    case = acceptance_case("tip_out g4 40t")

    spike = _speed_spike(106)  # 1.06 s: the shafts unloading after the lift-off at 1 s
    clean = run_closed_loop(case.scenario, "observer", params=params, truck=case.truck)
    hit = run_closed_loop(case.scenario, "observer", params=params, truck=case.truck, fault=spike)
    rms_clean, _ = observer_errors(clean)
    rms, delay = observer_errors(hit)
    assert rms <= rms_clean + 0.03
    assert delay <= 1.0


@pytest.mark.parametrize("rad_s", [0.5, 3.0])
def test_an_output_shaft_spike_in_an_unloading_keeps_the_observers(rad_s: float) -> None:
    """The same unloading, one output-shaft sample high. Through the gear ratio it reads
    as a slip far the other way from the one the clutch broke away on; taken at its word
    the model's clutch slipped the wrong way for a cycle, the size observer reset and the
    ECU crossed on its baseline fallback (50 % RMS, measured before the slip side had to
    fit the speeds too). Now nothing is invalid and the crossing is the clean run's."""
    params, _ = ecu_variant("inertia_-10%_adapted")
    case = acceptance_case("tip_out g4 40t")
    spike = _speed_spike(106, rad_s, "output_shaft")
    clean = run_closed_loop(case.scenario, "observer", params=params, truck=case.truck)
    hit = run_closed_loop(case.scenario, "observer", params=params, truck=case.truck, fault=spike)
    faults = hit.ecu["ecu_faults"].astype(int)
    invalid = int(Fault.SIZE_OBSERVER_INVALID | Fault.POSITION_OBSERVER_INVALID)
    assert not np.any(faults & invalid)
    assert np.array_equal(hit.ecu["ecu_mode"], clean.ecu["ecu_mode"])  # never the fallback
    rms, delay = observer_errors(hit)
    assert rms <= observer_errors(clean)[0] + 0.03
    assert delay <= 1.0


@pytest.mark.parametrize(("signal", "rad_s"), [("engine", -5.0), ("output_shaft", 0.5)])
def test_one_speed_spike_in_steady_contact_does_not_unlock_the_model_clutch(
    signal: str, rad_s: float
) -> None:
    """Gear 4 tip-in, 40 t, coasting locked 0.1 s before the demand step: one engine-speed
    sample 5 rad/s low reads as the engine running away from the locked pair, one
    output-shaft sample 0.5 rad/s high as a slip into the mesh flank. Either unlocked the
    model's clutch on that one sample and took it as shown by the speeds, so the next
    samples (no slip) could not lock it again: 59 % RMS in the crossing, and the
    output-shaft one sent the ECU to its baseline fallback. Now the slip must show in the
    cycles after too: 3.6 % and 5.7 % (clean 2.1 %). (Since the engine-speed screen the
    engine sample is held as well: coasting against ~240 Nm of capacity, the engine
    cannot lose 5 rad/s in a cycle; the output-shaft case is the slip rule's alone.)"""
    case = acceptance_case("tip_in g4 40t")
    spike = _speed_spike(90, rad_s, signal)
    clean = run_closed_loop(case.scenario, "observer", truck=case.truck)
    hit = run_closed_loop(case.scenario, "observer", truck=case.truck, fault=spike)
    faults = hit.ecu["ecu_faults"].astype(int)
    assert not np.any(faults & int(Fault.SIZE_OBSERVER_INVALID | Fault.POSITION_OBSERVER_INVALID))
    assert np.array_equal(hit.ecu["ecu_mode"], clean.ecu["ecu_mode"])
    rms, delay = observer_errors(hit)
    assert rms <= 0.08
    assert delay <= 1.0


@pytest.mark.parametrize(("signal", "rad_s"), [("engine", 5.0), ("output_shaft", -3.0)])
def test_a_slip_into_the_flank_on_one_sample_in_a_settled_contact_leaves_the_shafts(
    signal: str, rad_s: float
) -> None:
    """Gear 10 tip-out, 40 t, driving settled 0.1 s before the lift-off: one engine sample
    5 rad/s high or one output-shaft sample 3 rad/s low reads as a slip pushing the
    gearbox mesh into its drive flank. The model unlocked at once and predicted that cycle
    on the clutch capacity, which wound its shafts 7 % up; the odometry's output-shaft
    screen and its reference re-base then took the model's excursion as measured, and the
    unloading 0.1 s later opened the gap late: 12.4 % RMS (clean 0.1 %). In a settled
    contact the cycle is now predicted locked and the unlock waits for the next sample:
    the crossing reads as the clean run's."""
    case = acceptance_case("tip_out g10 40t")
    clean = run_closed_loop(case.scenario, "observer", truck=case.truck)
    hit = run_closed_loop(
        case.scenario, "observer", truck=case.truck, fault=_speed_spike(90, rad_s, signal)
    )
    rms, delay = observer_errors(hit)
    assert rms <= observer_errors(clean)[0] + 0.01
    assert delay <= 1.0


@pytest.mark.parametrize(
    ("label", "rad_s"),
    [("tip_out g10 40t", -5.0), ("tip_out g10 40t", 5.0), ("tip_in g10 40t", 5.0)],
)
def test_an_engine_speed_spike_in_the_unloading_is_not_a_slip(label: str, rad_s: float) -> None:
    """Gear 10, 40 t, 20 ms after the demand step: one engine-speed sample 5 rad/s off
    reads as the engine running away from the locked pair. The model slipped for a cycle
    on the wrong side's capacity (-1.4 kNm at the clutch instead of the engine's +0.7 in
    the tip-out), which opened its gaps under a truck still in drive contact: 61 % RMS.
    The next sample shows no slip, so it locks again at once: 7.7 %; but the input-side
    speed was then set from that sample, a cycle after the locked prediction's start,
    while the engine decelerates at ~15 rad/s²: the gap opened a cycle early (7.7 % in
    the tip-out, 12.1 % in the tip-in). The cycle was predicted locked, so the relock now
    leaves its state: the tip-out's +5 rad/s sample is within what the engine torque can
    do against the capacity there, so that case is the relock's. The tip-out's -5 and
    the tip-in's +5 (its capacity is already down to 234 Nm) are beyond it, so the
    engine-speed screen holds them. All three read as their clean runs now."""
    case = acceptance_case(label)
    clean = run_closed_loop(case.scenario, "observer", truck=case.truck)
    spike = _speed_spike(102, rad_s, "engine")
    hit = run_closed_loop(case.scenario, "observer", truck=case.truck, fault=spike)
    rms, delay = observer_errors(hit)
    assert delay <= 1.0
    assert rms <= observer_errors(clean)[0] + 0.005
    assert delay <= 1.0


@pytest.mark.parametrize(("label", "cycle"), [("tip_in g10 40t", 104), ("tip_in g4 40t", 108)])
@pytest.mark.parametrize("rad_s", [1.0, -1.0])
def test_a_wheel_speed_spike_in_a_crossing_is_left_out(
    label: str, cycle: int, rad_s: float
) -> None:
    """A 1 rad/s wheel-speed sample in the gap (gear 10) and in the opening cycle (gear 4,
    redone inside the cycle, not gated). The innovations of a crossing are not gated,
    so it pulled the gap position: 24-34 % and 39-42 % RMS. The wheels' prediction is
    good to a few hundredths of a rad/s in any crossing, so the sample is left out of
    the cycle's updates and of θd: 0.3 % and 2.0 % (clean 0.5 % and 2.1 %)."""
    case = acceptance_case(label)
    spike = _speed_spike(cycle, rad_s)
    clean = run_closed_loop(case.scenario, "observer", truck=case.truck)
    hit = run_closed_loop(case.scenario, "observer", truck=case.truck, fault=spike)
    rms, delay = observer_errors(hit)
    assert rms <= observer_errors(clean)[0] + 0.01
    assert delay <= 1.0


def _frame_lost(
    at_cycle: int, cycles: int, fields: tuple[str, ...]
) -> Callable[[int, EcuInputs], EcuInputs]:
    """A fault: the frame carrying ``fields`` not received for ``cycles`` ECU cycles from
    ``at_cycle`` (the ECU holds the last values, flagged MISSING)."""

    def lost(cycle: int, inputs: EcuInputs) -> EcuInputs:
        if at_cycle <= cycle < at_cycle + cycles:
            return replace(inputs, **dict.fromkeys(fields))
        return inputs

    return lost


@pytest.mark.parametrize("cycle", [104, 108])
def test_a_held_output_shaft_sample_is_no_measurement(cycle: int) -> None:
    """Gear 4 tip-in, 40 t: two ETC1 frames lost in the crossing. The held output-shaft
    speed was a measurement like any other and entered θd: 8.1 % and 10.4 % RMS (clean
    2.1 %). A held sample's row is now left out of the update, the odometry takes the
    model's cycle mean for it, and the clutch state waits for fresh speeds: 2.1 and
    2.8 %."""
    case = acceptance_case("tip_in g4 40t")
    clean = run_closed_loop(case.scenario, "observer", truck=case.truck)
    lost = _frame_lost(cycle, 2, ("output_shaft_speed_rad_s",))
    hit = run_closed_loop(case.scenario, "observer", truck=case.truck, fault=lost)
    rms, delay = observer_errors(hit)
    assert rms <= observer_errors(clean)[0] + 0.01
    assert delay <= 1.0


def test_a_held_engine_speed_in_the_flare_is_no_lock_up() -> None:
    """Gear 10 tip-in, 40 t: two EEC1 frames lost at the contact, as the hand-back lets the
    engine flare. Against the fresh output shaft the held engine speed read the slip
    closing: the controller counted a lock-up and raised the clutch to its contact
    capacity against a slipping clutch, the position observer locked its model clutch
    (NIS 31 000), diverged and reset, and the ECU ran 47 cycles on its baseline fallback.
    Neither decides anything on a held sample now: the run's modes are the clean run's."""
    case = acceptance_case("tip_in g10 40t")
    clean = run_closed_loop(case.scenario, "observer", truck=case.truck)
    eec1 = ("engine_speed_rad_s", "engine_torque_nm", "demand_torque_nm")
    hit = run_closed_loop(
        case.scenario, "observer", truck=case.truck, fault=_frame_lost(106, 2, eec1)
    )
    faults = hit.ecu["ecu_faults"].astype(int)
    assert not np.any(faults & int(Fault.SIZE_OBSERVER_INVALID | Fault.POSITION_OBSERVER_INVALID))
    assert np.array_equal(hit.ecu["ecu_mode"], clean.ecu["ecu_mode"])
    assert observer_errors(hit)[0] <= observer_errors(clean)[0] + 0.005


def test_the_gearbox_mesh_stays_shut_through_a_tip_in_hand_back() -> None:
    """Gear 10 tip-in, 40 t: after the final-drive impact the truck's gearbox mesh stays in
    drive contact (500-600 Nm) through the hand-back. The model's mesh rings at ~0.5 ms,
    barely damped within a 10 ms cycle, and on its instantaneous torque alone the model
    opened and shut its gearbox gap every cycle for 0.07 s (NIS ~1000 each time). It now
    opens only if the torque the mesh carries once the ringing has died says so too."""
    case = acceptance_case("tip_in g10 40t")
    plant = case.scenario.build_plant(case.truck)
    ecu = Ecu(load_params())
    every = round(ecu.params.period_s / plant.dt_s)
    request = case.truck.clutch.max_torque_nm
    modes: list[int] = []
    for k in range(round(1.4 / plant.dt_s)):
        if k % every == 0:
            inputs = ecu_inputs_from(plant, case.truck.vehicle.mass_kg)
            request = ecu.step(inputs, k // every).clutch_request_nm
            modes.append(ecu.position.gb_mode)
        case.scenario.apply(plant)
        plant.step(request)
    after = modes[100:140]  # the demand steps at cycle 100
    openings = sum(1 for a, b in itertools.pairwise(after) if a != GAP and b == GAP)
    assert openings == 1  # the crossing's, and no chatter after the impact
    assert after[-1] == 1


@pytest.mark.parametrize("rad_s", [3.0, -3.0])
def test_a_gross_output_shaft_spike_in_a_hand_back_stays_out_of_the_size(rad_s: float) -> None:
    """Gear 10 tip-out, 40 t, 0.3 s after the lift-off, in the coast hand-back: one
    output-shaft sample 3 rad/s off. The position observer screens it out of its own θd,
    but the size observer's θd kept the step (9.7 mrad at the wheel): its offset row stayed
    beyond its gate, it diverged and reset, and the ECU ran 31-32 cycles on the baseline.
    A screened outlier that large (clean runs: at most 0.55 rad/s,
    `bench/output_shaft_bound.py --screen`) now stays out of the size observer's θd too:
    the run's modes are the clean run's."""
    case = acceptance_case("tip_out g10 40t")
    clean = run_closed_loop(case.scenario, "observer", truck=case.truck)
    spike = _speed_spike(130, rad_s, "output_shaft")
    hit = run_closed_loop(case.scenario, "observer", truck=case.truck, fault=spike)
    faults = hit.ecu["ecu_faults"].astype(int)
    assert not np.any(faults & int(Fault.SIZE_OBSERVER_INVALID | Fault.POSITION_OBSERVER_INVALID))
    assert np.array_equal(hit.ecu["ecu_mode"], clean.ecu["ecu_mode"])
    size_clean = clean.ecu["ecu_half_gap_estimate_rad"][-1]
    assert hit.ecu["ecu_half_gap_estimate_rad"][-1] == pytest.approx(size_clean, rel=0.01)


def test_an_adapted_variant_with_the_bank_is_that_ecu_with_the_bank_on() -> None:
    """``inertia_-10%_adapted_bank`` (bench/long_runs.py matrix): the adapted ECU, the same
    stored engine inertia, and only the model bank switched on."""
    adapted, learned = ecu_variant("inertia_-10%_adapted")
    banked, learned_too = ecu_variant("inertia_-10%_adapted_bank")
    assert learned is not None and learned_too == learned
    assert not adapted.position_observer.model_bank and banked.position_observer.model_bank
    po = replace(banked.position_observer, model_bank=False)
    assert replace(banked, position_observer=po) == adapted


def test_a_1000_nm_gear_7_tip_in_reaches_its_acceleration_in_the_t90_target() -> None:
    """Gear 7, 40 t, tip-in to 1000 Nm (bench/gear_scan.py): the shaped hand-back's first
    push (1.65 x the lock torque) brings the shafts past the torque 90 % of the
    acceleration needs, so t90 comes on it: 0.95x the baseline's. With the push at 1.53 it
    fell just short and t90 came on the second push, 1.31x."""
    from hil.bench.runner import simulate
    from hil.bench.suite import Case, Manoeuvre

    m = Manoeuvre("tip_in", 7, drive_nm=1000.0)
    t90 = {
        c: manoeuvre_metrics(simulate(Case("scan", "tip_in g7 default_40t 1000", m, c))).t90_s
        for c in ("baseline", "observer")
    }
    assert t90["observer"] <= 1.10 * t90["baseline"]


def _gear_2_tip_in_2000(slip_torque_error: bool = True) -> dict[str, ClosedLoopRun]:
    """Gear 2 tip-in to 2000 Nm at 40 t on bench/gear_scan.py's noise, baseline and
    observer; ``slip_torque_error`` False: the size observer without the slipping clutch's
    torque error in its process noise (as before the nineteenth session)."""
    from hil.bench.runner import build_params, simulate
    from hil.bench.suite import Case, Manoeuvre

    m = Manoeuvre("tip_in", 2, drive_nm=2000.0)
    cases = {c: Case("scan", "tip_in g2 default_40t 2000", m, c) for c in ("baseline", "observer")}
    params = build_params(cases["observer"])
    if not slip_torque_error:
        so = replace(params.size_observer, slip_torque_error_fraction=0.0, slip_torque_error_nm=0.0)
        params = replace(params, size_observer=so)
    return {
        "baseline": simulate(cases["baseline"]),
        "observer": simulate(cases["observer"], params=params),
    }


def test_a_size_observer_diverging_in_a_hand_back_does_not_end_it() -> None:
    """The gear 2 tip-in to 2000 Nm with the size observer as it was before its slipping
    clutch's torque error (next test): it diverges while the clutch slips in the shaped
    hand-back. The hand-back uses neither estimate, so the observer law finishes it and
    the ECU stays in OBSERVER; handed to the baseline mid-way the clutch went to full
    capacity against the slipping engine and the cut was 3 %."""
    from ecu.controllers import Phase
    from ecu.signals import ControllerMode

    runs = _gear_2_tip_in_2000(slip_torque_error=False)
    e = runs["observer"].ecu
    faults = e["ecu_faults"].astype(int)
    handback = e["ecu_phase"] == Phase.HANDBACK
    invalid = (faults & int(Fault.SIZE_OBSERVER_INVALID)) != 0
    assert np.any(handback & invalid)  # the situation this test is about
    assert np.all(e["ecu_mode"][handback] == ControllerMode.OBSERVER)
    pp = {c: manoeuvre_metrics(r).pp_torque_nm for c, r in runs.items()}
    assert 1.0 - pp["observer"] / pp["baseline"] >= 0.50


def test_the_size_observer_keeps_a_low_gear_shaped_hand_back() -> None:
    """The same tip-in as calibrated: the clutch torque the size observer's model takes
    while the clutch slips is the capacity estimate, and its error (10 % + 30 Nm) in the
    speeds' process noise keeps the filter through the shaped hand-back. Without it the speed
    rows drifted off (NIS 450 -> 3200 in four cycles) and it diverged for 30 cycles."""
    e = _gear_2_tip_in_2000()["observer"].ecu
    faults = e["ecu_faults"].astype(int)
    assert not np.any(faults & int(Fault.SIZE_OBSERVER_INVALID | Fault.FILTER_RESET))


def test_bank_members_parse_and_replace_the_calibrations() -> None:
    """``K:J,...`` (bench/model_bank.py and bench/long_runs.py ``--members``): ``K`` alone is
    ``K:1``; the members replace the calibration's, and bad text is a one-line error."""
    from hil.closed_loop import parse_bank_members, with_bank_members

    members = parse_bank_members("1.1:1,0.9")
    assert members == ((1.1, 1.0), (0.9, 1.0))
    po = with_bank_members(load_params(), members).position_observer
    assert po.model_bank_stiffness_factors == (1.1, 0.9)
    assert po.model_bank_inertia_factors == (1.0, 1.0)
    assert with_bank_members(load_params(), None) == load_params()
    with pytest.raises(ValueError, match=r"want K:J,\.\.\. pairs of numbers, got '1\.1:x'"):
        parse_bank_members("1.1:x")


def _clutch_sides(
    kind: str, gear: int, truck: str, level_nm: float
) -> tuple[ClosedLoopRun, list[tuple[int, int]]]:
    """Run a gear-scan situation with the observer controller and record, per ECU cycle,
    (the position observer's clutch side, the truck's clutch mode)."""
    from hil.bench.runner import simulate
    from hil.bench.suite import build_params, scan_case

    case = scan_case(kind, gear, truck, level_nm, "observer")
    sides: list[tuple[int, int]] = []
    run = simulate(
        case,
        params=build_params(case),
        after_step=lambda _j, ecu, plant: sides.append(
            (ecu.position.clutch_side, plant.truth().clutch_mode)
        ),
    )
    return run, sides


def test_a_clutch_that_sticks_inside_a_cycle_is_locked_there() -> None:
    """Gear 8 tip-out at 15 t from 1500 Nm (bench/gear_scan.py's): the truck's clutch slips
    in the unloading, sticks again ~7 ms before a sample, and both gaps open just before
    that sample. The model locks at that sample too (the lock-up located inside the cycle
    it happened in, not decided at the next), so the gap opens at the right sample and
    the crossing reads within 5 % of the gap; locked a cycle late, it read 12.8 %
    (bench/trace_case.py --gear 8 --truck light_15t --from 0.08 --to 0.15)."""
    from plant_sim.model import STICK

    run, sides = _clutch_sides("tip_out", 8, "light_15t", 1500.0)
    step = int(np.argmax(run.ecu["ecu_phase"] != 0))  # the crossing's first cycle
    slipped = next(j for j in range(step, len(sides)) if sides[j][1] != STICK)
    stuck = next(j for j in range(slipped, len(sides)) if sides[j][1] == STICK)
    assert sides[stuck - 1][0] != 0  # the model slipped with the truck
    assert sides[stuck][0] == 0  # ... and is locked at the first sample the truck is
    rms, delay = observer_errors(run)
    assert rms <= 0.05
    assert delay <= 1.0


def test_a_double_impact_inside_one_cycle_is_followed_in_order() -> None:
    """Gear 2 tip-out at 40 t from 1500 Nm (bench/gear_scan.py's): within the 10 ms after
    the final drive's coast impact the gearbox mesh crosses its whole gap and hits its
    coast flank. The model follows both inside that cycle (the mesh's impact located
    after its opening, the sample taken as the mean over the cycle's stretches), its
    clutch slips on with the truck's, and the crossings read within 5 % of the gap;
    followed a cycle late, its clutch locked while the truck's slipped by 17 rad/s and
    they read 23 % (bench/trace_case.py --gear 2 --kind tip_out --level 1500)."""
    from plant_sim.model import STICK

    run, sides = _clutch_sides("tip_out", 2, "default_40t", 1500.0)
    step = int(np.argmax(run.ecu["ecu_phase"] != 0))  # the crossing's first cycle
    slipped = next(j for j in range(step, len(sides)) if sides[j][1] != STICK)
    stuck = next(j for j in range(slipped, len(sides)) if sides[j][1] == STICK)
    # from its first cycle on, the model's clutch slips the way the truck's does until it
    # sticks again, but for the one cycle its slip passes zero where the truck's reverses
    # (three cycles locked, the truck's slipping, when the impact was followed late)
    off = sum(model != truck for model, truck in sides[slipped + 1 : stuck])
    assert off <= 1
    rms, delay = observer_errors(run)
    assert rms <= 0.05
    assert delay <= 1.0


def test_a_slip_measured_with_the_model_mesh_open_does_not_unlock_its_clutch() -> None:
    """Gear 1 tip-out at 15 t from 1000 Nm (bench/gear_scan.py's): in a rebound the model's
    gearbox mesh closes two cycles before the truck's, and the slip the speeds show while
    a mesh is open (engine against output shaft) is no clutch slip. Counted towards the
    locked clutch's three-cycle slip confirmation, the cycle the model's mesh closed
    completed it: the model slipped 19 cycles under a truck locked in its gap and its
    shafts wound to 7 kN·m (49 % of the gap RMS, contacts 10.8 cycles off). Now it slips
    for one cycle at most (the impact's break-away) and reads 16 %."""
    from plant_sim.model import STICK

    run, sides = _clutch_sides("tip_out", 1, "light_15t", 1000.0)
    longest = running = 0  # cycles in a row the model slips while the truck's clutch holds
    for model, truck in sides:
        running = running + 1 if model != 0 and truck == STICK else 0
        longest = max(longest, running)
    assert longest <= 2
    rms, _delay = observer_errors(run)
    assert rms <= 0.25


@pytest.mark.parametrize(
    ("kind", "gear", "truck", "level_nm"),
    [
        pytest.param("tip_in", 9, "default_40t", 1500.0, id="closing redo, gear 9 tip-in 40 t"),
        pytest.param("tip_out", 9, "light_15t", 2000.0, id="cascade, gear 9 tip-out 15 t"),
    ],
)
def test_a_locked_clutch_breaks_away_at_a_located_gearbox_impact(
    kind: str, gear: int, truck: str, level_nm: float
) -> None:
    """The clutch is still locked when the gearbox mesh hits a flank inside a cycle, and
    the mesh stops its relative speed within about a millisecond, far more torque than the
    capacity can pass to take the engine along: the truck's clutch slips from that sample
    on. So does the model's, its impact located inside the cycle; the crossing reads
    within 5 % of the gap (bench/gear_scan.py's situations).

    - Gear 9 tip-in at 40 t to 1500 Nm, the mesh closing in the crossing (the
      gearbox-closing redo). Held locked on the torque its locked pair carried at the
      cycle's end (67 Nm against a 176 Nm capacity), it slipped two cycles late, the
      engine's inertia behind its input side, and read 8.5 %.
    - Gear 9 tip-out at 15 t from 2000 Nm: at the final drive's coast contact the mesh
      opens and hits its coast flank inside the same cycle (a cascade). Held locked to
      the next cycle's torque test, it slipped two cycles late and its shaft torque ran
      1.5 kN·m ahead of the truck's."""
    from plant_sim.model import STICK

    run, sides = _clutch_sides(kind, gear, truck, level_nm)
    step = int(np.argmax(run.ecu["ecu_phase"] != 0))  # the crossing's first cycle
    slipped = next(j for j in range(step, len(sides)) if sides[j][1] != STICK)
    assert all(model == plant for model, plant in sides[slipped : slipped + 4])
    rms, delay = observer_errors(run)
    assert rms <= 0.05
    assert delay <= 1.0


def test_a_final_drive_floating_off_its_flank_at_zero_torque_opens_its_gap() -> None:
    """Gear 4 tip-out at 60 t from 2000 Nm (bench/gear_scan.py's): 0.9 s after the lift-off
    a rebound lands on the drive flank with the gearbox mesh open, and the truck's final
    drive floats off it at zero torque, 8 mrad at the pinion in 160 ms, on a relative speed
    below the speeds' noise. The model's torque test cannot see it (its shafts do not
    wind); the angle measured since that contact began does, and the model opens its gap
    7 cycles after the truck's (15 before, at its own mesh's closing, 4-7 mrad behind:
    10.8 % of the gap RMS; bench/trace_case.py --gear 4 --truck heavy_60t --kind tip_out
    --level 2000 --from 0.97 --to 1.3)."""
    from hil.bench.runner import simulate
    from hil.bench.suite import build_params, scan_case

    case = scan_case("tip_out", 4, "heavy_60t", 2000.0, "observer")
    modes: list[tuple[int, int, int]] = []  # the model's fd and gb sides, the truck's fd side
    run = simulate(
        case,
        params=build_params(case),
        after_step=lambda _j, ecu, plant: modes.append(
            (ecu.position.mode, ecu.position.gb_mode, plant.truth().fd_mode)
        ),
    )
    # the longest run of cycles with the model in final-drive contact, its mesh open,
    # while the truck's final drive is in its gap
    longest = running = 0
    for fd, gb, truck in modes:
        running = running + 1 if fd != GAP and gb == GAP and truck == GAP else 0
        longest = max(longest, running)
    assert longest <= 8
    rms, delay = observer_errors(run)
    assert rms <= 0.08
    # (1.2 cycles on the mean: two of its later coast contacts are flagged a sample
    # late, the model's pinion 0.3 mrad short of the flank at the first; 0.9 before a
    # break-away whose slip never opens was locked from its cycle's start)
    assert delay <= 1.5


def test_a_break_away_whose_slip_never_opens_is_locked_from_the_cycle_start() -> None:
    """Gear 9 tip-out at 40 t from 1000 Nm (bench/gear_scan.py's): the model's clutch
    breaks away on its torque while the truck's micro-slips 0.1-0.4 rad/s, within the
    speeds' noise, and sticks again at the next sample. The model's slip starts the cycle
    at zero and its prediction on the capacity leaves it against the side it broke away
    on: the clutch held, and the model is locked at the first sample the truck is, the
    crossing within 2 % of the gap. Left slipping (the lock-up test wanted a slip that
    started on its side), it ran two more cycles on the capacity, its shafts 0.5 kN·m
    ahead, and opened the gap late: 8.4 % of the gap."""
    from plant_sim.model import STICK

    run, sides = _clutch_sides("tip_out", 9, "default_40t", 1000.0)
    step = int(np.argmax(run.ecu["ecu_phase"] != 0))  # the crossing's first cycle
    slipped = next(j for j in range(step, len(sides)) if sides[j][1] != STICK)
    stuck = next(j for j in range(slipped, len(sides)) if sides[j][1] == STICK)
    assert all(model == 0 for model, _truck in sides[stuck : stuck + 5])
    rms, delay = observer_errors(run)
    assert rms <= 0.02
    assert delay <= 1.0
