"""hil rerun: the ECU run again offline on a log without SimTicks (a truck's recording, a
real-time rehearsal), on the recorded ECU's step instants or on the log's own clock."""

from __future__ import annotations

import json
from pathlib import Path

import can
import numpy as np
import pytest

from dbc.candump import read_log
from dbc.codec import J1939_ID_MASK, load_database
from ecu.shell import is_sim_tick, parse_sim_tick
from hil.cli import main
from hil.rerun import (
    INPUT_COLUMNS,
    RECORDED_COLUMNS,
    STEPS_LOG_CLOCK,
    STEPS_RECORDED_ECU,
    STEPS_SIM_TICKS,
    SUMMARY_KEYS,
    rerun_messages,
)

GOLDEN = Path(__file__).with_name("golden") / "tip_in_coast_observer.log"
_DB = load_database()
_ECU_KEYS = {
    _DB.message(n).frame_id & J1939_ID_MASK for n in ("ClutchTorqueRequest", "BacklashEcuStatus")
}
PERIOD_S = 0.01


def _is_ecu(msg: can.Message) -> bool:
    return msg.is_extended_id and msg.arbitration_id & J1939_ID_MASK in _ECU_KEYS


def _as_real_time(messages: list[can.Message], *, ecu: bool = True) -> list[can.Message]:
    """The golden lockstep log as a real-time recording would hold it: no SimTicks, each
    cycle's sensor frames 2 ms before its deadline (20 µs apart), the ECU's answers 0.3 ms
    after it (without them with ``ecu=False``: a truck's log with the ECU off)."""
    out: list[can.Message] = []
    cycle, j = 0, 0
    for msg in messages:
        if is_sim_tick(msg):
            tick = parse_sim_tick(msg)
            assert tick is not None
            cycle, j = tick.cycle + 1, 0
            continue
        if _is_ecu(msg):
            if ecu:
                t = (cycle - 1) * PERIOD_S + 0.0003 + 1e-6 * j
                out.append(can.Message(**{**_fields(msg), "timestamp": t}))
            j += 1
            continue
        t = cycle * PERIOD_S - 0.002 + 20e-6 * j
        j += 1
        out.append(can.Message(**{**_fields(msg), "timestamp": t}))
    return sorted(out, key=lambda m: m.timestamp)


def _fields(msg: can.Message) -> dict[str, object]:
    return {
        "arbitration_id": msg.arbitration_id,
        "is_extended_id": msg.is_extended_id,
        "data": bytes(msg.data),
        "dlc": msg.dlc,
    }


@pytest.fixture(scope="module")
def golden() -> list[can.Message]:
    return read_log(GOLDEN)


@pytest.fixture(scope="module")
def lockstep_table(golden: list[can.Message]) -> dict[str, np.ndarray]:
    result = rerun_messages(golden)
    assert result.steps == STEPS_SIM_TICKS
    return result.table


def _same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k], equal_nan=True) for k in a)


def test_a_lockstep_log_reruns_as_its_recorded_ecu_ran(golden: list[can.Message]) -> None:
    """... and gives the inputs it stepped on: the golden run's gear 10, its output shaft
    turning n_fd times the wheels (but in the gap's few cycles)."""
    result = rerun_messages(golden)
    seen = result.input_columns()
    assert set(seen["input_gear"][1:]) == {10.0}
    ratio = seen["input_output_shaft_speed_rad_s"][1:] / seen["input_wheel_speed_rad_s"][1:]
    assert abs(np.median(ratio) / result.final_drive_ratio - 1.0) < 0.002
    c = result.comparison()
    assert c["compared_cycles"] == len(result.table["cycle"]) == 201
    assert (c["mode_differs_cycles"], c["first_differing_cycle"]) == (0, None)
    assert c["request_max_diff_nm"] == 0.0 and c["position_max_diff_mrad"] == 0.0


def test_a_real_time_log_reruns_at_the_recorded_ecus_requests_bit_for_bit(
    golden: list[can.Message], lockstep_table: dict[str, np.ndarray]
) -> None:
    """No SimTick: the cycles come from the recorded ECU's request frames, each on the
    frames logged before it, and the re-run ECU's outputs are the lockstep run's exactly."""
    result = rerun_messages(_as_real_time(golden))
    assert result.steps == STEPS_RECORDED_ECU
    assert _same(result.table, lockstep_table)
    c = result.comparison()
    assert c["compared_cycles"] == 201 and c["first_differing_cycle"] is None


def test_a_log_without_the_ecu_reruns_on_its_own_clock(
    golden: list[can.Message], lockstep_table: dict[str, np.ndarray]
) -> None:
    """A truck's log with the ECU off: steps every period on the log's clock, the same
    cycles the lockstep run had, and nothing to compare."""
    result = rerun_messages(_as_real_time(golden, ecu=False))
    assert result.steps == STEPS_LOG_CLOCK
    assert _same(result.table, lockstep_table)
    assert set(result.comparison().values()) == {None}


