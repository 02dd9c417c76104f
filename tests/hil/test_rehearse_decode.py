"""Reading a rehearsal log back (fast, on the golden log): per-cycle ECU table, comparison."""

from __future__ import annotations

from pathlib import Path

import can
import numpy as np
import pytest

from dbc.codec import E2E_DATA_IDS, e2e_checksum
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
REQUEST_ID = 0x0CEF035A  # ClutchTorqueRequest from the ECU (source address 0x5A)
STATUS_ID = 0x18FF205A  # BacklashEcuStatus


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


def test_comparison_table_gives_the_position_error_in_percent_of_the_gap():
    table = comparison_table(
        {"observer": {"observer": {"position_rms_fraction_of_gap": 0.0088}}, "baseline": {}}
    )
    row = next(line for line in table.splitlines() if line.startswith("position RMS"))
    assert row.split() == ["position", "RMS", "error", "/", "gap", "[%]", "0.88", "-"]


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
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "wrote out/x/ (4061 frames in candump.log)"
    assert lines[1] == "  time to contact 0.058 s, impact 2.88 rad/s, p-p torque 2553 Nm, t90 - s"
    # a --compare run names where it goes, not its work folder (gone once the pair moves)
    _print_result(result, pending=Path("out/demo/observer"))
    line = capsys.readouterr().out.splitlines()[0]
    assert line == "recorded 4061 frames; out/demo/observer/ once both runs finish"


def _like(msg: can.Message, data: bytes, arbitration_id: int | None = None) -> can.Message:
    """A frame on the bus next to ``msg`` (same time stamp), with other content."""
    return can.Message(
        timestamp=msg.timestamp,
        arbitration_id=msg.arbitration_id if arbitration_id is None else arbitration_id,
        is_extended_id=True,
        data=data,
    )


def test_garbled_and_foreign_frames_with_the_ecus_ids_are_refused_not_tabled():
    """Frames with the ECU's IDs that no receiver would take - a bad E2E checksum (raw
    torque 0xFAFF, 16063.75 Nm), the wrong length, a replayed request (repeated alive
    counter), the request ID from another source address - leave the table as the
    clean log's and are counted as refused."""
    clean = read_log(GOLDEN)
    dirty: list[can.Message] = []
    injected = 0
    for msg in clean:
        if msg.arbitration_id == STATUS_ID and injected < 40:
            injected += 1
            last_request = next(m for m in reversed(dirty) if m.arbitration_id == REQUEST_ID)
            payload = bytes(last_request.data[1:2]) + b"\xff\xfa"  # counter, mode; 0xFAFF
            wrong = e2e_checksum(E2E_DATA_IDS["ClutchTorqueRequest"], payload) ^ 0x01
            bad_crc = bytes((wrong,)) + payload
            dirty += [
                _like(last_request, bad_crc),
                _like(last_request, bytes(last_request.data) + b"\x00" * 4),  # 8 bytes, not 4
                _like(msg, bytes(msg.data[:5])),  # a 5-byte status
                _like(last_request, bytes(last_request.data)),  # replayed: same counter
                _like(last_request, bytes(last_request.data), REQUEST_ID & ~0xFF),  # SA 0x00
            ]
        dirty.append(msg)
    want, got = decode_log(clean), decode_log(dirty)
    assert injected == 40
    for name, column in ecu_table(want).items():
        assert np.array_equal(ecu_table(got)[name], column, equal_nan=True), name
    assert got.final_request is not None and want.final_request is not None
    assert str(got.final_request) == str(want.final_request)  # NaN torque in both
    assert want.rejected == {}
    assert got.rejected == {
        "rejected_checksum": 40,
        "rejected_wrong_length": 80,
        "rejected_counter": 40,
    }
    assert got.counts == {**want.counts, "other": want.counts.get("other", 0) + 40}
