"""Two processes exchange encoded frames: through the local broker, and on vcan0."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from dbc import (
    Broker,
    BusChoice,
    CandumpLog,
    ClutchTorqueRequestRecord,
    Eec1Record,
    InputDecoder,
    SafeBus,
    WheelSpeedRecord,
    open_bus,
    socketcan_up,
)

REPO = Path(__file__).resolve().parents[2]
SENDER = Path(__file__).with_name("sender_node.py")
CYCLES = 20
NO_VCAN = (
    "no SocketCAN vcan0 on this host (kernel without vcan, or vcan0 missing/down); create it "
    "with `modprobe vcan; ip link add dev vcan0 type vcan; ip link set up vcan0`"
)


@contextlib.contextmanager
def _bus_choice(kind: str) -> Iterator[BusChoice]:
    if kind == "remote":
        with Broker(channel="two-process-test") as broker:
            yield broker.choice
    else:
        if not socketcan_up("vcan0"):
            pytest.skip(NO_VCAN)
        yield BusChoice("socketcan", "vcan0", None, "test")


@pytest.mark.parametrize(
    "kind",
    ["remote", pytest.param("socketcan", marks=pytest.mark.vcan)],
)
def test_frames_cross_process_boundary_and_decode(kind: str, tmp_path: Path) -> None:
    log_path = tmp_path / "receiver.log"
    with _bus_choice(kind) as choice, open_bus(choice) as bus, CandumpLog(log_path) as log:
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
