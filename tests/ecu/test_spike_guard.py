"""The spike guard (ecu.spike_guard): one speed sample the position observer would act on
alone in a crossing is held for its cycle, and the next sample decides whether it was a
sensor's glitch or the truck's."""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import replace
from types import SimpleNamespace
from typing import cast

import numpy as np
import pytest

from ecu import spike_guard
from ecu.core import Ecu
from ecu.params import ConfigError, EcuParams, load_params, params_from_dict
from ecu.position_observer import GAP, BacklashPositionObserver
from ecu.signals import EcuInputs
from hil.bench.runner import simulate
from hil.bench.sample_faults import RMS_MARGIN
from hil.bench.suite import scan_case
from hil.closed_loop import ClosedLoopRun, acceptance_case, run_closed_loop
from hil.metrics import observer_errors
from plant_sim.plant import Plant

PARAMS = load_params()
GUARD_OFF = replace(PARAMS, position_observer=replace(PARAMS.position_observer, spike_guard=False))
#: the ECU channels a user reads: the request, the position and its contact flag, the
#: half-gap estimate (the size observer's) and the validity flags
OUTPUTS = (
    "ecu_request_nm",
    "ecu_position_rad",
    "ecu_contact_side",
    "ecu_half_gap_estimate_rad",
    "ecu_position_valid",
    "ecu_size_valid",
)


def _same_outputs(a: ClosedLoopRun, b: ClosedLoopRun) -> list[str]:
    """The channels of :data:`OUTPUTS` in which two runs differ at all."""
    return [ch for ch in OUTPUTS if not np.array_equal(a.ecu[ch], b.ecu[ch], equal_nan=True)]


def _spike(field: str, rad_s: float, at: int) -> Callable[[int, EcuInputs], EcuInputs]:
    def fault(cycle: int, inputs: EcuInputs) -> EcuInputs:
        if cycle != at:
            return inputs
        return replace(inputs, **{field: getattr(inputs, field) + rad_s})

    return fault


def _run(
    label: str,
    params: EcuParams,
    fault: Callable[[int, EcuInputs], EcuInputs] | None,
    each_cycle: Callable[[int, Ecu], None] | None = None,
) -> tuple[ClosedLoopRun, Ecu]:
    """The acceptance case in closed loop and its ECU; ``each_cycle(cycle, ecu)`` after
    every ECU step."""
    case = acceptance_case(label)
    seen: list[Ecu] = []

    def after_step(cycle: int, ecu: Ecu, plant: Plant) -> None:
        if not seen:
            seen.append(ecu)
        if each_cycle is not None:
            each_cycle(cycle, ecu)

    run = run_closed_loop(
        case.scenario,
        "observer",
        params=params,
        truck=case.truck,
        fault=fault,
        after_step=after_step,
    )
    return run, seen[0]


@pytest.mark.parametrize(
    ("label", "field", "rad_s", "rms_off"),
    [
        # the sweep's worst: in the gap of both meshes, the output side a free inertia
        ("tip_in g10 40t", "output_shaft_speed_rad_s", 3.0, 0.45),
        # the same low: taken, it closes the gearbox mesh on its far flank and the final
        # drive back on the flank it opened from, in the same cycle
        ("tip_in g10 40t", "output_shaft_speed_rad_s", -3.0, 0.15),
        # an engine sample that unlocks the model's clutch in a tip-out's unloading
        ("tip_out g10 40t", "engine_speed_rad_s", 5.0, 0.10),
        # an output-shaft sample that unlocks it in a gear 4 tip-in's unloading
        ("tip_in g4 40t", "output_shaft_speed_rad_s", 3.0, 0.15),
    ],
)
def test_a_one_cycle_spike_in_a_crossing_is_held_and_stays_out(
    label: str, field: str, rad_s: float, rms_off: float
) -> None:
    """bench/spike_faults.py's spikes at cycle 104 or 106 (the demand steps at 100): with
    the guard the crossing reads as the clean run does (within the sweep's 5-point
    margin), the sample held once and not taken back; without it the same spike costs
    ``rms_off`` of the gap or more."""
    at = 106 if label == "tip_in g4 40t" else 104
    clean, _ = _run(label, PARAMS, None)
    rms_clean, _ = observer_errors(clean)
    guarded, ecu = _run(label, PARAMS, _spike(field, rad_s, at))
    rms, delay = observer_errors(guarded)
    assert rms <= rms_clean + RMS_MARGIN and delay <= 1.0
    assert ecu.spike_guard.holds == 1 and ecu.spike_guard.reinstated == 0
    unguarded, ecu_off = _run(label, GUARD_OFF, _spike(field, rad_s, at))
    assert observer_errors(unguarded)[0] >= rms_off
    assert ecu_off.spike_guard.copies == 0


