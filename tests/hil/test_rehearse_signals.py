"""`hil rehearse` stopped from outside: a terminal's Ctrl-C, and `hil` killed outright.

Each test starts `hil rehearse` in a session of its own, so that its process group stands
for a terminal's foreground group (a Ctrl-C there is SIGINT to every process in it)."""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dbc import children

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not children.SUPPORTED, reason="process groups are Linux only here"),
]

REPO = Path(__file__).resolve().parents[2]
HIL = (sys.executable, "-m", "hil.cli", "rehearse", "--no-plots")
REQUEST_ID = "0CEF035A"  # ClutchTorqueRequest from the ECU (0x5A) to the actuator (0x03)


def _start(out: Path, stdout: Path) -> subprocess.Popen[bytes]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    with stdout.open("wb") as fh:
        return subprocess.Popen(
            [*HIL, "--timing", "realtime", "--duration-s", "120", "--out", str(out)],
            cwd=REPO,
            env=env,
            stdout=fh,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )


def _requests(log: Path) -> list[bytes]:
    """The ClutchTorqueRequest payloads of a candump -L log, in order."""
    if not log.exists():
        return []
    found = re.findall(rf" {REQUEST_ID}#([0-9A-F]+)\n", log.read_text())
    return [bytes.fromhex(data) for data in found]


def _wait_for_requests(proc: subprocess.Popen[bytes], log: Path, n: int) -> None:
    deadline = time.monotonic() + 120.0
    while len(_requests(log)) < n:
        assert proc.poll() is None, "hil rehearse ended before the ECU answered"
        assert time.monotonic() < deadline, "the ECU sent no requests within 120 s"
        time.sleep(0.2)


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _processes_naming(text: str) -> list[int]:
    """PIDs whose command line contains ``text``."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if text in cmdline and _alive(int(entry.name)):
            pids.append(int(entry.name))
    return pids


def _kill(proc: subprocess.Popen[bytes], pids: list[int]) -> None:
    """Leave nothing running, whatever failed: the session's group, then ``pids``."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    for pid in pids:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


def test_ctrl_c_lets_the_ecus_final_no_request_frame_reach_the_recording(
    tmp_path: Path,
) -> None:
    """Ctrl-C reached the broker with `hil` (one process group): it died at once, so the
    ECU's final "no request" frame went into a closed socket and the recording ended on a
    controlled request. Now only `hil` gets it, and it stops plant, ECU, then broker."""
    out = tmp_path / "run"
    proc = _start(out, tmp_path / "hil.out")
    try:
        log = out / "incomplete" / "candump.log"
        _wait_for_requests(proc, log, 50)
        os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does
        assert proc.wait(timeout=60) == 128 + signal.SIGINT
    finally:
        _kill(proc, [])
    said = (tmp_path / "hil.out").read_text()
    assert f"the run so far is in {out / 'incomplete'}" in said, said
    requests = _requests(log)
    assert requests[-1][1] >> 4 == 0, requests[-1].hex()  # mode 0: no request
    assert any(r[1] >> 4 == 1 for r in requests)  # after controlled ones
    assert "ecu: stopped (SIGTERM)" in (out / "incomplete" / "ecu.log").read_text()


def test_hil_killed_outright_takes_its_nodes_and_broker_with_it(tmp_path: Path) -> None:
    """With the nodes and the broker outside `hil`'s process group, a SIGKILLed `hil`
    would leave them running; they get SIGTERM when it dies, and the nodes still write
    their summaries (their stdout pipe is gone: no traceback)."""
    out = tmp_path / "run"
    proc = _start(out, tmp_path / "hil.out")
    work = out / "incomplete"
    started: list[int] = []
    try:
        _wait_for_requests(proc, work / "candump.log", 20)
        port = re.search(r"broker started on port (\d+)", (tmp_path / "hil.out").read_text())
        assert port is not None
        started = _processes_naming(str(work)) + _processes_naming(f"-p {port.group(1)}")
        assert len(started) == 3, started  # ECU, plant, broker
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        deadline = time.monotonic() + 20.0
        while any(_alive(pid) for pid in started) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not [pid for pid in started if _alive(pid)]
    finally:
        _kill(proc, started)
    for node in ("ecu", "plant"):
        assert (work / f"{node}_summary.json").stat().st_size > 0, node
        assert "Traceback" not in (work / f"{node}.log").read_text(), node
