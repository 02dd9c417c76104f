"""`hil rehearse`: plant and ECU as separate processes on a bus, recorded and judged.

What a rehearsal does:

1. picks the bus: ``-i/-c`` if given, else SocketCAN ``vcan0`` when it is up, else a
   local python-can-remote broker on 127.0.0.1 on a free port (started here, stopped at
   the end) - and says which;
2. records the whole bus to ``candump.log`` (``candump -L`` format) from a listener in
   this process;
3. starts the ECU (``python -m ecu.cli run``) and the plant (``python -m plant_sim.cli
   node --start-on-stdin``) side by side, as separate processes, waits for both ``ready``
   lines (the ECU subscribed, the plant on the bus), then lets the plant run;
4. waits for the plant to finish the scenario; the ECU stops at EndOfRun (lockstep) or
   on SIGTERM (real time), sending its final "no request" frame;
5. writes the output folder (schema in docs/runtime.md): ``candump.log``,
   ``plant_trace.npz``, ``ecu_outputs.csv`` (the ECU's request and status frames decoded
   per cycle), ``metrics.json``, ``plots.png``, and both nodes' JSON summaries.

Oracle runs (``--controller oracle``) start the ECU with ``--bench``: only then may it read
the SimTruth frames (evaluation only).
"""

from __future__ import annotations

import csv
import json
import math
import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import IO, Any

import can
import numpy as np

from dbc.arguments import non_negative_int, positive_seconds, whole_number
from dbc.bus import Broker, BusChoice, default_bus, open_bus
from dbc.candump import CandumpLog
from dbc.children import guarded, popen_kwargs
from dbc.codec import InputDecoder, load_database
from dbc.errors import BusConfigError
from dbc.j1939 import is_network_management
from ecu.shell import parse_sim_tick
from plant_sim.durations import MAX_DURATION_S, MIN_DURATION_S, duration_s

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SCENARIO = "tip_in_coast"
METRICS_SCHEMA_VERSION = 1

_DB = load_database()


# ---------------------------------------------------------------------------------------
# Processes


def _child_env() -> dict[str, str]:
    env = dict(os.environ)
    root = str(REPO_ROOT)
    path = env.get("PYTHONPATH", "")
    env["PYTHONPATH"] = root if not path else f"{root}{os.pathsep}{path}"
    env["PYTHONUNBUFFERED"] = "1"
    # one BLAS thread per node: pools make small matrix ops 1000x slower under load
    for key in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(key, "1")
    return env


def bus_args(choice: BusChoice) -> list[str]:
    out: list[str] = []
    if choice.interface:
        out += ["-i", choice.interface]
    if choice.channel:
        out += ["-c", choice.channel]
    if choice.bitrate:
        out += ["--bitrate", str(choice.bitrate)]
    return out


