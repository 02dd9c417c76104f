"""The ECU loop with a fake clock and bus: absolute deadlines, overruns, lag, sd_notify."""

from __future__ import annotations

import io
import math
import os
import socket
from pathlib import Path

import pytest

from dbc.codec import Eec1Record, create_eec1, create_sim_tick
from ecu.loop import (
    Histogram,
    LoopConfig,
    LoopTiming,
    SdNotify,
    StopFlag,
    run_lockstep,
    run_realtime,
    set_realtime_priority,
    watchdog_interval_s,
)
from ecu.run_command import build_shell


class FakeClock:
    """Monotonic time that only moves when the loop waits or works."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


class FakeBus:
    """recv(timeout) advances the fake clock by the timeout; the step 'costs' work_s."""

    def __init__(self, clock: FakeClock, work_s: dict[int, float] | None = None) -> None:
        self.clock = clock
        self.sent: list[tuple[float, int]] = []
        self.work_s = work_s or {}
        self.inbox: list = []

    def recv(self, timeout: float | None):
        if self.inbox:
            return self.inbox.pop(0)
        self.clock.now += max(timeout or 0.0, 0.0)
        return None

    def send(self, msg) -> bool:
        n = len(self.sent) // 2
        if len(self.sent) % 2 == 1:  # after the status frame of cycle n, the step's cost
            self.clock.now += self.work_s.get(n, 0.0)
        self.sent.append((self.clock.now, msg.arbitration_id))
        return True


@pytest.fixture(scope="module")
def shell_factory():
    return lambda: build_shell(None, "observer")


def test_histogram_quantiles_to_one_bin():
    h = Histogram()
    for v in [0.001] * 98 + [0.004, 0.009]:
        h.add(v)
    assert h.count == 100
    assert h.quantile_s(0.5) == pytest.approx(0.001, abs=1e-4)
    assert h.quantile_s(0.99) == pytest.approx(0.004, abs=1e-4)
    assert h.max_s == pytest.approx(0.009)
    assert Histogram().quantile_s(0.99) == 0.0


def test_realtime_keeps_absolute_deadlines_without_drift(shell_factory):
    clock = FakeClock()
    bus = FakeBus(clock, work_s={k: 0.003 for k in range(50)})
    timing = run_realtime(
        bus,
        shell_factory(),
        LoopConfig(max_cycles=50, log_every_s=0, freeze_gc=False),
        StopFlag(),
        clock=clock,
    )
    assert timing.cycles == 50
    assert timing.overruns == 0
    requests = [t for t, arb in bus.sent[::2]]
    # every cycle starts on its own deadline k x 10 ms, whatever the work took
    for k, t in enumerate(requests):
        assert t == pytest.approx(100.0 + k * 0.01, abs=1e-9)


def test_realtime_counts_an_overrun_and_skips_missed_deadlines(shell_factory):
    clock = FakeClock()
    bus = FakeBus(clock, work_s={5: 0.025})  # cycle 5 ends at 75 ms: deadlines 6, 7 are gone
    shell = shell_factory()
    timing = run_realtime(
        bus,
        shell,
        LoopConfig(max_cycles=20, log_every_s=0, freeze_gc=False),
        StopFlag(),
        clock=clock,
    )
    assert timing.overruns == 1
    assert timing.skipped_deadlines == 2
    # the phase is kept: cycle numbers jump, time = cycle x period stays true
    assert shell.last_cycle >= 19
    starts = [t for t, _ in bus.sent[::2]]
    assert starts[6] == pytest.approx(100.0 + 8 * 0.01, abs=1e-9)


def test_stop_flag_ends_the_loop_before_the_next_cycle(shell_factory):
    clock = FakeClock()
    stop = StopFlag()
    bus = FakeBus(clock)
    original = bus.send

    def send_then_stop(msg):
        if len(bus.sent) >= 5:
            stop.requested = True
        return original(msg)

    bus.send = send_then_stop
    timing = run_realtime(
        bus, shell_factory(), LoopConfig(log_every_s=0, freeze_gc=False), stop, clock=clock
    )
    assert timing.cycles == 3


def test_lockstep_steps_once_per_tick_and_ignores_repeated_ticks(shell_factory):
    clock = FakeClock()
    bus = FakeBus(clock)
    bus.inbox = [
        create_sim_tick(cycle=0),
        create_sim_tick(cycle=0),  # a start-up tick sent again: ignored
        create_sim_tick(cycle=1),
        create_sim_tick(cycle=2, end_of_run=True),
    ]
    timing = run_lockstep(
        bus, shell_factory(), LoopConfig(freeze_gc=False), StopFlag(), clock=clock
    )
    assert timing.cycles == 3
    assert len(bus.sent) == 6  # request + status per tick


def test_sd_notify_sends_datagrams(tmp_path: Path):
    path = str(tmp_path / "notify.sock")
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(path)
    try:
        notifier = SdNotify(path)
        assert notifier.enabled
        assert notifier.notify("READY=1")
        assert notifier.notify("WATCHDOG=1")
        assert server.recv(64) == b"READY=1"
        assert server.recv(64) == b"WATCHDOG=1"
        notifier.close()
    finally:
        server.close()
    assert not SdNotify("").enabled
    assert SdNotify("").notify("READY=1") is False


def test_watchdog_is_fed_only_from_a_healthy_loop(tmp_path: Path, monkeypatch, shell_factory):
    path = str(tmp_path / "wd.sock")
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(path)
    server.setblocking(False)
    monkeypatch.setenv("WATCHDOG_USEC", "40000")  # 40 ms -> notify every 20 ms
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    clock = FakeClock()
    bus = FakeBus(clock, work_s={k: 0.025 for k in range(5, 100)})  # late from cycle 5 on
    shell = shell_factory()
    try:
        run_realtime(
            bus,
            shell,
            LoopConfig(max_cycles=60, log_every_s=0, freeze_gc=False),
            StopFlag(),
            clock=clock,
            notifier=SdNotify(path),
        )
        got = []
        while True:
            try:
                got.append(server.recv(64))
            except BlockingIOError:
                break
    finally:
        server.close()
    assert got and set(got) == {b"WATCHDOG=1"}
    assert len(got) <= 3  # only the first, healthy cycles fed it; the overrunning loop never did


def test_realtime_priority_message_is_one_clear_line():
    text = set_realtime_priority(10)
    assert text.startswith("real-time scheduling:")
    assert "\n" not in text
    if hasattr(os, "sched_setscheduler") and os.sched_getscheduler(0) == os.SCHED_FIFO:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def test_timing_summary_has_the_documented_keys():
    t = LoopTiming(0.01, "realtime")
    t.cycle_started(1.0, 1.0002)
    t.cycle_done(1.0002, 1.0010)
    s = t.summary()
    for key in ("cycles", "overruns", "late_cycles", "lag", "interval_jitter", "work"):
        assert key in s
    assert set(s["lag"]) == {"p50_ms", "p99_ms", "max_ms", "mean_ms"}


def test_a_lockstep_ecu_whose_plant_went_quiet_says_so_once(shell_factory):
    """Ticks, then silence with no EndOfRun (the plant died): one line after 5 s, then it
    waits on until --idle-exit-s, which stops it."""
    clock = FakeClock()
    bus = FakeBus(clock)
    bus.inbox = [create_sim_tick(cycle=0), create_sim_tick(cycle=1)]
    log = io.StringIO()
    config = LoopConfig(freeze_gc=False, idle_exit_s=30.0)
    timing = run_lockstep(bus, shell_factory(), config, StopFlag(), clock=clock, log=log)
    assert timing.cycles == 2
    lines = log.getvalue().splitlines()
    assert lines == [
        "ecu: no SimTick for 5 s since cycle 1 and no EndOfRun: is the plant still running? "
        "(waiting; --idle-exit-s stops)",
        "ecu: no SimTick for 30.0 s: stopping",
    ]
    assert timing.plant_silent_after == 1  # ecu run ends in an error on it, not "end"


def test_an_idle_exit_with_no_run_under_way_is_no_silent_plant(shell_factory):
    """--idle-exit-s on a bus no plant ever ticked, or after an EndOfRun (--keep-running):
    a quiet bus, not a plant that died mid-run."""
    clock = FakeClock()
    config = LoopConfig(freeze_gc=False, idle_exit_s=30.0)
    timing = run_lockstep(FakeBus(clock), shell_factory(), config, StopFlag(), clock=clock)
    assert timing.cycles == 0 and timing.plant_silent_after is None
    bus = FakeBus(clock)
    bus.inbox = [create_sim_tick(cycle=k, end_of_run=k == 2) for k in range(3)]
    config = LoopConfig(freeze_gc=False, exit_on_end_of_run=False, idle_exit_s=30.0)
    timing = run_lockstep(bus, shell_factory(), config, StopFlag(), clock=clock)
    assert timing.cycles == 3 and timing.plant_silent_after is None


def test_a_lockstep_ecu_under_a_real_time_plant_says_so_once_and_answers_on(shell_factory):
    clock = FakeClock()
    bus = FakeBus(clock)
    bus.inbox = [create_sim_tick(cycle=k, lockstep=False, end_of_run=k == 2) for k in range(3)]
    log = io.StringIO()
    timing = run_lockstep(
        bus, shell_factory(), LoopConfig(freeze_gc=False), StopFlag(), clock=clock, log=log
    )
    assert timing.cycles == 3
    assert log.getvalue().splitlines() == [
        "ecu: the plant runs in real time (its SimTick says so) and does not wait for this "
        "lockstep ECU: start both with the same --timing",
        "ecu: end of run at cycle 2",
    ]


def test_a_lost_bus_ends_either_loop(shell_factory):
    class LostBus(FakeBus):
        lost = "the broker closed the connection (Status: 1006)"

    clock = FakeClock()
    for run in (run_lockstep, run_realtime):
        bus = LostBus(clock)
        timing = run(bus, shell_factory(), LoopConfig(freeze_gc=False), StopFlag(), clock=clock)
        assert timing.cycles == 0 and bus.sent == []


def test_a_lockstep_ecu_kept_running_serves_a_second_run_without_a_dead_plant_note(
    shell_factory,
):
    """--keep-running: the first run ends on EndOfRun, the plant is quiet until the next
    one starts at cycle 0. The quiet is no plant that died, and the next run is answered."""
    clock = FakeClock()
    bus = FakeBus(clock)
    run = [create_sim_tick(cycle=k, end_of_run=k == 2) for k in range(3)]
    bus.inbox = list(run)
    log = io.StringIO()
    config = LoopConfig(freeze_gc=False, exit_on_end_of_run=False, idle_exit_s=30.0)
    shell = shell_factory()
    timing = run_lockstep(bus, shell, config, StopFlag(), clock=clock, log=log)
    bus.inbox = list(run)
    timing2 = run_lockstep(bus, shell, config, StopFlag(), clock=clock, log=log)
    assert (timing.cycles, timing2.cycles) == (3, 3)
    each = [
        "ecu: end of run at cycle 2; serving the next run",
        "ecu: no SimTick for 30.0 s: stopping",
    ]
    assert log.getvalue().splitlines() == each * 2


def _eec1(rpm: float):
    return create_eec1(
        driver_demand_torque_pct=10.0, actual_engine_torque_pct=10.0, engine_speed_rpm=rpm
    )


def test_lockstep_frames_belong_to_the_tick_that_follows_them(shell_factory):
    """Frames are held until the next SimTick and read as that cycle's, however late in
    the run: cycle 50's engine speed is a fresh sample at cycle 50."""
    clock = FakeClock()
    bus = FakeBus(clock)
    bus.inbox = [create_sim_tick(cycle=k) for k in range(50)]
    bus.inbox += [_eec1(1200.0), create_sim_tick(cycle=50, end_of_run=True)]
    shell = shell_factory()
    run_lockstep(bus, shell, LoopConfig(freeze_gc=False), StopFlag(), clock=clock)
    assert shell.decoder.read(Eec1Record, 0.5).health.age_s == 0.0
    assert shell.parser.inputs(0.5).engine_speed_rad_s == pytest.approx(1200.0 * math.pi / 30)


