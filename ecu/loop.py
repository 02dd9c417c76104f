"""The ECU's fixed-rate loop: the only ECU code that reads a clock.

Two timing modes drive the same :class:`ecu.shell.EcuShell`:

* **real time** (:func:`run_realtime`): absolute deadlines ``next += period`` (no drift,
  openpilot ``Ratekeeper`` pattern). While waiting for the next deadline the loop blocks
  in ``bus.recv`` so frames are drained as they arrive; at each deadline it steps the pure
  core once and sends one request and one status frame. The cycle number is the number of
  periods since start (missed deadlines are skipped and counted, never caught up in a
  burst), so the decision path sees time = cycle x period, never the wall clock.
* **lockstep** (:func:`run_lockstep`): the plant is the clock master. Frames are buffered
  until ``SimTick(cycle=k)``; then they are fed with time k x period, the core steps, and
  the request and status frames go out. Bit-for-bit repeatable whatever the machine load.

Timing figures (real time only; lockstep reports zeros):

* *lag*: how late a cycle started behind its absolute deadline, ms;
* *interval jitter*: |start(k) - start(k-1) - period|, ms;
* *overrun*: a cycle whose frames went out after the next deadline had already passed
  (the deadline was missed), plus every deadline skipped because of it.

Both distributions are kept in fixed 0.05 ms histograms (no allocation per cycle, any run
length); p50/p99/max come from them.

Also here: ``gc.freeze()`` after start-up, SIGINT/SIGTERM -> clean stop, optional
SCHED_FIFO, and systemd's ``sd_notify`` (READY=1, WATCHDOG=1 only from a healthy loop).
"""

from __future__ import annotations

import gc
import json
import os
import signal
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from types import FrameType
from typing import Any, TextIO

import can

from dbc.children import print_to_parent
from ecu.shell import EcuShell, is_sim_tick, parse_sim_tick

HISTOGRAM_BIN_S = 0.00005
HISTOGRAM_BINS = 2000  # 0 .. 100 ms, last bin collects everything above

#: A cycle starting later than this behind its deadline is a "missed deadline" in the
#: acceptance sense (docs/runtime.md); overruns are the stricter "next deadline passed".
LATE_THRESHOLD_S = 0.005

#: Longest sleep taken when ``recv`` returns early without a frame (bus error).
_SPIN_GUARD_S = 0.001


class Histogram:
    """Fixed-bin histogram of non-negative durations (s); quantiles to one bin width."""

    __slots__ = ("bins", "count", "max_s", "sum_s")

    def __init__(self) -> None:
        self.bins = [0] * HISTOGRAM_BINS
        self.count = 0
        self.max_s = 0.0
        self.sum_s = 0.0

    def add(self, value_s: float) -> None:
        value_s = max(value_s, 0.0)
        index = int(value_s / HISTOGRAM_BIN_S)
        self.bins[index if index < HISTOGRAM_BINS else HISTOGRAM_BINS - 1] += 1
        self.count += 1
        self.sum_s += value_s
        if value_s > self.max_s:
            self.max_s = value_s

    def quantile_s(self, q: float) -> float:
        """Upper edge of the bin holding quantile ``q`` (0..1); 0 when empty."""
        if self.count == 0:
            return 0.0
        target = q * self.count
        seen = 0
        for index, n in enumerate(self.bins):
            seen += n
            if seen >= target and n:
                return min((index + 1) * HISTOGRAM_BIN_S, self.max_s)
        return self.max_s

    def summary_ms(self) -> dict[str, float]:
        mean = self.sum_s / self.count if self.count else 0.0
        return {
            "p50_ms": round(self.quantile_s(0.50) * 1e3, 3),
            "p99_ms": round(self.quantile_s(0.99) * 1e3, 3),
            "max_ms": round(self.max_s * 1e3, 3),
            "mean_ms": round(mean * 1e3, 3),
        }


