"""Which true contacts the observer's contact delay counts (hil.metrics)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from hil.closed_loop import ClosedLoopRun, run_closed_loop
from hil.metrics import MIN_GAP_DEPTH_FRACTION, contacts, observer_errors
from plant_sim.scenario import load_scenario


@pytest.fixture(scope="module")
def tip_in() -> ClosedLoopRun:
    return run_closed_loop(load_scenario("tip_in_coast"), "observer")


def _with_bounce(run: ClosedLoopRun, t0_s: float, depth_fraction: float) -> ClosedLoopRun:
    """The truth edited: from ``t0_s`` the drive-side teeth part for 30 ms, the position
    reaching ``depth_fraction`` of the whole gap from the flank, then touch again; the
    ECU's outputs are left as they were (it stayed in drive contact)."""
    tr = run.trace
    data = tr.data.copy()
    t = data[:, tr.channels.index("t_s")]
    mode = tr.channels.index("fd_mode")
    pos = tr.channels.index("fd_gap_position_rad")
    half = data[:, tr.channels.index("fd_half_gap_rad")]
    k0 = int(np.searchsorted(t, t0_s))
    k1 = k0 + 30
    assert np.all(data[k0 - 1 : k1 + 1, mode] == 1)  # in drive contact there
    bump = np.sin(np.linspace(0.0, np.pi, k1 - k0))
    data[k0:k1, mode] = 0
    data[k0:k1, pos] = half[k0:k1] * (1.0 - 2.0 * depth_fraction * bump)
    return replace(run, trace=replace(tr, data=data))


def test_a_graze_is_not_a_contact_for_the_delay_but_a_parting_is(tip_in: ClosedLoopRun) -> None:
    """Teeth that unload to zero and touch again without measurably parting (a 60 t gear
    4 tip-out: 0.3 % of the gap in 23 ms) are not a re-contact the observer could flag;
    a bounce that parts them by 10 % of the gap is, and an observer that stayed in
    contact through it has missed that contact."""
    _, delay = observer_errors(tip_in)
    assert delay <= 1.0
    t_end = float(tip_in.trace["t_s"][-1])
    graze = _with_bounce(tip_in, t_end - 1.0, 0.25 * MIN_GAP_DEPTH_FRACTION)
    assert len(contacts(graze)) == len(contacts(tip_in)) + 1  # a contact all the same
    assert observer_errors(graze)[1] == delay
    parted = _with_bounce(tip_in, t_end - 1.0, 0.10)
    assert observer_errors(parted)[1] == np.inf


def test_a_flag_exactly_one_cycle_after_a_contact_is_within_one_cycle(
    tip_in: ClosedLoopRun,
) -> None:
    """A true contact on an ECU cycle boundary (1.080 s) flagged at the next cycle (1.090 s)
    is one cycle late, which is within one cycle; in floats 0.01 / 0.01 came out as
    1.0000000000000009 and the bench's gear 7 and 13 tip-ins read as misses."""
    tr = tip_in.trace
    data = tr.data.copy()
    t = data[:, tr.channels.index("t_s")]
    mode, pos = tr.channels.index("fd_mode"), tr.channels.index("fd_gap_position_rad")
    half = data[:, tr.channels.index("fd_half_gap_rad")]
    k_open, k_contact = int(np.searchsorted(t, 1.0)), int(np.searchsorted(t, 1.08 - 1e-9))
    data[:k_open, mode], data[:k_open, pos] = -1, -half[:k_open]
    gap = slice(k_open, k_contact)
    data[gap, mode] = 0
    data[gap, pos] = half[gap] * np.linspace(-1.0, 1.0, k_contact - k_open, endpoint=False)
    data[k_contact:, mode], data[k_contact:, pos] = 1, half[k_contact:]
    e = dict(tip_in.ecu)
    t_e = e["ecu_t_s"]
    side = np.where(t_e < 1.0 - 1e-9, -1.0, 0.0)
    side[t_e > 1.09 - 1e-9] = 1.0
    e["ecu_contact_side"] = side
    run = replace(tip_in, trace=replace(tr, data=data), ecu=e)
    assert float(t_e[int(np.argmax(side > 0))]) - 1.08 > tip_in.ecu_period_s  # in floats
    assert observer_errors(run)[1] == 1.0