class Node:
    """A child process whose stdout is read by a thread (lines kept, 'ready' awaited)."""

    def __init__(
        self, name: str, cmd: list[str], stderr_path: Path | None = None, *, gated: bool = False
    ) -> None:
        """``gated``: the child waits for a line on its stdin after its ready line
        (``plant-sim node --start-on-stdin``); :meth:`release` sends it."""
        self.name = name
        self.cmd = cmd
        self.stderr_path = stderr_path
        self.lines: list[str] = []
        self._ready: queue.Queue[str] = queue.Queue()
        self._stderr: IO[bytes] | int = subprocess.DEVNULL
        if stderr_path is not None:
            stderr_path.parent.mkdir(parents=True, exist_ok=True)
            self._stderr = stderr_path.open("ab")
        # its own process group, ended with this process (dbc.children): a terminal's
        # Ctrl-C reaches only `hil`, which stops the plant, then the ECU (its final "no
        # request" frame still reaches the bus and the recording), then the broker
        self.proc = subprocess.Popen(
            guarded(cmd),
            stdin=subprocess.PIPE if gated else None,
            stdout=subprocess.PIPE,
            stderr=self._stderr,
            env=_child_env(),
            cwd=str(REPO_ROOT),
            text=True,
            **popen_kwargs(),
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            self.lines.append(line)
            if line.startswith(f"{self.name}: ready"):
                self._ready.put(line)

    def wait_ready(self, timeout_s: float = 120.0) -> str:
        """Its ready line; a RuntimeError when it is not ready within ``timeout_s`` or exits
        before (at once then, with the last line of its stderr: its own one-line error)."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                return self._ready.get(timeout=max(0.0, min(0.2, deadline - time.monotonic())))
            except queue.Empty:
                pass
            code = self.proc.poll()
            if code is not None:
                self._reader.join(timeout=2.0)
                if not self._ready.empty():
                    return self._ready.get()
                raise RuntimeError(
                    f"{self.name} node ended before it was ready ({exit_text(code)}): "
                    f"{self.last_error()}"
                )
            if time.monotonic() >= deadline:
                log = f"; its log: {self.stderr_path}" if self.stderr_path else ""
                raise RuntimeError(
                    f"{self.name} not ready within {timeout_s:g} s (still starting: an emulated "
                    f"CPU takes minutes, give more --ready-timeout-s){log}"
                )

    def last_error(self) -> str:
        """The last line of the node's stderr log (its one-line error), or where to look."""
        if self.stderr_path is None:
            return "no stderr log kept"
        if not isinstance(self._stderr, int):
            self._stderr.flush()
        try:
            text = self.stderr_path.read_text(errors="replace")
        except OSError:
            return f"see {self.stderr_path}"
        lines = [line for line in text.splitlines() if line.strip()]
        return lines[-1].strip() if lines else f"nothing on stderr ({self.stderr_path})"

    def release(self) -> None:
        """Let a gated child start its run (one line on its stdin, then EOF)."""
        self._close_stdin("start\n")

    def _close_stdin(self, line: str = "") -> None:
        stdin = self.proc.stdin
        if stdin is None or stdin.closed:
            return
        try:
            if line:
                stdin.write(line)
            stdin.close()
        except (BrokenPipeError, OSError):
            pass  # the child has gone: its exit code tells the caller

    def wait(self, timeout_s: float) -> int | None:
        try:
            code = self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            return None
        self._reader.join(timeout=2.0)
        return code

    def stop(self, timeout_s: float = 10.0, sig: int = signal.SIGTERM) -> int:
        """Signal the process (default SIGTERM: clean stop) and wait; SIGKILL if it hangs.
        A gated child still waiting for its start gets EOF instead of the line."""
        self._close_stdin()
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            if self.wait(timeout_s) is None:
                self.proc.kill()
                self.proc.wait(timeout=timeout_s)
        self._reader.join(timeout=2.0)
        if not isinstance(self._stderr, int):
            self._stderr.close()
        return int(self.proc.returncode)

    def kill(self) -> None:
        """SIGKILL: the process gets no chance to send anything (a crash)."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10.0)

    def summary(self) -> dict[str, Any] | None:
        """The node's final JSON summary line, if it printed one."""
        for line in reversed(self.lines):
            if line.startswith("{"):
                try:
                    value = json.loads(line)
                except json.JSONDecodeError:
                    continue
                return value if isinstance(value, dict) else None
        return None


def _raise_if_lost(recorder: Recorder) -> None:
    """A node failed: when the bus itself went away, that is the one line to say."""
    time.sleep(0.3)  # the recorder's Notifier sees a closed broker within its 50 ms poll
    if recorder.lost is not None:
        raise RuntimeError(
            f"lost the bus: {recorder.lost}; the nodes stopped with it (the run so far is in "
            f"{recorder.path.parent})"
        )


def exit_text(code: int | None) -> str:
    """A child's exit status as a reader wants it: "exit 2", "killed by SIGKILL"."""
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit {code}"


#: Wall time (s) a running plant may go without a SimTick on the bus before the rehearsal
#: calls it hung (at least; half the nodes' --ready-timeout-s when that is longer). Its
#: ticks come every 10 ms, or every reply timeout (1 s) while its ECU does not answer; a
#: cycle of the software-emulated SocketCAN guest takes about 2 s.
PLANT_STALL_S = 60.0


class TickWatch:
    """What :func:`_wait_for_plant` needs to know of the bus: when the last SimTick came
    (monotonic s, None: none yet), its cycle, and whether one said EndOfRun."""

    last_tick_s: float | None = None
    last_tick_cycle: int = -1
    ended: bool = False


def _wait_for_plant(
    plant: Node,
    ecu: Node,
    ecu_log: Path,
    *,
    lockstep: bool,
    ticks: TickWatch | None = None,
    stall_s: float = PLANT_STALL_S,
    timeout_s: float = 3600.0,
    grace_s: float = 5.0,
) -> int | None:
    """The plant's exit code once it finishes (None: not within ``timeout_s``).

    The ECU is watched meanwhile: one that exits while the plant still runs is a
    RuntimeError naming its exit. Only a lockstep ECU that ends cleanly (exit 0) gets
    ``grace_s`` for the plant to finish: it stops on the last tick, a moment before the
    plant does. Without this watch a lockstep plant waits out its reply timeout every
    cycle with nobody answering, and a real-time rehearsal reports a run half of which
    had no ECU. With ``ticks``, so is the plant: one that is still running but has sent
    no SimTick for ``stall_s`` before its EndOfRun (stopped, stuck) is a RuntimeError too,
    rather than a rehearsal that waits ``timeout_s`` in silence."""
    start = time.monotonic()
    deadline = start + timeout_s
    while time.monotonic() < deadline:
        code = plant.wait(timeout_s=0.2)
        if code is not None:
            return code
        if ticks is not None and not ticks.ended:
            silent = time.monotonic() - max(start, ticks.last_tick_s or start)
            if silent > stall_s:
                since = (
                    f"since cycle {ticks.last_tick_cycle}" if ticks.last_tick_cycle >= 0 else "yet"
                )
                raise RuntimeError(
                    f"plant node still running but no SimTick on the bus for {stall_s:g} s "
                    f"({since}): hung? see {plant.stderr_path}"
                )
        ecu_code = ecu.proc.poll()
        if ecu_code is not None:
            if lockstep and ecu_code == 0:
                code = plant.wait(timeout_s=grace_s)
                if code is not None:
                    return code
            raise RuntimeError(
                f"ECU node {exit_text(ecu_code)} while the plant was still running; see {ecu_log}"
            )
    return None


def start_ecu(
    choice: BusChoice,
    *,
    timing: str = "lockstep",
    controller: str | None = None,
    ecu_config: Path | None = None,
    extra: Sequence[str] = (),
    stderr_path: Path | None = None,
) -> Node:
    cmd = [sys.executable, "-m", "ecu.cli", "run", "--timing", timing, *bus_args(choice)]
    if controller:
        cmd += ["--controller", controller]
        if controller == "oracle":
            cmd.append("--bench")  # evaluation only: lets the oracle read SimTruth frames
    if ecu_config:
        cmd += ["--ecu-config", str(ecu_config)]
    cmd += list(extra)
    return Node("ecu", cmd, stderr_path)


def start_plant(
    choice: BusChoice,
    *,
    scenario: str = DEFAULT_SCENARIO,
    timing: str = "lockstep",
    truck: str | None = None,
    seed: int | None = None,
    trace: Path | None = None,
    extra: Sequence[str] = (),
    stderr_path: Path | None = None,
    gated: bool = False,
) -> Node:
    """The plant node; ``gated``: it opens the bus and prints its ready line, then waits
    for :meth:`Node.release` before its first cycle (``--start-on-stdin``), so it can
    start up beside the ECU."""
    cmd = [
        sys.executable,
        "-m",
        "plant_sim.cli",
        "node",
        "--scenario",
        scenario,
        "--timing",
        timing,
        *bus_args(choice),
    ]
    if truck:
        cmd += ["--truck", truck]
    if seed is not None:
        cmd += ["--seed", str(seed)]
    if trace is not None:
        cmd += ["--trace", str(trace)]
    if gated:
        cmd.append("--start-on-stdin")
    cmd += list(extra)
    return Node("plant", cmd, stderr_path, gated=gated)


@contextmanager
def bus_for_rehearsal(
    interface: str | None = None, channel: str | None = None
) -> Iterator[BusChoice]:
    """The bus to use: the given one, vcan0 if up, else a broker started here.

    python-can's ``virtual`` bus is refused: it lives inside one process, and the plant and
    the ECU run as two (they would never hear each other)."""
    if interface == "virtual":
        raise BusConfigError(
            "-i virtual cannot carry a rehearsal: the virtual bus lives inside one process "
            "and the plant and the ECU run as two; leave -i/-c out (vcan0 or a local broker) "
            "or give -i remote -c ws://127.0.0.1:PORT/ or -i socketcan -c vcan0"
        )
    if interface or channel:
        yield BusChoice(interface, channel, None, "command line")
        return
    choice = default_bus()
    if choice.interface == "socketcan":
        yield choice
        return
    with Broker() as broker:
        yield BusChoice(
            "remote",
            broker.url,
            None,
            f"no vcan0 here: local python-can-remote broker started on port {broker.port}",
        )


class _RecorderListener(can.Listener):
    """The Notifier's view of a :class:`Recorder` (frames in, receive errors in); not the
    Recorder itself, whose ``stop`` the Notifier's would call back."""

    def __init__(self, recorder: Recorder) -> None:
        self.recorder = recorder

    def on_message_received(self, msg: can.Message) -> None:
        self.recorder._on_frame(msg)

    def on_error(self, exc: Exception) -> None:
        self.recorder._on_error(exc)

    def stop(self) -> None:
        pass


class Recorder(TickWatch):
    """Records every frame on the bus to a candump -L log (a Notifier thread)."""

    def __init__(self, choice: BusChoice, path: Path) -> None:
        self.path = path
        self._cm = open_bus(choice)
        self.bus = self._cm.__enter__()
        self.log = CandumpLog(path, channel="vcan0")
        self.last_tick_cycle = -1  # the latest SimTick seen (tests time their faults by it)
        self.last_tick_s: float | None = None  # when it came (monotonic)
        self.ended = False  # a SimTick said EndOfRun
        #: why the recorder's bus went away for good (the broker closed it), or None
        self.lost: str | None = None
        self.notifier = can.Notifier(self.bus, [_RecorderListener(self)], timeout=0.05)

    def _on_frame(self, msg: can.Message) -> None:
        self.log.record(msg)
        tick = parse_sim_tick(msg)  # None for any other frame
        if tick is not None:
            self.last_tick_cycle = tick.cycle
            self.last_tick_s = time.monotonic()
            self.ended = self.ended or tick.end_of_run

    def _on_error(self, exc: Exception) -> None:
        """The Notifier's receive failed: a closed broker connection is the bus lost (the
        nodes see it too and end; the rehearsal says so in one line); anything else is
        counted out the same way rather than printed as a thread's traceback."""
        from dbc.bus import connection_closed

        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        what = "the broker closed the connection" if connection_closed(exc) else "receive failed"
        self.lost = f"{what} ({detail})"

    def wait_for_cycle(self, cycle: int, timeout_s: float = 60.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while self.last_tick_cycle < cycle:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.002)
        return True

    def stop(self, drain_s: float = 0.3) -> int:
        time.sleep(drain_s)
        self.notifier.stop()
        self.log.close()
        self._cm.__exit__(None, None, None)
        return self.log.frames


# ---------------------------------------------------------------------------------------
# Reading a log back


def read_log(path: Path) -> list[can.Message]:
    return list(can.CanutilsLogReader(str(path)))


@dataclass
class DecodedLog:
    """The ECU's frames per cycle (by the last SimTick seen before them), and counts.

    ``counts``: accepted frames per message name ("J1939AddressClaimed": the J1939
    stack's address claims and Cannot Claims, not in the DBC; "other": any other frame
    that is not a DBC data frame);
    ``rejected``: frames with a DBC ID refused by the decoder's checks, per reason
    (:data:`REJECT_REASONS`), only the reasons that occurred.
    """

    cycles: list[int] = field(default_factory=list)
    request: list[dict[str, float]] = field(default_factory=list)
    status: list[dict[str, float]] = field(default_factory=list)
    truth: list[dict[str, float]] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)
    final_request: dict[str, float] | None = None