@dataclass
class LoopTiming:
    """What the loop measured; ``summary()`` is the JSON the ECU prints at the end."""

    period_s: float
    mode: str
    cycles: int = 0
    overruns: int = 0
    skipped_deadlines: int = 0
    late_cycles: int = 0  # started > LATE_THRESHOLD_S behind the deadline
    lag: Histogram = field(default_factory=Histogram)
    interval_jitter: Histogram = field(default_factory=Histogram)
    work: Histogram = field(default_factory=Histogram)
    last_lag_s: float = 0.0
    # lockstep: the last cycle of a run whose plant went silent without EndOfRun, when
    # --idle-exit-s stopped the ECU on that silence (the plant died mid-run); else None
    plant_silent_after: int | None = None
    _last_start_s: float | None = None

    def cycle_started(self, deadline_s: float, now_s: float) -> None:
        lag = now_s - deadline_s
        self.last_lag_s = lag
        self.lag.add(lag)
        if lag > LATE_THRESHOLD_S:
            self.late_cycles += 1
        if self._last_start_s is not None:
            self.interval_jitter.add(abs(now_s - self._last_start_s - self.period_s))
        self._last_start_s = now_s

    def cycle_done(self, start_s: float, end_s: float) -> None:
        self.cycles += 1
        self.work.add(end_s - start_s)

    def summary(self) -> dict[str, Any]:
        return {
            "timing_mode": self.mode,
            "period_ms": round(self.period_s * 1e3, 3),
            "cycles": self.cycles,
            "overruns": self.overruns,
            "skipped_deadlines": self.skipped_deadlines,
            "late_cycles": self.late_cycles,
            "late_threshold_ms": LATE_THRESHOLD_S * 1e3,
            "lag": self.lag.summary_ms(),
            "interval_jitter": self.interval_jitter.summary_ms(),
            "work": self.work.summary_ms(),
        }


# ---------------------------------------------------------------------------------------
# Process set-up


class StopFlag:
    """Set by SIGINT/SIGTERM; the loop finishes its cycle and shuts down cleanly."""

    def __init__(self) -> None:
        self.requested = False
        self.signal_name = ""

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)

    def _handle(self, signum: int, _frame: FrameType | None) -> None:
        self.requested = True
        self.signal_name = signal.Signals(signum).name


def set_realtime_priority(priority: int) -> str:
    """Try SCHED_FIFO at ``priority``; return one line saying what happened."""
    if not hasattr(os, "sched_setscheduler"):
        return "real-time scheduling: not supported on this OS, running SCHED_OTHER"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        return (
            f"real-time scheduling: SCHED_FIFO {priority} not permitted (needs CAP_SYS_NICE or "
            "LimitRTPRIO, see deploy/); running SCHED_OTHER"
        )
    except OSError as exc:
        return f"real-time scheduling: SCHED_FIFO {priority} failed ({exc}); running SCHED_OTHER"
    return f"real-time scheduling: SCHED_FIFO priority {priority}"


def lock_memory() -> str:
    """mlockall(MCL_CURRENT | MCL_FUTURE) so page faults cannot stall the loop; one line."""
    import ctypes
    import ctypes.util

    name = ctypes.util.find_library("c")
    if not name:
        return "memory lock: libc not found, pages stay swappable"
    libc = ctypes.CDLL(name, use_errno=True)
    mcl_current, mcl_future = 1, 2
    if libc.mlockall(mcl_current | mcl_future) != 0:
        err = ctypes.get_errno()
        return (
            f"memory lock: mlockall failed ({os.strerror(err)}; raise LimitMEMLOCK, see "
            "deploy/), pages stay swappable"
        )
    return "memory lock: all current and future pages locked"


class SdNotify:
    """systemd notification over ``$NOTIFY_SOCKET`` (unix datagram); a no-op without it."""

    def __init__(self, address: str | None = None) -> None:
        address = os.environ.get("NOTIFY_SOCKET") if address is None else address
        self._sock: socket.socket | None = None
        self._address = ""
        if address:
            # a leading '@' names an abstract socket (NUL byte on the wire)
            self._address = "\0" + address[1:] if address.startswith("@") else address
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            self._sock.setblocking(False)

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, state: str) -> bool:
        if self._sock is None:
            return False
        try:
            self._sock.sendto(state.encode(), self._address)
        except OSError:
            return False
        return True

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def watchdog_interval_s() -> float | None:
    """Half the systemd watchdog timeout ($WATCHDOG_USEC), as sd_watchdog_enabled advises."""
    usec = os.environ.get("WATCHDOG_USEC")
    pid = os.environ.get("WATCHDOG_PID")
    if not usec or (pid and int(pid) != os.getpid()):
        return None
    return int(usec) / 2e6


