"""bench/trace_case.py: the per-cycle table of the ECU's beliefs against the truck, and the
closed loop's probe it reads them through."""

from __future__ import annotations

import csv
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from hil.bench.runner import simulate
from hil.bench.suite import build_params, scan_case


def test_the_probe_reads_without_changing_the_run() -> None:
    """A run probed every cycle (what the tool reads: the position observer's properties,
    its state and the plant's truth) is bit-identical to the run without the probe."""
    case = scan_case("tip_out", 10, "default_40t", 1500.0, "observer")
    plain = simulate(case, params=build_params(case))
    seen: list[int] = []

    def probe(cycle: int, ecu: object, plant: object) -> None:
        pos = ecu.position  # type: ignore[attr-defined]
        _ = (pos.shaft_torque_nm, pos.clutch_side, pos.gb_position_rad, pos.position_rad)
        _ = plant.truth()  # type: ignore[attr-defined]
        seen.append(cycle)

    probed = simulate(case, params=build_params(case), after_step=probe)
    assert seen == list(range(len(plain.ecu["ecu_t_s"])))
    for name, values in plain.ecu.items():
        assert np.array_equal(values, probed.ecu[name], equal_nan=True), name
    assert np.array_equal(plain.trace.data, probed.trace.data)


def test_the_table_follows_a_gear_10_tip_out(
    bench_script: Callable[[str], ModuleType], tmp_path: Path
) -> None:
    """One row per ECU cycle; before the lift-off the ECU and the truck agree (drive
    contact, the shaft torque within 2 %); the ECU's final drive leaves the drive flank at
    the truck's opening sample and meets the coast flank within a cycle of the truck; the
    CSV holds every cycle with the named columns."""
    tc = bench_script("trace_case")
    tr = tc.trace(10, "default_40t", "tip_out", 1500.0, "observer")
    t = np.array([r.t_s for r in tr.rows])
    assert len(tr.rows) == 401  # 4 s at 10 ms, both ends
    assert np.allclose(np.diff(t), 0.01)
    before = [r for r in tr.rows if 0.5 <= r.t_s < tr.step_s]
    assert before and all(r.fd_est == r.fd_true == 1 and r.clutch_est == 0 for r in before)
    assert all(
        abs(r.shaft_torque_est_nm - r.shaft_torque_true_nm) <= 0.02 * r.shaft_torque_true_nm
        for r in before
    )
    after = [r for r in tr.rows if r.t_s >= tr.step_s]
    opened = next(i for i, r in enumerate(after) if r.fd_true == 0)
    assert after[opened].fd_est == 0
    assert "fd opens" in after[opened].events.split("; ")  # the row says what switched
    assert all(r.events == "" for r in before)  # a steady drive is a quiet cycle
    coast = next(i for i, r in enumerate(after) if r.fd_true == -1)
    ecu_coast = next(i for i, r in enumerate(after) if r.fd_est == -1)
    assert abs(ecu_coast - coast) <= 1
    lines = tc.format_rows(tr, 0.0, 0.1)
    assert lines[0].split()[:2] == ["t", "s"] and len(lines) == 1 + 10
    path = tmp_path / "trace.csv"
    tc.write_csv(tr, str(path))
    with path.open(encoding="utf-8") as f:
        table = list(csv.DictReader(f))
    assert len(table) == len(tr.rows)
    last = tr.rows[-1].shaft_torque_true_nm
    assert float(table[-1]["shaft_torque_true_nm"]) == pytest.approx(last)


def test_the_events_column_names_the_double_impact_located_in_one_cycle(
    bench_script: Callable[[str], ModuleType],
) -> None:
    """The gear 2 tip-out at 40 t from 1500 Nm: in the cycle the truck's final drive hits
    its coast flank and its gearbox mesh crosses and hits too, the row names, in order, the
    final drive's contact, the mesh's opening and its impact located inside that cycle
    (docs/observer-model.md, "Known limits"); the table prints them after the columns."""
    tc = bench_script("trace_case")
    tr = tc.trace(2, "default_40t", "tip_out", 1500.0, "observer")
    after = [r for r in tr.rows if r.t_s >= tr.step_s]
    hit = next(r for r in after if r.fd_true == -1)
    assert hit.gb_true == -1 and hit.gb_est == -1 and hit.fd_est == -1
    events = hit.events.split("; ")
    assert events[0].startswith("fd contact -")
    assert events.index("gb opens") < events.index(
        "gb impact - located at 0.75 (after its opening)"
    )
    t = hit.t_s - tr.step_s
    (line,) = tc.format_rows(tr, t, t)[1:]
    assert line.endswith("  " + hit.events)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--gear", "15"], "--gear must be within 1-14 for truck 'default_40t', got 15"),
        (["--kind", "launch"], "--kind must be one of tip_in, tip_out, got 'launch'"),
        (["--controller", "pid"], "--controller must be one of observer, baseline, oracle"),
        (["--from", "0.3", "--to", "0.1"], "--from must not be after --to, got 0.3 > 0.1"),
        (["--truck", "no_such_truck"], "no_such_truck"),
        (["--case", "gears/no such situation/observer"], "no bench-suite case"),
        # NaN reached the run: "cannot convert float NaN to integer", naming nothing
        (["--level", "nan"], "--level must be within (0, 3000] Nm, got nan"),
        (["--level", "-5"], "--level must be within (0, 3000] Nm, got -5"),
    ],
)
def test_bad_arguments_are_one_line_errors(
    bench_script: Callable[[str], ModuleType],
    capsys: pytest.CaptureFixture[str],
    args: list[str],
    message: str,
) -> None:
    rc = bench_script("trace_case").main(args)
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("trace_case: ") and message in err and err.count("\n") == 1