def test_another_controller_shows_where_it_differs_from_the_recorded_ecu(
    golden: list[can.Message],
) -> None:
    c = rerun_messages(_as_real_time(golden), controller="baseline").comparison()
    assert c["first_differing_cycle"] is not None
    assert c["request_max_diff_nm"] > 100.0


def _with_overrun_count(msg: can.Message, count: int) -> can.Message:
    data = bytearray(msg.data)
    data[5] = count  # BacklashEcuStatus.OverrunCount, bits 40-47
    return can.Message(**{**_fields(msg), "data": bytes(data), "timestamp": msg.timestamp})


def test_missed_deadlines_keep_their_gap_in_the_cycle_numbers(golden: list[can.Message]) -> None:
    """The recorded ECU overran at cycle 49 and skipped the deadlines of cycles 50-52 (its
    OverrunCount goes 0 -> 1 from then on): the re-run steps once for them, as cycle 53 on
    the frames of all four, as the real-time loop does. A request logged late without an
    overrun (the recorder's or the bus's jitter) skips nothing."""
    log = []
    for m in _as_real_time(golden):
        if _is_ecu(m) and 0.4995 < m.timestamp < 0.5295:
            continue
        if _is_ecu(m) and len(m.data) == 7 and m.timestamp > 0.5295:
            m = _with_overrun_count(m, 1)
        log.append(m)
    cycles = rerun_messages(log).table["cycle"].astype(int)
    assert 49 in cycles and 53 in cycles
    assert not {50, 51, 52} & set(cycles)

    late = [
        can.Message(**{**_fields(m), "timestamp": m.timestamp + 0.008})
        if _is_ecu(m) and 0.4995 < m.timestamp < 0.5005
        else m
        for m in _as_real_time(golden)
    ]
    assert list(rerun_messages(late).table["cycle"]) == list(range(201))


def test_a_log_of_the_ecu_alone_is_one_error(golden: list[can.Message]) -> None:
    with pytest.raises(RuntimeError, match=r"^x.log: no input frames \(EEC1, ETC1"):
        rerun_messages([m for m in golden if _is_ecu(m)], source="x.log")


def test_the_oracle_on_a_log_without_the_truth_is_one_error(golden: list[can.Message]) -> None:
    """The oracle controller reads the plant's SimTruthBacklash frames; a truck's log has
    none, and the oracle run on it was a run of something else, silently."""
    truth = _DB.message("SimTruthBacklash").frame_id & J1939_ID_MASK
    log = [m for m in _as_real_time(golden) if m.arbitration_id & J1939_ID_MASK != truth]
    with pytest.raises(RuntimeError, match=r"^x.log: no SimTruthBacklash frames, which the"):
        rerun_messages(log, controller="oracle", source="x.log")
    assert rerun_messages(_as_real_time(golden), controller="oracle").steps == STEPS_RECORDED_ECU


def test_a_log_whose_stamps_jump_by_years_is_one_error(golden: list[can.Message]) -> None:
    """Stamps from two clocks (a recorder restarted on epoch time): on the log's own clock
    that would be billions of cycles, so it is refused before any is run."""
    log = _as_real_time(golden, ecu=False)
    log[-1] = can.Message(**{**_fields(log[-1]), "timestamp": 1.8e9})
    with pytest.raises(RuntimeError, match=r"^x.log: its frames span 1800000000 s, more than 24 h"):
        rerun_messages(log, source="x.log")


def test_the_command_writes_the_outputs_and_the_summary(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "rerun"
    assert main(["rerun", str(GOLDEN), "--out", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "re-ran 201 cycles on the log's SimTicks, on 1027 frames"
    assert lines[1].endswith("no cycle differs")
    summary = json.loads((out / "summary.json").read_text())
    assert tuple(summary) == SUMMARY_KEYS and summary["cycles"] == 201
    header, first = (out / "ecu_outputs.csv").read_text().splitlines()[:2]
    assert header.startswith("cycle,t_s,request_nm,")
    assert header.endswith(",".join((*INPUT_COLUMNS, *RECORDED_COLUMNS)))
    # the golden run's first cycle: the re-run's request frame and the recorded one alike
    cells = dict(zip(header.split(","), first.split(","), strict=True))
    assert cells["request_mode"] == cells["recorded_request_mode"] == "0"
    assert (out / "plots.png").stat().st_size > 10_000


def test_an_out_that_is_a_file_and_a_broken_log_are_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    taken = tmp_path / "taken"
    taken.write_text("")
    assert main(["rerun", str(GOLDEN), "--out", str(taken)]) == 2
    assert capsys.readouterr().err == f"hil: error: --out {taken}: not a directory\n"
    bad = tmp_path / "bad.log"
    bad.write_text("(1.0) vcan0 0CF00400#ZZ\n")
    assert main(["rerun", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"hil: error: {bad} line 1: ") and err.count("\n") == 1
    assert not (tmp_path / "o").exists()
