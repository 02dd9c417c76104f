"""SocketCAN self-test: candump -L and python-can must see the same frames in the same order.

Run where vcan0 exists (inside the guest, or on a Linux host with vcan0 up):

    python hil/socketcan_guest/can_selftest.py OUTDIR

It starts ``candump -L vcan0`` and a python-can recorder (a thread on its own socket:
in the emulated guest a second Python process costs ~40 s of imports), waits (with
probe frames, no fixed sleeps) until both are listening, sends a fixed mix of frames
from a third python-can socket (standard and extended IDs, DLC 0 to 8, a 64-byte CAN
FD frame with bit-rate switch, a counter burst), and checks that the candump log, the
recorder's log (python-can's own canutils writer) and the sent list agree frame for
frame. Both logs are read back with python-can's canutils reader. Exit code 0 = pass.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import can

CHANNEL = "vcan0"
PROBE_ID = 0x1FFFFFFE  # readiness probes, not part of the comparison
END_ID = 0x1FFFFFFD  # tells the recorder to stop
Key = tuple[int, bool, bool, bool, bytes]


def frames() -> list[can.Message]:
    msgs = [
        can.Message(arbitration_id=0x123, data=bytes.fromhex("DEADBEEF"), is_extended_id=False),
        can.Message(arbitration_id=0x1ABCDEF0, data=bytes.fromhex("11223344")),
        can.Message(arbitration_id=0x000, data=b"", is_extended_id=False),
        can.Message(arbitration_id=0x18FEF100, data=bytes(range(8))),  # J1939-style 29-bit ID
        can.Message(
            arbitration_id=0x456,
            data=bytes(range(64)),
            is_extended_id=False,
            is_fd=True,
            bitrate_switch=True,
        ),
    ]
    msgs += [
        can.Message(arbitration_id=0x100 + (i % 3), data=i.to_bytes(2, "big") * (i % 5))
        for i in range(50)
    ]
    return msgs


def key(m: can.Message) -> Key:
    return (m.arbitration_id, m.is_extended_id, m.is_fd, m.bitrate_switch, bytes(m.data))


def read_log(path: Path) -> list[Key]:
    return [
        key(m)
        for m in can.LogReader(str(path))
        if not m.is_error_frame and m.arbitration_id not in (PROBE_ID, END_ID)
    ]


def record(path: Path, ready: threading.Event, result: list[int]) -> None:
    """Recorder thread, on its own socket: log every frame on vcan0 until the END frame.

    Sets ``ready`` once the socket is bound; appends its exit status to ``result``."""
    bus = can.Bus(interface="socketcan", channel=CHANNEL, fd=True)
    ready.set()
    n, rc = 0, 0
    with can.Logger(str(path)) as log:
        while True:
            m = bus.recv(20.0)
            if m is None:
                print("recorder: timed out waiting for frames", file=sys.stderr)
                rc = 1
                break
            log.on_message_received(m)
            n += 1
            if m.arbitration_id == END_ID:
                break
    bus.shutdown()
    print(f"selftest recorder: logged {n} frames", file=sys.stderr)
    result.append(rc)


def wait_ready(tx: can.BusABC, candump_log: Path, timeout: float) -> bool:
    """Send probe frames until candump has logged one (candump flushes per frame)."""
    deadline = time.monotonic() + timeout
    n = 0
    while time.monotonic() < deadline:
        tx.send(can.Message(arbitration_id=PROBE_ID, data=n.to_bytes(4, "big")))
        n += 1
        time.sleep(0.05)
        if f"{PROBE_ID:08X}#" in candump_log.read_text():
            return True
    return False


def main(out: Path) -> int:
    out.mkdir(parents=True, exist_ok=True)
    candump_log, pycan_log = out / "candump.log", out / "pycan.log"
    with candump_log.open("w") as f:
        candump = subprocess.Popen(["candump", "-L", CHANNEL], stdout=f)
    ready, result = threading.Event(), []
    recorder = threading.Thread(target=record, args=(pycan_log, ready, result), daemon=True)
    recorder.start()
    try:
        if not ready.wait(30):
            print("selftest: recorder did not start", file=sys.stderr)
            return 1
        tx = can.Bus(interface="socketcan", channel=CHANNEL, fd=True)
        if not wait_ready(tx, candump_log, timeout=20.0):
            print("selftest: candump never logged a probe frame", file=sys.stderr)
            return 1
        sent = frames()
        for m in sent:
            tx.send(m)
        tx.send(can.Message(arbitration_id=END_ID, data=b"END"))
        recorder.join(30)
        rec_rc = result[0] if result else 1
        # candump flushes per frame; wait until the END frame is in its log, then stop it.
        deadline = time.monotonic() + 10
        while f"{END_ID:08X}#" not in candump_log.read_text() and time.monotonic() < deadline:
            time.sleep(0.05)
        tx.shutdown()
    finally:
        candump.terminate()
        candump.wait(10)
    want = [key(m) for m in sent]
    got_candump, got_pycan = read_log(candump_log), read_log(pycan_log)
    ok = rec_rc == 0 and got_candump == want and got_pycan == want
    print(
        f"selftest: sent {len(want)} frames; candump -L logged {len(got_candump)}, "
        f"python-can recorder logged {len(got_pycan)}; "
        f"candump == sent: {got_candump == want}, python-can == sent: {got_pycan == want}"
    )
    if not ok:
        for name, got in (("candump", got_candump), ("python-can", got_pycan)):
            pairs = enumerate(zip(want, got, strict=False))
            bad = next((i for i, (a, b) in pairs if a != b), None)
            if bad is not None:
                print(f"  {name}: first difference at frame {bad}: sent {want[bad]} got {got[bad]}")
            elif len(got) != len(want):
                print(f"  {name}: {len(got)} frames instead of {len(want)}")
    print(f"selftest: {'PASS' if ok else 'FAIL'} (logs in {out})")
    return 0 if ok else 1


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    sys.exit(main(Path(sys.argv[1])))