# ---------------------------------------------------------------------------------------
# Loops


@dataclass
class LoopConfig:
    period_s: float = 0.01
    log_every_s: float = 10.0  # one status line per this many seconds (0: never)
    max_cycles: int | None = None  # real time: stop after this many cycles (None: run on)
    exit_on_end_of_run: bool = True  # lockstep: stop after SimTick EndOfRun
    idle_exit_s: float | None = None  # lockstep: stop when no tick came for this long
    freeze_gc: bool = True


#: lockstep: after ticks came, this long without one (and no EndOfRun) is said once
SILENT_PLANT_NOTE_S = 5.0


#: real time: this long without a single frame received is said once (per silence)
SILENT_BUS_NOTE_S = 5.0


def _silent_bus_line(heard: int | None) -> str:
    """The note of a real-time ECU that has received nothing for SILENT_BUS_NOTE_S."""
    if heard is None:
        return (
            f"no frame received in the first {SILENT_BUS_NOTE_S:g} s: is the plant (or the "
            "truck's bus) there? (no inputs: no request, the actuator keeps the clutch engaged)"
        )
    return (
        f"no frame received for {SILENT_BUS_NOTE_S:g} s since cycle {heard}: is the plant "
        "still running? (inputs stale: no request, the actuator engages the clutch)"
    )


def _log(stream: TextIO, text: str) -> None:
    print(f"ecu: {text}", file=stream, flush=True)


def _bus_lost(bus: Any) -> bool:
    """Whether the bus is gone for good (:attr:`dbc.SafeBus.lost`: the caller reports it)."""
    return getattr(bus, "lost", None) is not None


def _send_all(bus: Any, frames: list[can.Message]) -> None:
    for frame in frames:
        bus.send(frame)


def run_realtime(
    bus: Any,
    shell: EcuShell,
    config: LoopConfig,
    stop: StopFlag,
    *,
    clock: Callable[[], float] = time.monotonic,
    notifier: SdNotify | None = None,
    log: TextIO = sys.stderr,
) -> LoopTiming:
    """Run the wall-clock paced loop until stopped; returns the timing record.

    ``bus`` needs ``recv(timeout_s)`` and ``send(msg)`` (a :class:`dbc.SafeBus`).
    """
    period = config.period_s
    timing = LoopTiming(period, "realtime")
    watchdog = watchdog_interval_s() if notifier is not None and notifier.enabled else None
    next_watchdog = 0.0
    if config.freeze_gc:
        gc.collect()
        gc.freeze()
    cycle = 0
    start = clock()
    deadline = start
    next_log = start + config.log_every_s if config.log_every_s > 0 else float("inf")
    heard: int | None = None  # the cycle of the last frame received (None: none yet)
    said_silent = False
    while not stop.requested and not _bus_lost(bus):
        # wait for the deadline, draining frames as they arrive (stamped with this cycle)
        while True:
            remaining = deadline - clock()
            if remaining <= 0.0:
                break
            msg = bus.recv(remaining)
            if msg is not None:
                heard, said_silent = cycle, False
                shell.ingest(msg, cycle * period)
            elif deadline - clock() > _SPIN_GUARD_S:
                # recv gave up early (bus error): never spin, least of all at SCHED_FIFO
                time.sleep(min(deadline - clock(), _SPIN_GUARD_S))
            if stop.requested:
                break
        if stop.requested:
            break
        # drain whatever is still queued without waiting
        while (msg := bus.recv(0.0)) is not None:
            heard, said_silent = cycle, False
            shell.ingest(msg, cycle * period)
        if not said_silent and (cycle - (heard or 0)) * period >= SILENT_BUS_NOTE_S - 1e-9:
            said_silent = True
            _log(log, _silent_bus_line(heard))
        now = clock()
        timing.cycle_started(deadline, now)
        frames = shell.step(cycle, lag_s=timing.last_lag_s, overruns=timing.overruns)
        _send_all(bus, frames)
        end = clock()
        timing.cycle_done(now, end)
        next_deadline = deadline + period
        overran = end > next_deadline
        if overran:
            # missed: go to the first deadline still ahead (no catch-up burst), keep the phase
            advance = int((end - deadline) / period) + 1
            timing.overruns += 1
            timing.skipped_deadlines += advance - 1
            cycle += advance
            deadline += advance * period
        else:
            cycle += 1
            deadline = next_deadline
        # the watchdog is fed only by cycles that met their deadline (a step that raises
        # ends the loop: the process stops, and its watchdog with it)
        healthy = not overran and timing.last_lag_s < period
        if watchdog is not None and notifier is not None and healthy and end >= next_watchdog:
            notifier.notify("WATCHDOG=1")
            next_watchdog = end + watchdog
        if end >= next_log:
            s = timing.summary()
            _log(
                log,
                f"cycle {cycle} lag p99 {s['lag']['p99_ms']} ms max {s['lag']['max_ms']} ms "
                f"overruns {timing.overruns} mode {shell.last_mode_name}",
            )
            next_log += config.log_every_s
        if config.max_cycles is not None and cycle >= config.max_cycles:
            break
    return timing