def _observer(
    fd: int, gb: int, fd_from: int = -1, gb_from: int = -1, sigmas: float = 0.0
) -> BacklashPositionObserver:
    """A stand-in for what :meth:`spike_guard.SpikeGuard.triggered` reads of an observer:
    its meshes' sides, the flanks their gaps opened from and its output-shaft innovation
    (``sigmas`` of a unit variance)."""
    stub = SimpleNamespace(
        mode=fd,
        gb_mode=gb,
        fd_opened_from=fd_from,
        gb_opened_from=gb_from,
        unconfirmed_one_sample_unlock=False,
        output_innovation=(sigmas, 1.0),
    )
    return cast(BacklashPositionObserver, stub)


@pytest.mark.parametrize(
    ("fd", "gb", "held"),
    [
        (1, 1, False),  # both meshes closed on the far flank: an impact is due there
        (1, GAP, False),  # the final drive did
        (GAP, 1, False),  # the gearbox mesh did, the final drive still in its gap
        (-1, 1, True),  # ... and the final drive closed back on its near flank: a spike
        (-1, -1, True),  # both closed back: no far flank closed
        (GAP, GAP, True),
    ],
    ids=["both far", "fd far", "gb far", "gb far, fd near", "both near", "no closing"],
)
def test_the_far_flank_exemption(fd: int, gb: int, held: bool) -> None:
    """Both meshes in their gaps, opened from the coast flank (a tip-in), and an
    output-shaft innovation beyond INNOVATION_SIGMAS: held unless the step closed a mesh
    on the crossing's far flank, and the gearbox's far flank counts only when the final
    drive did not close back on the flank it opened from in the same cycle. Under the
    bound nothing is held, whatever the meshes did."""
    before = _observer(GAP, GAP)
    big = spike_guard.INNOVATION_SIGMAS + 1.0
    after = _observer(fd, gb, sigmas=-big)
    assert spike_guard.SpikeGuard.triggered(before, after) is held
    small = _observer(fd, gb, sigmas=-(spike_guard.INNOVATION_SIGMAS - 1.0))
    assert spike_guard.SpikeGuard.triggered(before, small) is False


def test_a_real_departure_is_taken_back_the_next_cycle() -> None:
    """The clean gear 10 tip-out at 15 t: one output-shaft sample in its unloading is far
    enough off the model to be held, and the next sample shows the departure again, so
    the ECU goes back to the observer that took it. Its requests are those of the ECU
    without the guard, bit for bit, and so is the size observer's half-gap estimate: its
    odometry takes the held cycle's terms of the observer taken back, not the held
    copy's (dropped, the estimate moves 8 mrad at the next contact)."""
    guarded, ecu = _run("tip_out g10 15t", PARAMS, None)
    assert ecu.spike_guard.holds == 1 and ecu.spike_guard.reinstated == 1
    unguarded, _ = _run("tip_out g10 15t", GUARD_OFF, None)
    for channel in (
        "ecu_request_nm",
        "ecu_position_rad",
        "ecu_half_gap_rad",
        "ecu_half_gap_estimate_rad",
    ):
        assert np.array_equal(guarded.ecu[channel], unguarded.ecu[channel], equal_nan=True)


