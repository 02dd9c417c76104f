"""The model bank (ecu.model_bank): its state copy, its windows, its configuration, and
in closed loop what it buys on a cold ECU's stiffness or inertia error."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ecu.core import Ecu
from ecu.model import adapted_driveline
from ecu.model_bank import FILTER_ATTRIBUTES, clone, copy_into
from ecu.params import ConfigError, EcuParams, load_params, params_from_dict
from ecu.position_observer import GAP
from ecu.signals import EcuInputs
from hil.closed_loop import (
    acceptance_case,
    ecu_inputs_from,
    mismatched_ecu,
    run_closed_loop,
)
from hil.metrics import observer_errors

PARAMS = load_params()


def _bank_on(params: EcuParams, **changes: object) -> EcuParams:
    po = replace(params.position_observer, model_bank=True, **changes)
    return replace(params, position_observer=po)


@pytest.fixture(scope="module")
def tip_out_inputs() -> list[EcuInputs]:
    """ECU inputs of the gear 10 tip-out at 40 t in closed loop (bank off), recorded once."""
    case = acceptance_case("tip_out g10 40t")
    ecu = Ecu(PARAMS)
    plant = case.scenario.build_plant(case.truck)
    out: list[EcuInputs] = []
    req = PARAMS.driveline.max_clutch_torque_nm
    for k in range(round(1.6 / plant.dt_s)):
        if k % 10 == 0:
            i = ecu_inputs_from(plant, plant.truck.vehicle.mass_kg)
            out.append(i)
            req = ecu.step(i, k // 10).clutch_request_nm
        case.scenario.apply(plant)
        plant.step(req)
    return out


def _observer_after(inputs: list[EcuInputs], cycles: int) -> tuple[Ecu, list[tuple]]:
    """An ECU after ``cycles`` of ``inputs``, and the position observer's step arguments
    of the cycles after it (captured from the ECU's own calls, the ECU then rewound)."""
    ecu = Ecu(PARAMS)
    for j, i in enumerate(inputs[:cycles]):
        ecu.step(i, j)
    snapshot = clone(ecu.position)
    calls: list[tuple] = []
    step = ecu.position.step

    def capture(*args: object) -> None:
        calls.append(args)
        step(*args)

    ecu.position.step = capture  # type: ignore[method-assign]
    for j, i in enumerate(inputs[cycles:], start=cycles):
        ecu.step(i, j)
    ecu.position = snapshot
    return ecu, calls


def test_a_state_copy_runs_exactly_as_a_clone(tip_out_inputs: list[EcuInputs]) -> None:
    """The bank fills its members by copying state into them (no allocation of a new
    observer): a member filled that way must then run bit for bit as a deep copy of the
    observer would, through the unloading and the gap."""
    ecu, calls = _observer_after(tip_out_inputs, 90)
    src = ecu.position
    a = clone(src)
    b = clone(src)
    # b: a member that has run elsewhere before (another state, its buffers dirty)
    for args in calls[:30]:
        b.step(*args)
    copy_into(b, src)
    b.adopt_model(src.model, src.compliance_scale)
    assert b.mode == a.mode and b.locked == a.locked
    modes = set()
    for args in calls:
        a.step(*args)
        b.step(*args)
        modes.add(a.mode)
        assert np.array_equal(a.ekf.kf.x, b.ekf.kf.x)
        assert np.array_equal(a.ekf.kf.P, b.ekf.kf.P)
        assert (a.mode, a.gb_mode, a.locked) == (b.mode, b.gb_mode, b.locked)
        assert a.relative_angle_increment_rad == b.relative_angle_increment_rad
    assert GAP in modes  # the copy was exercised through a crossing


def test_a_state_copy_knows_every_attribute_of_the_filter(
    tip_out_inputs: list[EcuInputs],
) -> None:
    """The filter's state is copied by the names a fresh filter has (reading ``vars()`` of
    the running filter would slow every later step): a run through a crossing must not
    have added one."""
    ecu, _ = _observer_after(tip_out_inputs, 120)
    assert set(vars(ecu.position.ekf)) == set(FILTER_ATTRIBUTES)


def test_a_state_copy_keeps_its_own_events(tip_out_inputs: list[EcuInputs]) -> None:
    """What the switching logic did is each observer's own: a member stepped after the
    observer it was copied from must not clear or rewrite that observer's events (the
    trace tool's events column of the observer the ECU runs)."""
    ecu, calls = _observer_after(tip_out_inputs, 90)
    src = ecu.position
    dst = clone(src)
    copy_into(dst, src)
    # a member on shafts 10 % stiffer: its switching differs from the original's
    dst.adopt_model(adapted_driveline(PARAMS.driveline, PARAMS.period_s, 1 / 1.1, 1.0), 1 / 1.1)
    differed = False
    for args in calls:
        src.step(*args)
        mine = src.events
        dst.step(*args)
        assert src.events == mine
        differed |= dst.events != mine
    assert differed  # the member did log other events in some cycle


def test_a_state_copy_never_writes_into_the_models_matrices(
    tip_out_inputs: list[EcuInputs],
) -> None:
    """filterpy's F, B and Q are references to the model's cached matrices: a state copy
    must replace, not overwrite, what the destination's references point at."""
    ecu, calls = _observer_after(tip_out_inputs, 90)
    src = ecu.position
    dst = clone(src)
    model = adapted_driveline(PARAMS.driveline, PARAMS.period_s, 1 / 1.1, 1.0)
    dst.adopt_model(model, 1 / 1.1)
    for args in calls[:3]:
        dst.step(*args)
    before = [m.copy() for m in (dst.ekf.kf.F, dst.ekf.kf.B)]
    f_ref, b_ref = dst.ekf.kf.F, dst.ekf.kf.B
    copy_into(dst, src)
    assert np.array_equal(f_ref, before[0]) and np.array_equal(b_ref, before[1])
    assert not np.array_equal(f_ref, src.ekf.kf.F)  # (the two models' matrices differ)


def test_off_by_default_and_then_the_ecu_is_the_single_observer(
    tip_out_inputs: list[EcuInputs],
) -> None:
    assert not PARAMS.position_observer.model_bank
    ecu = Ecu(PARAMS)
    first = ecu.position
    for j, i in enumerate(tip_out_inputs):
        ecu.step(i, j)
        assert not ecu.bank.open
    assert ecu.position is first and ecu.bank.windows == 0


def test_a_window_opens_on_the_unloading_and_closes_at_the_opening(
    tip_out_inputs: list[EcuInputs],
) -> None:
    """Settled in locked contact first (the pool is cloned then, one member a cycle),
    the window opens when the shafts start to unwind before the gap, holds the observer
    and one member per factor pair, and closes when the run observer leaves contact;
    the members go back to the pool and are reused, never cloned again."""
    ecu = Ecu(_bank_on(PARAMS))
    opened_at = closed_at = None
    sizes = set()
    for j, i in enumerate(tip_out_inputs):
        was = ecu.bank.open
        ecu.step(i, j)
        if ecu.bank.open:
            sizes.add(len(ecu.bank.members))
            assert ecu.bank.members[0].mode != GAP
        if ecu.bank.open and not was and opened_at is None:
            opened_at = j
        if was and not ecu.bank.open and closed_at is None:
            closed_at = j
    assert opened_at is not None and closed_at is not None
    assert sizes == {5}
    n_demand = next(
        j for j, i in enumerate(tip_out_inputs) if i.demand_torque_nm < 0.0
    )  # the tip-out's demand step
    assert n_demand <= opened_at < closed_at <= n_demand + 30
    assert ecu.bank.windows >= 1
    pool = set(map(id, ecu.bank._pool)) | {id(ecu.position)}
    assert len(pool) == 5  # the observer and four members, for every later window


@pytest.mark.parametrize(
    ("what", "scale"),
    [("stiffness", 0.9), ("stiffness", 1.1), ("inertia", 1.1), ("inertia", 0.9)],
)
def test_the_bank_takes_the_cold_model_error_out_of_the_gear_10_tip_out(
    what: str, scale: float
) -> None:
    """Gear 10 tip-out, 40 t, a cold ECU whose shafts or gap-side inertias are 10 % off:
    alone the observer is 21-23 % of the gap off on the stiffness error; the bank picks
    the member whose speeds fit the unloading (measured 2.4-3.3 %). On the inertia error
    (0.6-0.9 % alone) a bank on the stiffness alone picked a wrong stiffness (22-23 %):
    with inertia members it is 0.1-0.2 %."""
    case = acceptance_case("tip_out g10 40t")
    params = mismatched_ecu(PARAMS, **{what: scale})
    alone, _ = observer_errors(
        run_closed_loop(case.scenario, "observer", params=params, truck=case.truck)
    )
    run = run_closed_loop(case.scenario, "observer", params=_bank_on(params), truck=case.truck)
    rms, delay = observer_errors(run)
    assert rms <= 0.05
    assert delay <= 1.0
    if what == "stiffness":
        assert alone >= 0.15  # what the bank is for
    # stiffness only: the confusion the inertia members are there for
    k_only = _bank_on(
        params, model_bank_stiffness_factors=(1.1, 0.9), model_bank_inertia_factors=(1.0, 1.0)
    )
    if what == "inertia" and scale == 1.1:
        wrong, _ = observer_errors(
            run_closed_loop(case.scenario, "observer", params=k_only, truck=case.truck)
        )
        assert wrong >= 0.15


def test_the_bank_is_deterministic(tip_out_inputs: list[EcuInputs]) -> None:
    params = _bank_on(mismatched_ecu(PARAMS, stiffness=0.9))
    ea, eb = Ecu(params), Ecu(params)
    a = [ea.step(i, j) for j, i in enumerate(tip_out_inputs)]
    b = [eb.step(i, j) for j, i in enumerate(tip_out_inputs)]
    assert a == b
    assert ea.bank.windows >= 1 and ea.bank.switches >= 1  # the bank ran and chose


def test_a_restart_inside_a_window_keeps_the_selected_member_out_of_the_pool(
    tip_out_inputs: list[EcuInputs],
) -> None:
    """An observer restart closes an open window where it stands; the observer the ECU
    runs then may be a member selected inside it: it must not go back into the pool (the
    next window would copy it into itself and run one member short)."""
    ecu = Ecu(_bank_on(mismatched_ecu(PARAMS, stiffness=0.9)))
    for j, i in enumerate(tip_out_inputs):
        ecu.step(i, j)
        bank = ecu.bank
        if bank.open and ecu.position is not bank.members[0]:
            break  # a member other than the original is running
    else:
        pytest.fail("no window selected another member")
    running = ecu.position
    bank.close(running)
    assert not bank.open
    assert running not in bank._pool
    assert len(bank._pool) == 4 and len({id(m) for m in bank._pool}) == 4


def test_an_adoption_recentres_the_grid(tip_out_inputs: list[EcuInputs]) -> None:
    """After a window ran on a member, the ECU adopting a learned λ or J_e puts the
    observer it runs at the grid's centre, around the adopted values."""
    ecu = Ecu(_bank_on(mismatched_ecu(PARAMS, stiffness=0.9)))
    for j, i in enumerate(tip_out_inputs):
        ecu.step(i, j)
    bank = ecu.bank
    assert bank._at != 0  # the bank chose a member other than the original's model
    ecu._adapt_compliance(1.05, 0.001)
    assert bank._anchor == (1.05, 1.0) and bank._at == 0
    assert ecu.position.compliance_scale == 1.05
    bank._at = 3
    ecu._adapt_inertia(0.95, 0.001)
    assert bank._anchor == (1.05, 0.95) and bank._at == 0
    # the grid: the anchor, then λ / k-factor and J x inertia factor per member
    assert bank._grid == ((1.0, 1.0), (1 / 1.1, 1.0), (1 / 0.9, 1.0), (1.0, 1.1), (1.0, 0.9))


@pytest.mark.parametrize(
    ("table", "message"),
    [
        (
            {"model_bank_stiffness_factors": [1.1, 0.9], "model_bank_inertia_factors": [1.0]},
            "as long as each other",
        ),
        (
            {"model_bank_stiffness_factors": [1.0], "model_bank_inertia_factors": [1.0]},
            "differ from the observer",
        ),
        (
            {"model_bank_stiffness_factors": [1.1, 1.1], "model_bank_inertia_factors": [1, 1]},
            "from each other",
        ),
        (
            {"model_bank_stiffness_factors": [3.0], "model_bank_inertia_factors": [1.0]},
            "within [0.5, 2.0]",
        ),
        ({"model_bank_forgetting": 1.0}, "model_bank_forgetting must be in (0, 1)"),
        ({"model_bank_prior_nis": -1.0}, "model_bank_prior_nis must be a finite number >= 0"),
        ({"model_bank": 1}, "model_bank must be true or false"),
    ],
)
def test_a_bad_bank_configuration_is_a_one_line_error(table: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=r".*") as err:
        params_from_dict({"position_observer": table}, "ecu.toml")
    assert message in str(err.value)
    assert "\n" not in str(err.value)
