"""A recorded candump -L log decodes with the real `cantools decode` command line."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import can
import pytest

from dbc import (
    DBC_PATH,
    CandumpLog,
    ClutchRequestMode,
    create_clutch_torque_request,
    create_eec1,
    create_etc2,
    create_sim_truth_backlash,
    create_wheel_speed_hi_res,
)
from dbc.candump import read_log
from dbc.errors import CandumpError


def _stamped(msg: can.Message, t: float) -> can.Message:
    msg.timestamp = t
    return msg


def test_recorded_log_decodes_with_cantools_cli(tmp_path: Path) -> None:
    path = tmp_path / "node.log"
    with CandumpLog(path, channel="vcan0") as log:
        log.record(
            _stamped(
                create_eec1(
                    driver_demand_torque_pct=55,
                    actual_engine_torque_pct=-12,
                    engine_speed_rpm=1234.5,
                ),
                100.0,
            )
        )
        log.record(_stamped(create_etc2(actual_gear_ratio=4.57, current_gear=6), 100.01))
        log.record(
            _stamped(
                create_wheel_speed_hi_res(left_radps=12.3456, right_radps=-0.5, counter=7), 100.02
            )
        )
        log.record(
            _stamped(
                create_clutch_torque_request(
                    torque_nm=2500.25, mode=ClutchRequestMode.CONTROLLED, counter=3
                ),
                100.03,
            )
        )
        log.record(
            _stamped(
                create_sim_truth_backlash(
                    final_drive_position_rad=-0.0065,
                    final_drive_half_gap_rad=0.0065,
                    gearbox_position_rad=0.0,
                    gearbox_half_gap_rad=0.01,
                ),
                100.04,
            )
        )
        assert log.frames == 5
    text = path.read_text()
    assert text.splitlines()[0].startswith("(100.000000) vcan0 0CF00400#")
    with path.open() as stdin:
        result = subprocess.run(
            [sys.executable, "-m", "cantools", "decode", str(DBC_PATH)],
            stdin=stdin,
            capture_output=True,
            text=True,
            timeout=60,
            check=True,
        )
    decoded = _decoded_values(result.stdout)
    assert result.stdout.count(" ::") == 5
    expected = {
        "DriverDemandTorque_pct": 55,
        "ActualEngineTorque_pct": -12,
        "EngineSpeed_rpm": 1234.5,
        "ActualGearRatio": 4.57,
        "CurrentGear": 6,
        "WheelSpeedLeft_radps": 12.3456,
        "WheelSpeedRight_radps": -0.5,
        "ClutchTorqueReq_Nm": 2500.25,
        "ClutchTorqueReqMode": "Controlled",
        "TrueFinalDrivePosition_rad": -0.0065,
        "TrueFinalDriveHalfGap_rad": 0.0065,
    }
    for name, want in expected.items():
        got = decoded[name]
        if isinstance(want, str):
            assert got == want, name
        else:
            assert float(got) == pytest.approx(want, abs=1e-9), name
    assert "Unknown" not in result.stdout


def _decoded_values(stdout: str) -> dict[str, str]:
    """``    Name: value unit,`` lines of cantools decode output -> {name: value}."""
    values = {}
    for match in re.finditer(r"^\s+(\w+): (\S+?)(?: [^,\n]*)?,?$", stdout, re.MULTILINE):
        values[match.group(1)] = match.group(2).rstrip(",")
    return values


GOLDEN = Path(__file__).parents[1] / "hil" / "golden" / "tip_in_coast_observer.log"


def test_lines_are_candump_l_exactly_and_python_can_reads_them_back(tmp_path: Path) -> None:
    """can-utils' ``(time) iface ID#DATA``, no direction flag; python-can's writer gives
    the same lines with one; both readers get the frames back; times never go back."""
    frames = [
        can.Message(timestamp=5.5, arbitration_id=0x0CF00400, data=b"\x01\xab", channel=None),
        can.Message(timestamp=5.51, arbitration_id=0x123, is_extended_id=False, data=b""),
        can.Message(timestamp=5.52, arbitration_id=0x18EAFF5A, is_remote_frame=True, dlc=3),
        can.Message(timestamp=5.53, is_error_frame=True, data=b"\x00" * 8),
        can.Message(timestamp=5.0, arbitration_id=0x0CF00203, data=b"\xff"),  # older: held
        can.Message(timestamp=None, arbitration_id=0x0CF00203, data=b"\xfe"),  # none: held
    ]
    ours, theirs = tmp_path / "ours.log", tmp_path / "theirs.log"
    with CandumpLog(ours, channel="can0") as log:
        for msg in frames:
            log.record(msg)
    assert ours.read_text().splitlines() == [
        "(5.500000) can0 0CF00400#01AB",
        "(5.510000) can0 123#",
        "(5.520000) can0 18EAFF5A#R",
        "(5.530000) can0 20000080#0000000000000000",
        "(5.530000) can0 0CF00203#FF",
        "(5.530000) can0 0CF00203#FE",
    ]
    writer = can.CanutilsLogWriter(theirs, channel="can0")
    for msg in frames[:4]:
        writer.on_message_received(msg)
    writer.stop()
    flagless = [re.sub(r" [RT]$", "", line) for line in theirs.read_text().splitlines()]
    assert flagless == ours.read_text().splitlines()[:4]
    for a, b in zip(read_log(ours), can.CanutilsLogReader(str(ours)), strict=True):
        assert (a.is_error_frame, a.is_remote_frame) == (b.is_error_frame, b.is_remote_frame)
        if a.is_error_frame:
            continue  # python-can's reader drops an error frame's class and data
        assert (a.timestamp, a.arbitration_id, a.is_extended_id, bytes(a.data)) == (
            b.timestamp,
            b.arbitration_id,
            b.is_extended_id,
            bytes(b.data),
        )


def test_the_strict_reader_reads_a_recorded_log_as_python_can_does() -> None:
    ours = read_log(GOLDEN)
    theirs = list(can.CanutilsLogReader(str(GOLDEN)))
    assert len(ours) == len(theirs) > 1000
    for a, b in zip(ours, theirs, strict=True):
        assert (a.timestamp, a.arbitration_id, a.is_extended_id, bytes(a.data)) == (
            b.timestamp,
            b.arbitration_id,
            b.is_extended_id,
            bytes(b.data),
        )
        assert (a.is_error_frame, a.is_remote_frame, a.dlc) == (
            b.is_error_frame,
            b.is_remote_frame,
            b.dlc,
        )


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("garbage in the middle", "not a candump -L frame line"),
        ("(1.000000) vcan0 0CF004", "not a candump -L frame line"),
        ("(abc) vcan0 0CF00400#00", "not a candump -L frame line"),
        ("(1.000000) vcan0 0CF00400#ZZZZ", "not a candump -L frame line"),
        ("1.000000 vcan0 0CF00400#00", "not a candump -L frame line"),
        ("(1.000000) vcan0 0CF00400#6F7", "odd number of hex digits"),
        ("(1.000000) vcan0 0CF00400#00112233445566778899", "payload of 10 bytes"),
        ("(1.000000) vcan0 FFFFFFFFFF#00", "not a candump -L frame line"),
        ("(1.000000) vcan0 C0000000#00", "wider than 29 bits"),
    ],
)
def test_a_malformed_line_is_one_error_naming_file_and_line(
    tmp_path: Path, line: str, message: str
) -> None:
    log = tmp_path / "bad.log"
    good = GOLDEN.read_text().splitlines()[:3]
    log.write_text("\n".join([*good, line, *good]) + "\n")
    with pytest.raises(CandumpError, match=f"^{re.escape(str(log))} line 4: .*{message}") as err:
        read_log(log)
    assert "\n" not in str(err.value)


def test_an_unreadable_log_is_one_error(tmp_path: Path) -> None:
    (tmp_path / "bin.log").write_bytes(b"\xff\xfe\x00")
    for path, message in [
        (tmp_path / "none.log", "no such candump log"),
        (tmp_path, "is a folder, not a candump log"),
        (tmp_path / "bin.log", "is not a text candump -L log"),
        (Path("/dev/zero"), "^/dev/zero is a device, not a candump log$"),  # a MemoryError
    ]:
        with pytest.raises(CandumpError, match=message):
            read_log(path)


def test_a_log_cut_mid_line_names_its_last_line_and_a_whole_one_reads(tmp_path: Path) -> None:
    """A recorder killed mid-write leaves '(t) vcan0 1CFFF0F0#777A89' of a 5-byte frame:
    a frame of its own to any reader that does not look at the line's end."""
    good = GOLDEN.read_text().splitlines()[:3]
    log = tmp_path / "cut.log"
    log.write_text("\n".join(good) + "\n" + good[0][:-4])
    with pytest.raises(CandumpError, match=rf"^{re.escape(str(log))} line 4: the last line has "):
        read_log(log)
    log.write_text("\n".join(good) + "\n")
    assert len(read_log(log)) == 3
    log.write_text("\r\n".join(good) + "\r\n")  # a log passed through Windows
    assert len(read_log(log)) == 3