def test_the_guard_is_deterministic() -> None:
    fault = _spike("output_shaft_speed_rad_s", 3.0, 104)
    a, _ = _run("tip_in g10 40t", PARAMS, fault)
    b, _ = _run("tip_in g10 40t", PARAMS, fault)
    assert np.array_equal(a.ecu["ecu_position_rad"], b.ecu["ecu_position_rad"], equal_nan=True)


def test_the_guard_reads_the_observer_step_arguments_it_means() -> None:
    """The guard reads and holds samples by their place in the observer's step
    arguments: each place must still be the parameter it stands for."""
    names = list(inspect.signature(BacklashPositionObserver.step).parameters)[1:]
    places = {
        "w1": spike_guard._W1,
        "w1_var": spike_guard._W1_VAR,
        "engine_speed_rad_s": spike_guard._W_E,
        "gear_ratio": spike_guard._GEAR,
        "engine_fresh": spike_guard._ENGINE_FRESH,
        "w1_fresh": spike_guard._W1_FRESH,
    }
    assert {name: names[i] for name, i in places.items()} == {n: n for n in places}


def test_the_guard_must_be_a_boolean() -> None:
    table = {"position_observer": {"spike_guard": "yes"}}
    with pytest.raises(ConfigError, match="spike_guard"):
        params_from_dict(table)


@pytest.mark.parametrize(
    ("kind", "gear", "truck", "level_nm", "mesh"),
    [
        # the final drive closes on the far flank with the output shaft 34σ off the model
        ("tip_out", 9, "heavy_60t", 1500.0, "fd"),
        # the gearbox mesh does, 26σ off
        ("tip_out", 2, "default_40t", 1000.0, "gb"),
    ],
)
def test_a_real_impact_on_the_far_flank_is_not_held(
    kind: str, gear: int, truck: str, level_nm: float, mesh: str
) -> None:
    """A clean gear scan tip-out (bench/gear_scan.py) whose impact on the crossing's far
    flank reads beyond INNOVATION_SIGMAS on the output shaft, in the cycle the observer
    closes that mesh there: an impact is due there, so the guard lets the sample through
    and the run is the guard-off run's bit for bit (contact flagged, position and
    half-gap estimate on the same cycles). Held instead (the exemption dropped, or tested
    on the flank the gap opened from), the final drive's case sets aside its impact and
    moves the half-gap estimate 5 mrad, the gearbox's flags its contact a cycle off."""
    case = scan_case(kind, gear, truck, level_nm, "observer")
    seen: list[Ecu] = []
    far_closings: list[int] = []
    last: list[tuple[int, int, int, int]] = []

    def probe(cycle: int, ecu: Ecu, plant: Plant) -> None:
        if not seen:
            seen.append(ecu)
        pos = ecu.position
        now = (pos.mode, pos.gb_mode, pos.fd_opened_from, pos.gb_opened_from)
        if last:
            fd, gb, fd_from, gb_from = last[0]
            closed = (
                fd == GAP and pos.mode == -fd_from
                if mesh == "fd"
                else gb == GAP and pos.gb_mode == -gb_from
            )
            y, var = pos.output_innovation
            if closed and abs(y) > spike_guard.INNOVATION_SIGMAS * np.sqrt(var):
                far_closings.append(cycle)
        last[:] = [now]

    guarded = simulate(case, after_step=probe)
    assert far_closings, "the case no longer closes its far flank beyond the bound"
    assert seen[0].spike_guard.holds == 0
    unguarded = simulate(case, params=GUARD_OFF)
    assert _same_outputs(guarded, unguarded) == []