class _TimedBus(FakeBus):
    """Frames that arrive at given clock times while the loop waits in recv."""

    def __init__(
        self,
        clock: FakeClock,
        arrivals: list[tuple[float, object]],
        work_s: dict[int, float] | None = None,
    ) -> None:
        super().__init__(clock, work_s)
        self.arrivals = arrivals

    def recv(self, timeout: float | None):
        if self.arrivals and self.arrivals[0][0] <= self.clock.now + (timeout or 0.0):
            t, msg = self.arrivals.pop(0)
            self.clock.now = max(self.clock.now, t)
            return msg
        self.clock.now += max(timeout or 0.0, 0.0)
        return None


def test_realtime_frames_are_stamped_with_the_cycle_they_arrive_in(shell_factory):
    """A frame arriving 5 ms into the wait for cycle 2's deadline is that cycle's sample
    (age 0 at cycle 2), not one from the future or the past."""
    clock = FakeClock()
    bus = _TimedBus(clock, [(100.015, _eec1(1500.0))])
    shell = shell_factory()
    run_realtime(
        bus,
        shell,
        LoopConfig(max_cycles=3, log_every_s=0, freeze_gc=False),
        StopFlag(),
        clock=clock,
    )
    assert shell.decoder.read(Eec1Record, 0.02).health.age_s == pytest.approx(0.0, abs=1e-12)
    assert shell.decoder.read(Eec1Record, 0.03).health.age_s == pytest.approx(0.01)


