"""bench/coast_micro_slip.py: the study docs/ecu.md ("Why the cut target is out of reach")
quotes for a clutch held in micro-slip while coasting."""

from __future__ import annotations

from collections.abc import Callable
from types import ModuleType

import numpy as np
import pytest

from hil.closed_loop import ClosedLoopRun, acceptance_cases, run_closed_loop
from hil.metrics import manoeuvre_metrics

G13_TIP_IN = next(
    i for i, c in enumerate(acceptance_cases(quick=True)) if c.label == "tip_in g13 40t"
)


def _coast_slip(run: ClosedLoopRun) -> float:
    """The truck's clutch slip (engine minus input shaft, rad/s), mean over the 0.2 s of
    coasting before the tip-in at 1 s."""
    tr = run.trace
    t = tr["t_s"]
    before = (t >= 0.8) & (t < 1.0)
    return float(np.mean((tr["engine_speed_rad_s"] - tr["input_shaft_speed_rad_s"])[before]))


@pytest.mark.slow
def test_no_slip_is_the_shipped_controller_and_a_slip_is_held_while_coasting(
    bench_script: Callable[[str], ModuleType],
) -> None:
    """S = 0 runs the shipped observer controller bit for bit; S = 6 holds the engine about
    6 rad/s below the input shaft while coasting (measured -6.0) and lifts the gear 13
    tip-in's cut (measured 28 -> 44 %)."""
    mod = bench_script("coast_micro_slip")
    case = acceptance_cases(quick=True)[G13_TIP_IN]
    shipped = run_closed_loop(case.scenario, "observer", truck=case.truck)
    same = mod.study_run((0.0, 150.0), G13_TIP_IN)
    assert np.array_equal(same.trace.data, shipped.trace.data)
    assert abs(_coast_slip(shipped)) < 0.05
    held = mod.study_run((-6.0, 150.0), G13_TIP_IN)
    assert _coast_slip(held) == pytest.approx(-6.0, abs=1.0)
    base = manoeuvre_metrics(mod.study_run(None, G13_TIP_IN)).pp_torque_nm
    cut_shipped = 1.0 - manoeuvre_metrics(shipped).pp_torque_nm / base
    cut_held = 1.0 - manoeuvre_metrics(held).pp_torque_nm / base
    assert cut_held > cut_shipped + 0.10


def test_a_malformed_configuration_is_a_one_line_error(
    bench_script: Callable[[str], ModuleType],
) -> None:
    mod = bench_script("coast_micro_slip")
    assert mod.parse_config("6,60") == (-6.0, 60.0)
    assert mod.parse_config("0,150") == (0.0, 150.0)
    with pytest.raises(ValueError, match=r"a configuration is SLIP_RAD_S,CAP_NM, got '6'"):
        mod.parse_config("6")
    with pytest.raises(ValueError, match=r"cap within \[30, 150\] Nm, got '6,10'"):
        mod.parse_config("6,10")
    with pytest.raises(ValueError, match=r"slip must be >= 0 rad/s"):
        mod.parse_config("-3,150")
