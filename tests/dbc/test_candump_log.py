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
