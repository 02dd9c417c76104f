"""Two processes exchange encoded frames through the local python-can-remote broker.

On vcan0 the same path (separate processes encoding, sending and decoding frames) is
tests/hil/test_rehearse.py::test_rehearse_on_vcan0: the ECU and the plant are separate
processes there, with candump checking the kernel's view. A second vcan test of its own
cost CI a minute in the emulated SocketCAN guest for nothing that one does not check.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dbc import (
    Broker,
    CandumpLog,
    ClutchTorqueRequestRecord,
    Eec1Record,
    InputDecoder,
    SafeBus,
    WheelSpeedRecord,
    open_bus,
)

REPO = Path(__file__).resolve().parents[2]
SENDER = Path(__file__).with_name("sender_node.py")
CYCLES = 20


def test_frames_cross_process_boundary_and_decode(tmp_path: Path) -> None:
    log_path = tmp_path / "receiver.log"
    with (
        Broker(channel="two-process-test") as broker,
        open_bus(broker.choice) as bus,
        CandumpLog(log_path) as log,
    ):
        choice = broker.choice
        env = dict(
            os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])
        )
        sender = subprocess.Popen(
            [
                sys.executable,
                str(SENDER),
                "-i",
                str(choice.interface),
                "-c",
                str(choice.channel),
                "--cycles",
                str(CYCLES),
            ],
            cwd=REPO,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        decoder = InputDecoder(["EEC1", "WheelSpeedHiRes", "ClutchTorqueRequest"])
        safe = SafeBus(bus)
        deadline = time.monotonic() + 180.0  # generous: emulated CI guests are slow
        last_rx_s = 0.0
        try:
            while decoder.counters.frames < 3 * CYCLES and time.monotonic() < deadline:
                msg = safe.recv(timeout_s=0.2)
                if msg is not None:
                    log.record(msg)
                    last_rx_s = time.monotonic()
                    decoder.update_message(msg, last_rx_s)
            out, _ = sender.communicate(timeout=180)
        finally:
            if sender.poll() is None:
                sender.kill()
                sender.wait()
        now = last_rx_s  # read as the ECU loop would, right after the last frame
    assert sender.returncode == 0, out
    c = decoder.counters
    assert c.accepted == 3 * CYCLES, (c, out)
    assert (c.checksum_errors, c.counter_rejected, c.counter_jumps) == (0, 0, 0)
    last = CYCLES - 1
    assert decoder.read(Eec1Record, now).engine_speed_rpm.value == 1000.0 + last
    wheel = decoder.read(WheelSpeedRecord, now).wheel_speed_left_radps.value
    assert wheel == pytest.approx(1.0 + 1e-4 * last, abs=5e-5)
    request = decoder.read(ClutchTorqueRequestRecord, now)
    assert request.clutch_torque_req_nm.value == 100.0 + last
    # what the receiver saw decodes with the cantools command line too
    result = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", str(REPO / "dbc" / "truck.dbc")],
        stdin=log_path.open(),
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    assert result.stdout.count(" ::") == 3 * CYCLES
    assert f"EngineSpeed_rpm: {1000 + last}.0 rpm" in result.stdout
    assert f"ClutchTorqueReq_Nm: {100 + last}.0 Nm" in result.stdout