def test_the_watchdog_is_fed_at_half_its_timeout_and_only_for_this_process(monkeypatch):
    monkeypatch.setenv("WATCHDOG_USEC", "40000")
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    assert watchdog_interval_s() == pytest.approx(0.02)
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid() + 1))
    assert watchdog_interval_s() is None  # another process's watchdog
    monkeypatch.delenv("WATCHDOG_USEC")
    assert watchdog_interval_s() is None


def test_frames_queued_when_a_full_length_cycle_ends_are_the_next_cycles(shell_factory):
    """Cycle 0's work takes the whole period (no overrun): the frame that came in during
    it is drained at cycle 1's deadline and read as cycle 1's, not a cycle later."""
    clock = FakeClock()
    bus = _TimedBus(clock, [(100.005, _eec1(1500.0))], work_s={0: 0.01})
    shell = shell_factory()
    timing = run_realtime(
        bus,
        shell,
        LoopConfig(max_cycles=3, log_every_s=0, freeze_gc=False),
        StopFlag(),
        clock=clock,
    )
    assert timing.overruns == 0
    assert shell.decoder.read(Eec1Record, 0.02).health.age_s == pytest.approx(0.01)


@pytest.mark.parametrize(
    ("arrivals", "lines"),
    [
        # a frame in each cycle to 200, then none (the plant killed): said once, 5 s on
        (
            [(100.0 + 0.01 * k + 0.001, "eec1") for k in range(200)],
            [
                "ecu: no frame received for 5 s since cycle 200: is the plant still running? "
                "(inputs stale: no request, the actuator engages the clutch)"
            ],
        ),
        # nothing ever: said once
        (
            [],
            [
                "ecu: no frame received in the first 5 s: is the plant (or the truck's bus) "
                "there? (no inputs: no request, the actuator keeps the clutch engaged)"
            ],
        ),
        # a frame every 4 s: never 5 s of silence
        ([(100.0 + 4.0 * k + 0.001, "eec1") for k in range(3)], []),
    ],
)
def test_a_real_time_ecu_that_hears_nothing_for_5_s_says_so_once(
    shell_factory, arrivals: list[tuple[float, str]], lines: list[str]
) -> None:
    """A real-time ECU runs on in fallback when its inputs stop (as on the truck); a killed
    plant showed only as 'mode fallback' in the status lines, which say no why."""
    clock = FakeClock()
    bus = _TimedBus(clock, [(t, _eec1(1200.0)) for t, _ in arrivals])
    log = io.StringIO()
    config = LoopConfig(max_cycles=1200, log_every_s=0, freeze_gc=False)
    run_realtime(bus, shell_factory(), config, StopFlag(), clock=clock, log=log)
    assert log.getvalue().splitlines() == lines