def run_lockstep(
    bus: Any,
    shell: EcuShell,
    config: LoopConfig,
    stop: StopFlag,
    *,
    clock: Callable[[], float] = time.monotonic,
    log: TextIO = sys.stderr,
) -> LoopTiming:
    """Step once per SimTick from the plant; returns when EndOfRun, idle or stopped."""
    timing = LoopTiming(config.period_s, "lockstep")
    if config.freeze_gc:
        gc.collect()
        gc.freeze()
    last_tick = clock()
    ticked = warned = told_real_time = False
    while not stop.requested and not _bus_lost(bus):
        asked = clock()
        msg = bus.recv(0.2)
        if msg is None:
            if _bus_lost(bus):
                break
            if clock() - asked < 0.1:
                time.sleep(0.01)  # recv gave up early (bus error): do not spin
            silent = clock() - last_tick
            if config.idle_exit_s is not None and silent > config.idle_exit_s:
                _log(log, f"no SimTick for {config.idle_exit_s} s: stopping")
                if ticked:  # a run was under way: its plant died, not a quiet bus
                    timing.plant_silent_after = shell.last_cycle
                break
            if ticked and not warned and silent > SILENT_PLANT_NOTE_S:
                _log(
                    log,
                    f"no SimTick for {SILENT_PLANT_NOTE_S:g} s since cycle {shell.last_cycle} "
                    "and no EndOfRun: is the plant still running? (waiting; --idle-exit-s "
                    "stops)",
                )
                warned = True
            continue
        if not is_sim_tick(msg):
            shell.buffer(msg)
            continue
        last_tick = clock()
        ticked, warned = True, False
        if not told_real_time:
            tick = parse_sim_tick(msg)
            if tick is not None and not tick.lockstep:
                _log(
                    log,
                    "the plant runs in real time (its SimTick says so) and does not wait "
                    "for this lockstep ECU: start both with the same --timing",
                )
                told_real_time = True
        frames, end_of_run = shell.on_tick(msg)
        if frames:
            _send_all(bus, frames)
            timing.cycles += 1
        if end_of_run and config.exit_on_end_of_run:
            _log(log, f"end of run at cycle {shell.last_cycle}")
            break
        if end_of_run and frames:
            # --keep-running: the plant finished; its silence now is no plant that died
            _log(log, f"end of run at cycle {shell.last_cycle}; serving the next run")
            ticked = False
    return timing


def print_summary(summary: dict[str, Any], stream: TextIO | None = None) -> bool:
    """The final one-line JSON summary (last line of stdout); False when stdout's reader
    has gone (:func:`dbc.children.print_to_parent`)."""
    return print_to_parent(json.dumps(summary, sort_keys=True), stream)