#: Why the decoder refuses a frame with a DBC ID (its counter names) -> the key the
#: refusal is counted under in :attr:`DecodedLog.rejected` and metrics.json's "frames".
REJECT_REASONS = {
    "wrong_length": "rejected_wrong_length",
    "checksum_errors": "rejected_checksum",
    "counter_rejected": "rejected_counter",
    "invalid_content": "rejected_invalid_content",
}


def decode_payload(name: str, data: bytes | bytearray) -> dict[str, float]:
    """Raw-level decode: physical values, NaN where J1939 says not-available/error."""
    layout = _DB.message(name)
    word = int.from_bytes(data, "little")
    out: dict[str, float] = {}
    for s in layout.signals:
        raw = (word >> s.start) & s.mask
        out[s.name] = raw * s.scale + s.offset if s.raw_min <= raw <= s.raw_max else math.nan
    return out


def decode_log(messages: Sequence[can.Message]) -> DecodedLog:
    """Read a log back the way the receivers read the bus: every frame goes through an
    :class:`~dbc.codec.InputDecoder` (length, E2E checksum, alive counter, content) at
    its log time stamp, and only accepted frames count. A garbled or foreign frame with
    the ECU's ID is counted as refused, not taken for one of the ECU's requests."""
    out = DecodedLog()
    decoder = InputDecoder(tuple(_DB.messages), allow_sim_truth=True, database=_DB)
    cycle = -1
    current: dict[str, Any] = {}
    truth: dict[str, float] = {}
    claims = 0
    for msg in messages:
        if is_network_management(msg) and msg.arbitration_id >> 16 & 0xFF == 0xEE:
            claims += 1  # counted apart: the decoder would call it an unknown ID
            continue
        name = decoder.update_message(msg, msg.timestamp)
        if name is None:
            continue
        out.counts[name] = out.counts.get(name, 0) + 1
        if name == "SimTick":
            cycle = int(decode_payload(name, msg.data)["SimTickCycle"])
            current = {}
        elif name == "SimTruthBacklash":
            truth = decode_payload(name, msg.data)
        elif name == "ClutchTorqueRequest":
            req = decode_payload(name, msg.data)
            current["request"] = req
            out.final_request = req
        elif name == "BacklashEcuStatus" and "request" in current and cycle >= 0:
            out.cycles.append(cycle)
            out.request.append(current.pop("request"))
            out.status.append(decode_payload(name, msg.data))
            out.truth.append(dict(truth))
    c = decoder.counters
    if claims:
        out.counts["J1939AddressClaimed"] = claims
    other = c.unknown_id + c.not_subscribed + c.error_frames
    if other:
        out.counts["other"] = other
    for reason, key in REJECT_REASONS.items():
        if n := getattr(c, reason):
            out.rejected[key] = n
    return out