def test_the_odometry_is_continuous_over_two_take_backs() -> None:
    """The clean gear 7 tip-out at 40 t from 1000 Nm (bench/gear_scan.py): two output-shaft
    samples of its unloading are held and each time the next one shows the departure
    again. Each time the held cycle's odometry terms (the held samples' cycle means, 3-5
    mrad here) are swapped for those of the observer taken back, so the half-gap
    estimate reads as without the guard to a nanoradian; without the swap it is 12 mrad
    off from the next contact on."""
    case = scan_case("tip_out", 7, "default_40t", 1000.0, "observer")
    seen: list[Ecu] = []
    guarded = simulate(
        case, after_step=lambda cycle, ecu, plant: seen.append(ecu) if not seen else None
    )
    guard = seen[0].spike_guard
    assert guard.holds == 2 and guard.reinstated == 2
    unguarded = simulate(case, params=GUARD_OFF)
    for channel in ("ecu_half_gap_estimate_rad", "ecu_position_rad", "ecu_request_nm"):
        assert np.allclose(
            guarded.ecu[channel], unguarded.ecu[channel], rtol=0.0, atol=1e-9, equal_nan=True
        ), channel


def test_an_invalid_observer_is_not_held() -> None:
    """The position observer distrusted the cycle before a +3 rad/s output-shaft spike in
    the gear 10 tip-in's gap (what the ECU does at a crossing timeout's restart: invalid
    until 30 sane updates). A held run of an invalid observer is invalid too, and the
    guard discards it: the ECU goes on with the observer that stepped, so the run is the
    guard-off run's bit for bit (position, contact flag, validity). Kept instead, the ECU
    switches to the held copy mid-recovery: position and contact flag move in the spike's
    cycle and the observer is flagged valid again on other cycles. (On a valid observer
    the same spike is held: the first test.)"""
    fault = _spike("output_shaft_speed_rad_s", 3.0, 104)

    def distrust_before_the_spike(cycle: int, ecu: Ecu) -> None:
        if cycle == 103:
            ecu.position.ekf.distrust()

    def run(params: EcuParams) -> tuple[ClosedLoopRun, Ecu]:
        return _run("tip_in g10 40t", params, fault, distrust_before_the_spike)

    guarded, ecu = run(PARAMS)
    assert not guarded.ecu["ecu_position_valid"][104:110].any()
    assert ecu.spike_guard.holds == 0
    unguarded, _ = run(GUARD_OFF)
    assert _same_outputs(guarded, unguarded) == []


def test_an_engine_spike_held_for_its_unlock_is_not_taken_back_on_the_shaft() -> None:
    """A -5 rad/s engine sample in the gear 4 tip-in's hand-back (cycle 120) unlocks the
    model's clutch on one sample: held, with the output shaft on the model (its
    innovation under 3σ). The next engine sample shows no run-away, so the spike stays
    out. The output shaft's innovation the next cycle says nothing here: half of an
    innovation that was noise is noise too, and without the 3σ condition on the one set
    aside any next sample would read as the departure persisting and take the spike
    back."""
    _, ecu = _run("tip_in g4 40t", PARAMS, _spike("engine_speed_rad_s", -5.0, 120))
    assert ecu.spike_guard.holds == 1 and ecu.spike_guard.reinstated == 0


def test_the_cycle_after_a_hold_copies_nothing() -> None:
    """The guard does not chain: the cycle after a held one is decided on both observers
    and nothing held in it, so its state is not copied either (the copy, a clone of the
    observer there, ~0.2 ms, would be thrown away). The gear 4 tip-in's +3 rad/s
    output-shaft spike in its unloading (cycle 106) is held; the cycle after it passes
    the cheap test on the raw samples but copies nothing. (A copy there would change
    nothing else: it is never stepped, and the next cycle's ``before_step`` forgets it.)"""
    seen: list[tuple[int, int]] = []
    case = acceptance_case("tip_in g4 40t")

    def count(cycle: int, ecu: Ecu, plant: Plant) -> None:
        seen.append((ecu.spike_guard.copies, ecu.spike_guard.holds))

    run_closed_loop(
        case.scenario,
        "observer",
        truck=case.truck,
        fault=_spike("output_shaft_speed_rad_s", 3.0, 106),
        after_step=count,
    )
    held = [k for k in range(1, len(seen)) if seen[k][1] > seen[k - 1][1]]
    assert held == [106]
    assert seen[107][0] == seen[106][0]
