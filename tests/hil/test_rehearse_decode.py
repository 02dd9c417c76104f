"""Reading a rehearsal log back (fast, on the golden log): per-cycle ECU table, comparison."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hil.rehearse import (
    ECU_CSV_COLUMNS,
    RehearsalResult,
    _print_result,
    comparison_table,
    decode_log,
    ecu_table,
    read_log,
    write_csv,
)

GOLDEN = Path(__file__).with_name("golden") / "tip_in_coast_observer.log"


def test_golden_log_decodes_to_one_row_per_cycle(tmp_path: Path):
    decoded = decode_log(read_log(GOLDEN))
    assert decoded.counts["SimTick"] == 201
    assert decoded.cycles == list(range(201))
    assert decoded.final_request is not None
    assert decoded.final_request["ClutchTorqueReqMode"] == 0  # the shutdown frame
    table = ecu_table(decoded)
    assert tuple(table) == ECU_CSV_COLUMNS
    assert np.allclose(table["t_s"], np.arange(201) * 0.01)
    # truth rides along from SimTruthBacklash, at the wheel side like the estimates
    assert np.all(np.isfinite(table["true_half_gap_rad"]))
    assert np.nanmax(np.abs(table["position_rad"])) <= np.nanmax(table["half_gap_rad"]) + 1e-5
    text = write_csv(table, tmp_path / "ecu.csv").read_text().splitlines()
    assert text[0].split(",") == list(ECU_CSV_COLUMNS)
    assert len(text) == 202


def test_comparison_table_lists_every_controller_and_dashes_for_missing():
    table = comparison_table(
        {
            "observer": {"control": {"impact_speed_rad_s": 0.5, "t90_s": 0.3}},
            "baseline": {"control": {"impact_speed_rad_s": 2.0}},
        }
    )
    lines = table.splitlines()
    assert "observer" in lines[0] and "baseline" in lines[0]
    t90 = next(line for line in lines if line.startswith("t90"))
    assert "0.3" in t90 and t90.rstrip().endswith("-")


def test_a_run_prints_its_figures_rounded_and_dashes_for_missing(
    capsys: pytest.CaptureFixture[str],
) -> None:
    control = {
        "time_to_contact_s": 0.058,
        "impact_speed_rad_s": 2.878277,
        "post_contact_pp_torque_nm": 2553.149077,
        "t90_s": None,  # the run never reached 90 % of its acceleration
    }
    result = RehearsalResult(Path("out/x"), "virtual", {"control": control}, None, None, 4061)
    _print_result(result)
    line = capsys.readouterr().out.splitlines()[1]
    assert line == "  time to contact 0.058 s, impact 2.88 rad/s, p-p torque 2553 Nm, t90 - s"