ECU_CSV_COLUMNS = (
    "cycle",
    "t_s",
    "request_nm",
    "request_mode",
    "controller_mode",
    "contact_side",
    "position_rad",
    "half_gap_rad",
    "position_valid",
    "size_valid",
    "input_fault",
    "observer_fault",
    "overrun_count",
    "lag_ms",
    "true_position_rad",
    "true_half_gap_rad",
)


def ecu_row(
    cycle: int,
    period_s: float,
    request: dict[str, float],
    status: dict[str, float],
    truth: dict[str, float],
) -> tuple[float, ...]:
    """One cycle's :data:`ECU_CSV_COLUMNS` from its decoded ClutchTorqueRequest,
    BacklashEcuStatus and SimTruthBacklash (empty: no truth, NaN)."""
    return (
        cycle,
        cycle * period_s,
        request["ClutchTorqueReq_Nm"],
        request["ClutchTorqueReqMode"],
        status["ControllerMode"],
        status["ContactSide"],
        status["BacklashPosition_rad"],
        status["BacklashHalfGap_rad"],
        status["PositionEstimateValid"],
        status["SizeEstimateValid"],
        status["InputFault"],
        status["ObserverFault"],
        status["OverrunCount"],
        status["Lag_ms"],
        truth.get("TrueFinalDrivePosition_rad", math.nan),
        truth.get("TrueFinalDriveHalfGap_rad", math.nan),
    )


def ecu_columns(rows: Sequence[tuple[float, ...]]) -> dict[str, np.ndarray]:
    """Rows of :func:`ecu_row` as named columns."""
    arr = np.array(rows, dtype=float).reshape(-1, len(ECU_CSV_COLUMNS))
    return {name: arr[:, i] for i, name in enumerate(ECU_CSV_COLUMNS)}


def ecu_table(decoded: DecodedLog, period_s: float = 0.01) -> dict[str, np.ndarray]:
    """Per-cycle columns (wheel-side angles, as on the bus)."""
    return ecu_columns(
        [
            ecu_row(cycle, period_s, req, st, tr)
            for cycle, req, st, tr in zip(
                decoded.cycles, decoded.request, decoded.status, decoded.truth, strict=True
            )
        ]
    )


def write_csv(table: dict[str, np.ndarray], path: Path) -> Path:
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(table.keys())
        for row in zip(*table.values(), strict=True):
            w.writerow([f"{v:.10g}" for v in row])
    return path


# ---------------------------------------------------------------------------------------
# Metrics


def _closed_loop_run(
    scenario_name: str,
    controller: str,
    trace_path: Path,
    table: dict[str, np.ndarray],
    truck_name: str | None,
) -> Any:
    """A hil.closed_loop.ClosedLoopRun from the rehearsal's files (for hil.metrics)."""
    from hil.closed_loop import ClosedLoopRun
    from plant_sim.params import TruckParams, load_truck
    from plant_sim.runner import Trace
    from plant_sim.scenario import load_scenario

    npz = np.load(trace_path)
    channels = tuple(k for k in npz.files if k != "meta")
    data = np.column_stack([npz[c] for c in channels])
    scenario = load_scenario(scenario_name)
    truck = load_truck(truck_name) if truck_name else scenario.load_truck()
    if not isinstance(truck, TruckParams):  # pragma: no cover - defensive
        raise TypeError("truck")
    trace = Trace(channels, data, scenario.name, truck.name, 0)
    n_fd = truck.final_drive.ratio
    cycles = table["cycle"].astype(int)
    idx = np.clip(cycles * 10, 0, len(data) - 1)
    pos = table["position_rad"] * n_fd
    gap = table["half_gap_rad"] * n_fd
    side = np.nan_to_num(table["contact_side"], nan=0.0)  # the status frame's ContactSide
    ecu = {
        "ecu_t_s": table["t_s"],
        "ecu_request_nm": table["request_nm"],
        "ecu_mode": table["controller_mode"],
        "ecu_phase": np.full(len(cycles), np.nan),
        "ecu_position_rad": pos,
        "ecu_half_gap_rad": gap,
        "ecu_half_gap_estimate_rad": gap,
        "ecu_contact_side": side,
        "ecu_position_valid": table["position_valid"],
        "ecu_size_valid": table["size_valid"],
        "ecu_faults": np.full(len(cycles), np.nan),
        "true_position_rad": trace["fd_gap_position_rad"][idx],
        "true_half_gap_rad": trace["fd_half_gap_rad"][idx],
        "true_fd_mode": trace["fd_mode"][idx],
    }
    return ClosedLoopRun(scenario.name, controller, trace, ecu, 0.01, truck)


def _clean(value: Any) -> Any:
    if isinstance(value, float):
        return None if not math.isfinite(value) else round(value, 6)
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


def compute_metrics(
    *,
    scenario: str,
    controller: str,
    timing: str,
    bus: str,
    trace_path: Path,
    table: dict[str, np.ndarray],
    truck: str | None,
    ecu_summary: dict[str, Any] | None,
    plant_summary: dict[str, Any] | None,
    decoded: DecodedLog,
) -> dict[str, Any]:
    from hil.metrics import manoeuvre_metrics, size_errors_after_reversals

    run = _closed_loop_run(scenario, controller, trace_path, table, truck)
    m = manoeuvre_metrics(run).as_dict()
    size_err = size_errors_after_reversals(run)
    valid = table["position_valid"] > 0.5
    loop = {}
    if ecu_summary:
        loop = {
            k: ecu_summary.get(k)
            for k in (
                "timing_mode",
                "period_ms",
                "cycles",
                "overruns",
                "skipped_deadlines",
                "late_cycles",
                "late_threshold_ms",
                "lag",
                "interval_jitter",
                "work",
            )
        }
    metrics: dict[str, Any] = _clean(
        {
            "schema_version": METRICS_SCHEMA_VERSION,
            "scenario": scenario,
            "controller": controller,
            "timing": timing,
            "bus": bus,
            "control": {
                "time_to_contact_s": m["time_to_contact_s"],
                "impact_speed_rad_s": m["impact_speed_rad_s"],
                "post_contact_pp_torque_nm": m["pp_torque_nm"],
                "post_contact_pp_wheel_speed_rad_s": m["pp_wheel_speed_rad_s"],
                "t90_s": m["t90_s"],
                "max_jerk_m_s3": m["max_jerk_m_s3"],
            },
            "observer": {
                "position_rms_fraction_of_gap": m["position_rms_fraction"],
                "contact_delay_cycles": m["contact_delay_cycles"],
                "size_error_fraction_after_contacts": size_err,
                "position_valid_fraction": float(np.mean(valid)) if len(valid) else None,
            },
            "loop_timing": loop,
            "plant": {
                k: (plant_summary or {}).get(k)
                for k in (
                    "cycles",
                    "replies",
                    "reply_timeouts",
                    "late_replies",
                    "ambiguous_replies",
                    "fallback_cycles",
                    "controlled_cycles",
                    "late_cycles",
                    "max_lag_ms",
                )
            },
            "frames": dict(sorted({**decoded.counts, **decoded.rejected}.items())),
            "ecu_cycles_logged": len(decoded.cycles),
        }
    )
    return metrics


# ---------------------------------------------------------------------------------------
# The rehearsal


@dataclass
class RehearsalConfig:
    out: Path
    scenario: str = DEFAULT_SCENARIO
    truck: str | None = None
    ecu_config: Path | None = None
    controller: str = "observer"
    timing: str = "lockstep"
    interface: str | None = None
    channel: str | None = None
    seed: int | None = None
    duration_s: float | None = None
    plots: bool = True
    plant_extra: tuple[str, ...] = ()
    ecu_extra: tuple[str, ...] = ()
    rt_priority: int = 10  # real time only: SCHED_FIFO for the ECU when permitted (0: off)
    #: Wall time (s) each node may take to print its ready line. Start-up is imports: 1-5 s
    #: natively, 50-150 s in the software-emulated SocketCAN guest (docs/socketcan-guest.md).
    ready_timeout_s: float = 120.0


@dataclass
class RehearsalResult:
    out: Path
    bus: str
    metrics: dict[str, Any]
    ecu_summary: dict[str, Any] | None
    plant_summary: dict[str, Any] | None
    frames_logged: int


def _absolute(name: str | None) -> str | None:
    """A file argument as an absolute path (the nodes run with the repository as cwd)."""
    if name is None or not Path(name).is_file():
        return name
    return str(Path(name).resolve())


#: what a rehearsal writes into its folder (docs/runtime.md, "Output folder")
OUTPUT_FILES = (
    "candump.log",
    "candump.json",
    "plant_trace.npz",
    "ecu_outputs.csv",
    "metrics.json",
    "plots.png",
    "ecu_summary.json",
    "plant_summary.json",
    "ecu.log",
    "plant.log",
)


#: the advisory lock a rehearsal holds on its --out folder (:func:`folder_lock`)
LOCK_FILE = ".hil.lock"
#: where a rehearsal writes while it runs, inside its --out folder; moved over the
#: folder's previous run only once the run has finished, left in place when it failed
WORK_FOLDER = "incomplete"


def prepare_out(out: Path) -> Path:
    """Make an empty work folder in the run folder ``out`` (:data:`WORK_FOLDER`, an earlier
    failed run's removed); returns the work folder. The previous run's files in ``out``
    stay untouched until :func:`publish` replaces them as a set, so a run that fails, at
    start-up or half-way, loses nothing and mixes nothing. Called under
    :func:`folder_lock`, which has checked and made ``out``."""
    work = out / WORK_FOLDER
    try:
        if work.exists():
            shutil.rmtree(work)
        work.mkdir()
    except OSError as exc:
        raise RuntimeError(f"--out {out}: cannot prepare it: {exc.strerror or exc}") from exc
    return work


def publish(work: Path, out: Path) -> None:
    """Replace the previous run's files in ``out`` by the finished run's in ``work``."""
    try:
        for name in OUTPUT_FILES:
            (out / name).unlink(missing_ok=True)
        for path in work.iterdir():
            os.replace(path, out / path.name)
        work.rmdir()
    except OSError as exc:
        raise RuntimeError(
            f"--out {out}: cannot move the finished run in from {work}: {exc.strerror or exc}"
        ) from exc


@contextmanager
def folder_lock(folder: Path) -> Iterator[None]:
    """Hold the run folder ``folder`` (``--out``) for one rehearsal: checked and made first
    (a folder that cannot be made or written is one OutputError line, plant_sim.outputs'
    check, before anything starts), then an advisory lock on ``folder/.hil.lock``, so a
    second rehearsal into it meanwhile is one RuntimeError line, not two runs' files mixed."""
    import fcntl

    from plant_sim.outputs import check_folder

    check_folder(folder, "--out")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RuntimeError(f"--out {folder}: cannot make it: {exc.strerror or exc}") from exc
    with (folder / LOCK_FILE).open("a") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RuntimeError(
                f"--out {folder}: another rehearsal is writing into it; wait for it or give "
                "another --out"
            ) from None
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def rehearse(
    cfg: RehearsalConfig, *, say: Any = print, publish_run: bool = True
) -> RehearsalResult:
    """Run the rehearsal ``cfg`` describes into ``cfg.out`` (through ``cfg.out/incomplete``:
    see :func:`prepare_out`). ``publish_run`` False leaves the finished run there, for a
    caller that publishes several together (:func:`publish`; ``hil demo``)."""
    cfg = replace(
        cfg,
        scenario=_absolute(cfg.scenario) or cfg.scenario,
        truck=_absolute(cfg.truck),
        ecu_config=cfg.ecu_config.resolve() if cfg.ecu_config else None,
        out=cfg.out.resolve(),
    )
    with folder_lock(cfg.out):
        try:
            return _rehearse_in(cfg, say, publish_run)
        except BaseException as exc:  # a SIGTERM too (hil.cli.Terminated): say where it is
            if (cfg.out / WORK_FOLDER).is_dir():
                exc.add_note(f"the run so far is in {cfg.out / WORK_FOLDER}")
            raise


def _rehearse_in(cfg: RehearsalConfig, say: Any, publish_run: bool) -> RehearsalResult:
    final = cfg.out
    out = prepare_out(final)  # the run writes here; published to final once it is done
    # sidecar for `hil replay` (same form as the golden log's): what the ECU runs with, in
    # the work folder from the start, so a failed run's log replays with it too
    sidecar = {
        "scenario": cfg.scenario,
        "controller": cfg.controller,
        "seed": cfg.seed,
        "duration_s": cfg.duration_s,
        "timing": cfg.timing,
        "ecu_config": str(cfg.ecu_config) if cfg.ecu_config else None,
        "truck": cfg.truck,
    }
    (out / "candump.json").write_text(json.dumps(sidecar, indent=2) + "\n")
    log_path = out / "candump.log"
    trace_path = out / "plant_trace.npz"
    with bus_for_rehearsal(cfg.interface, cfg.channel) as choice:
        say(f"bus: {choice.describe()}")
        recorder = Recorder(choice, log_path)
        ecu = plant = None
        try:
            ecu_extra = [*cfg.ecu_extra, "--summary", str(out / "ecu_summary.json")]
            if cfg.timing == "realtime" and cfg.rt_priority:
                ecu_extra += ["--rt-priority", str(cfg.rt_priority), "--log-every-s", "1"]
            ecu = start_ecu(
                choice,
                timing=cfg.timing,
                controller=cfg.controller,
                ecu_config=cfg.ecu_config,
                extra=ecu_extra,
                stderr_path=out / "ecu.log",
            )
            # the plant starts up beside the ECU (start-up is imports: seconds natively,
            # minutes on an emulated CPU) and runs once both are on the bus
            plant_extra = list(cfg.plant_extra)
            if cfg.timing == "realtime" and cfg.rt_priority > 1:
                plant_extra += ["--rt-priority", str(cfg.rt_priority - 1)]  # below the ECU
            if cfg.duration_s is not None:
                plant_extra += ["--duration-s", str(cfg.duration_s)]
            plant = start_plant(
                choice,
                scenario=cfg.scenario,
                timing=cfg.timing,
                truck=cfg.truck,
                seed=cfg.seed,
                trace=trace_path,
                extra=(*plant_extra, "--summary", str(out / "plant_summary.json")),
                stderr_path=out / "plant.log",
                gated=True,
            )
            ecu.wait_ready(cfg.ready_timeout_s)
            plant.wait_ready(cfg.ready_timeout_s)
            plant.release()
            code = _wait_for_plant(
                plant,
                ecu,
                out / "ecu.log",
                lockstep=cfg.timing == "lockstep",
                ticks=recorder,
                stall_s=max(PLANT_STALL_S, cfg.ready_timeout_s / 2),
            )
            if code != 0:
                raise RuntimeError(
                    f"plant node failed ({exit_text(code)}); see {out / 'plant.log'}"
                )
            if cfg.timing == "lockstep" and ecu.wait(timeout_s=10.0) is not None:
                pass
            ecu_code = ecu.stop()
            if ecu_code != 0:
                raise RuntimeError(
                    f"ECU node {exit_text(ecu_code)} at the end of the run; see {out / 'ecu.log'}"
                )
        except RuntimeError:
            _raise_if_lost(recorder)  # a node that failed because the bus went away
            raise
        finally:
            for node in (plant, ecu):
                if node is not None:
                    node.stop()
            frames = recorder.stop()
        bus_text = choice.describe()
    ecu_summary = ecu.summary() if ecu else None
    plant_summary = plant.summary() if plant else None
    decoded = decode_log(read_log(log_path))
    table = ecu_table(decoded)
    write_csv(table, out / "ecu_outputs.csv")
    metrics = compute_metrics(
        scenario=cfg.scenario,
        controller=cfg.controller,
        timing=cfg.timing,
        bus=bus_text,
        trace_path=trace_path,
        table=table,
        truck=cfg.truck,
        ecu_summary=ecu_summary,
        plant_summary=plant_summary,
        decoded=decoded,
    )
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    if cfg.plots:
        from hil.plots import plot_rehearsal

        plot_rehearsal(
            trace_path, table, out / "plots.png", title=f"{cfg.scenario} / {cfg.controller}"
        )
    if plant_summary is not None and "trace" in plant_summary:
        # the plant named the trace where it wrote it: name it where it will be
        plant_summary["trace"] = str(final / trace_path.name)
        summary_path = out / "plant_summary.json"
        summary_path.write_text(json.dumps(plant_summary, indent=2, sort_keys=True) + "\n")
    if not publish_run:
        return RehearsalResult(out, bus_text, metrics, ecu_summary, plant_summary, frames)
    publish(out, final)
    return RehearsalResult(final, bus_text, metrics, ecu_summary, plant_summary, frames)


#: (metrics section, key, label, unit, scale): the rows ``hil demo`` prints, each value
#: times its scale (the position error as a percentage of the gap, as every page quotes it)
COMPARE_ROWS = (
    ("control", "time_to_contact_s", "time to contact", "s", 1.0),
    ("control", "impact_speed_rad_s", "impact speed", "rad/s", 1.0),
    ("control", "post_contact_pp_torque_nm", "post-contact p-p torque", "Nm", 1.0),
    ("control", "post_contact_pp_wheel_speed_rad_s", "post-contact p-p wheel speed", "rad/s", 1.0),
    ("control", "t90_s", "t90", "s", 1.0),
    ("control", "max_jerk_m_s3", "max jerk", "m/s³", 1.0),
    ("observer", "position_rms_fraction_of_gap", "position RMS error / gap", "%", 100.0),
    ("observer", "contact_delay_cycles", "contact delay", "cycles", 1.0),
)


def comparison_table(results: dict[str, dict[str, Any]]) -> str:
    names = list(results)
    head = f"{'metric':<38}" + "".join(f"{n:>12}" for n in names)
    lines = [head, "-" * len(head)]
    for section, key, label, unit, scale in COMPARE_ROWS:
        cells = []
        for n in names:
            v = results[n].get(section, {}).get(key)
            number = isinstance(v, int | float) and not isinstance(v, bool)
            cells.append(f"{v * scale:>12.4g}" if number else f"{'-':>12}")
        lines.append(f"{label + ' [' + unit + ']':<38}" + "".join(cells))
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------
# CLI: `hil rehearse` and `hil demo`


def _add_common(p: Any) -> None:
    from dbc.bus import add_bus_arguments

    p.add_argument("--scenario", default=DEFAULT_SCENARIO, help="bundled name or TOML file")
    p.add_argument("--truck", help="bundled truck name or TOML file (default: the scenario's)")
    p.add_argument("--ecu-config", type=Path, help="ECU TOML (default: bundled calibration)")
    p.add_argument("--timing", choices=("lockstep", "realtime"), default="lockstep")
    p.add_argument(
        "--seed", type=non_negative_int, help="sensor-noise seed (default: the scenario's)"
    )
    p.add_argument(
        "--duration-s",
        type=duration_s,
        help=f"override the scenario duration ({MIN_DURATION_S:g} .. {MAX_DURATION_S:g} s)",
    )
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument(
        "--rt-priority",
        type=whole_number(0, 99),
        default=10,
        help="real time: run the ECU SCHED_FIFO at this priority when permitted (0: off)",
    )
    p.add_argument(
        "--ready-timeout-s",
        type=positive_seconds,
        default=120.0,
        help="wall time each node may take to start (default 120 s; more on an emulated CPU)",
    )
    add_bus_arguments(
        p,
        default="Default: vcan0 if up, else a python-can-remote broker this command starts "
        "on 127.0.0.1 (a free port) and stops; python-can's configuration and CAN_* "
        "environment are not read here (they are for ecu run and plant-sim node).",
    )


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "rehearse",
        help="plant and ECU as separate processes on a bus; log, metrics, plots",
        description=__doc__,
        formatter_class=__import__("argparse").RawDescriptionHelpFormatter,
    )
    _add_common(p)
    p.add_argument(
        "--controller",
        choices=("observer", "baseline", "oracle"),
        help="the ECU's controller (default observer; not with --compare)",
    )
    p.add_argument(
        "--compare",
        action="store_true",
        help="run observer and baseline on the same scenario and print a comparison",
    )
    p.add_argument("--out", type=Path, default=Path("out/rehearsal"), help="output folder")
    p.set_defaults(func=_rehearse_cmd)
    d = subparsers.add_parser(
        "demo",
        help="the README's main command: observer vs baseline on the default scenario",
    )
    _add_common(d)
    d.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    d.set_defaults(func=_demo_cmd, compare=True, controller="observer")


def _config(args: Any, controller: str, out: Path) -> RehearsalConfig:
    return RehearsalConfig(
        out=out,
        scenario=args.scenario,
        truck=args.truck,
        ecu_config=args.ecu_config,
        controller=controller,
        timing=args.timing,
        interface=args.interface,
        channel=args.channel,
        seed=args.seed,
        duration_s=args.duration_s,
        plots=not args.no_plots,
        rt_priority=args.rt_priority,
        ready_timeout_s=args.ready_timeout_s,
    )


def _figure(value: float | None, decimals: int) -> str:
    """A metric for the console: ``decimals`` places, "-" where metrics.json has null
    (no contact, no t90 in the run), as in the comparison table."""
    return "-" if value is None else f"{value:.{decimals}f}"


def _print_result(result: RehearsalResult, pending: Path | None = None) -> None:
    """The run's figures; ``pending``: where the run goes once its pair has finished
    (``--compare``), named instead of its work folder, which is gone by then."""
    m = result.metrics
    loop = m.get("loop_timing", {})
    if pending is None:
        print(f"wrote {result.out}/ ({result.frames_logged} frames in candump.log)")
    else:
        print(f"recorded {result.frames_logged} frames; {pending}/ once both runs finish")
    c = m["control"]
    print(
        f"  time to contact {_figure(c['time_to_contact_s'], 3)} s, "
        f"impact {_figure(c['impact_speed_rad_s'], 2)} rad/s, "
        f"p-p torque {_figure(c['post_contact_pp_torque_nm'], 0)} Nm, "
        f"t90 {_figure(c['t90_s'], 3)} s"
    )
    if loop.get("timing_mode") == "realtime":
        print(
            f"  loop: lag p99 {loop['lag']['p99_ms']} ms, max {loop['lag']['max_ms']} ms, "
            f"overruns {loop['overruns']}"
        )


def _rehearse_cmd(args: Any) -> int:
    if not args.compare:
        result = rehearse(_config(args, args.controller or "observer", args.out))
        _print_result(result)
        return 0
    if args.controller is not None:
        raise RuntimeError(
            f"--compare runs the observer and the baseline controllers: --controller "
            f"{args.controller} does not go with it"
        )
    return _compare(args)


def _compare(args: Any) -> int:
    """Observer, then baseline, each into its own folder under ``--out``; the pair and
    comparison.json replace the previous ones together, once both runs have finished (a
    failure in the second leaves the previous pair as it was)."""
    out = args.out.resolve()
    results: dict[str, dict[str, Any]] = {}
    finished: list[tuple[Path, Path]] = []  # (work folder, where it goes)
    with folder_lock(out):
        for controller in ("observer", "baseline"):
            print(f"--- {controller}")
            result = rehearse(_config(args, controller, out / controller), publish_run=False)
            _print_result(result, pending=out / controller)  # the pair is moved in below
            results[controller] = result.metrics
            finished.append((result.out, out / controller))
        for work, final in finished:
            publish(work, final)
        (out / "comparison.json").write_text(json.dumps(results, indent=2, sort_keys=True))
    print(f"both finished: moved into {out / 'observer'}/ and {out / 'baseline'}/")
    print()
    print(f"{args.scenario}, {args.timing}: observer-based vs production two-ramp baseline")
    print(comparison_table(results))
    return 0


def _demo_cmd(args: Any) -> int:
    return _compare(args)
