"""The ECU's CAN shell: frames -> :class:`ecu.signals.EcuInputs`, outputs -> frames. Thin.

Parse / decide / pack, as in opendbc: :class:`InputParser` turns the decoder's state into
``EcuInputs`` (SI units, None = missing), the pure core (:class:`ecu.core.Ecu`) decides,
and :func:`pack_outputs` builds the ClutchTorqueRequest and BacklashEcuStatus frames.
No clock is read here: every time is ``cycle x period`` and is passed in by the loop
(:mod:`ecu.loop`), so the same frames give the same outputs.

Evaluation only: with ``oracle=True`` the shell also subscribes to ``SimTruthBacklash``
and feeds the plant's true backlash state to the core's oracle hook. That is the one
place any ECU code reads simulation truth, and it is unreachable from a vehicle
configuration (``ecu run --controller oracle`` refuses to start without ``--bench``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import can

from dbc.codec import (
    ECU_INPUT_MESSAGES,
    ClutchRequestMode,
    CvwRecord,
    Eec1Record,
    Etc1Record,
    Etc2Record,
    InputDecoder,
    MessageRecord,
    SimTruthBacklashRecord,
    WheelSpeedRecord,
    create_backlash_ecu_status,
    create_clutch_torque_request,
    load_database,
    next_counter,
)
from dbc.codec import ControllerMode as BusControllerMode
from ecu.errors import ConfigError
from ecu.signals import EcuInputs, EcuOutputs, Fault, RequestMode

_RPM_TO_RAD_S = 2.0 * math.pi / 60.0

#: Engine reference torque (J1939 EC1 SPN 544): percent torque basis, Nm. EC1 is
#: multi-packet; a configured value is used (DESIGN.md section 4).
DEFAULT_REFERENCE_TORQUE_NM = 2400.0
#: SPN 544's range (1 Nm/bit, 0-64255 Nm) caps it; below the floor no truck engine's:
#: the EEC1 percent torques (at most 125 %) would scale to a small car engine's, and a
#: mistyped value (1e-6, 1e12) left the inputs implausible and the actuator in fallback
#: for the whole run with nothing saying why
MIN_REFERENCE_TORQUE_NM = 100.0
MAX_REFERENCE_TORQUE_NM = 64255.0
REFERENCE_TORQUE_REASON = (
    "J1939 SPN 544, the engine reference torque, spans 0-64255 Nm at 1 Nm/bit, and under "
    f"{MIN_REFERENCE_TORQUE_NM:g} Nm is no truck engine's"
)

_INPUT_FAULTS = Fault.MISSING_INPUT | Fault.STALE_INPUT | Fault.NAN_INPUT | Fault.RANGE_INPUT
_OBSERVER_FAULTS = (
    Fault.POSITION_OBSERVER_INVALID | Fault.SIZE_OBSERVER_INVALID | Fault.FILTER_RESET
)
_MAX_OVERRUN_COUNT = 250
_MAX_LAG_MS = 25.0
#: Oracle contact detection on the 1e-5 rad truth resolution (rad at the wheel side).
_ORACLE_CONTACT_TOLERANCE_RAD = 3e-5

#: Lockstep buffer bound: a cycle carries < 10 frames; a flood without ticks must not grow it.
_MAX_PENDING_FRAMES = 4096

_DB = load_database()
_TICK = _DB.message("SimTick")
_TICK_MASKED_ID = _TICK.frame_id & 0x03FFFFFF


class EcuCore(Protocol):
    """The pure step the shell drives (``ecu.core.Ecu`` satisfies it)."""

    def step(self, inputs: EcuInputs, cycle: int) -> EcuOutputs: ...


@dataclass(frozen=True, slots=True)
class SimTick:
    cycle: int
    running: bool
    end_of_run: bool
    reset: bool
    lockstep: bool  # False: sent by a real-time plant


def is_sim_tick(msg: can.Message) -> bool:
    return msg.is_extended_id and (msg.arbitration_id & 0x03FFFFFF) == _TICK_MASKED_ID


def parse_sim_tick(msg: can.Message) -> SimTick | None:
    """The tick's cycle and flags, or None if the frame is not a well-formed SimTick."""
    if not is_sim_tick(msg) or len(msg.data) != _TICK.length:
        return None
    word = int.from_bytes(msg.data, "little")
    fields = {s.name: (word >> s.start) & s.mask for s in _TICK.signals}
    return SimTick(
        cycle=fields["SimTickCycle"],
        running=bool(fields["SimTickRunning"]),
        end_of_run=bool(fields["SimTickEndOfRun"]),
        reset=bool(fields["SimTickReset"]),
        lockstep=bool(fields["SimTickLockstep"]),
    )


#: A 10 ms measurement whose last frame is older than its own period plus this many ECU
#: periods is no sample this cycle. The frames' own rate is the message's (10 ms in the
#: DBC, whatever the ECU's period); the half ECU period on top keeps a frame that a
#: real-time ECU's cycle just missed (the two nodes' clocks are not in phase, and a frame
#: a millisecond late is one cycle older) a sample rather than a gap. At the 10 ms period
#: that is 15 ms.
MEASUREMENT_SLACK_PERIODS = 0.5


class InputParser:
    """Decoder state at ``now_s`` -> EcuInputs (carstate.py's job). Stale/invalid -> None.

    The three 10 ms measurement messages (EEC1, ETC1, WheelSpeedHiRes) are samples only
    while their last accepted frame is at most their own period plus
    ``MEASUREMENT_SLACK_PERIODS`` ECU periods old (15 ms at the 10 ms period): from the
    second cycle without a frame their signals read None, so the core holds
    them for ``hold_cycles``, as no measurement for the observers, and then flags them
    STALE. The decoder alone hands the last frame's values on as OK for its whole timeout
    (10 periods, 100 ms, a whole crossing), repeated as new measurements and with no
    fault. ETC2 (100 ms) and CVW (10 s) are slow states, read as the decoder holds them.
    """

    def __init__(
        self, decoder: InputDecoder, reference_torque_nm: float, period_s: float = 0.01
    ) -> None:
        self.decoder = decoder
        self.reference_torque_nm = reference_torque_nm
        # the three share the DBC's 10 ms; an ECU faster than the frames (real time at
        # 5 ms) reads each frame twice rather than every other cycle as none
        frame_period = max(
            _DB.message(name).cycle_time_s for name in ("EEC1", "ETC1", "WheelSpeedHiRes")
        )
        self.max_age_s = frame_period + MEASUREMENT_SLACK_PERIODS * period_s

    def inputs(self, now_s: float) -> EcuInputs:
        d = self.decoder
        eec1 = d.read(Eec1Record, now_s)
        etc1 = d.read(Etc1Record, now_s)
        etc2 = d.read(Etc2Record, now_s)
        wheel = d.read(WheelSpeedRecord, now_s)
        # every 10 s, held for ten of its periods: a combination's mass does not change
        # while it drives
        cvw = d.read(CvwRecord, now_s)
        ref = self.reference_torque_nm
        engine = self._sampled(eec1)
        wheels = self._sampled(wheel)
        return EcuInputs(
            engine_speed_rad_s=_scaled(_new(eec1.engine_speed_rpm.value, engine), _RPM_TO_RAD_S),
            output_shaft_speed_rad_s=_scaled(
                _new(etc1.output_shaft_speed_rpm.value, self._sampled(etc1)), _RPM_TO_RAD_S
            ),
            wheel_speed_left_rad_s=_new(wheel.wheel_speed_left_radps.value, wheels),
            wheel_speed_right_rad_s=_new(wheel.wheel_speed_right_radps.value, wheels),
            engine_torque_nm=_scaled(_new(_actual_torque_pct(eec1), engine), ref / 100.0),
            demand_torque_nm=_scaled(
                _new(eec1.driver_demand_torque_pct.value, engine), ref / 100.0
            ),
            gear=etc2.current_gear.value,
            vehicle_mass_kg=cvw.gross_combination_vehicle_weight_kg.value,
            input_shaft_speed_rad_s=_scaled(
                _new(etc1.input_shaft_speed_rpm.value, self._sampled(etc1)), _RPM_TO_RAD_S
            ),
        )

    def _sampled(self, record: MessageRecord) -> bool:
        """Whether a measurement message's last frame is recent enough to be a sample."""
        age = record.health.age_s
        return age is not None and age <= self.max_age_s


def _new(value: float | None, fresh: bool) -> float | None:
    """``value`` if its frame is recent enough to be a sample, else None."""
    return value if fresh else None


def _actual_torque_pct(eec1: Eec1Record) -> float | None:
    """SPN 513 plus SPN 4154's eighths of a percent when the engine sends them; SPN 513
    alone (1 %) from an engine without SPN 4154 or in a frame whose SPN 4154 is invalid."""
    whole = eec1.actual_engine_torque_pct.value
    eighths = eec1.actual_engine_torque_hi_res_pct.value
    return whole if whole is None or eighths is None else whole + eighths


def _scaled(value: float | None, factor: float) -> float | None:
    return None if value is None else value * factor


def bus_controller_mode(outputs: EcuOutputs) -> BusControllerMode:
    """The status frame's coarse mode: fallback / pass-through / contact / crossing."""
    if outputs.request_mode == RequestMode.NO_REQUEST:
        if outputs.faults & (Fault.STALE_INPUT | Fault.NAN_INPUT | Fault.RANGE_INPUT):
            return BusControllerMode.FALLBACK
        return BusControllerMode.PASS_THROUGH
    return BusControllerMode.CONTACT if outputs.phase == 0 else BusControllerMode.CROSSING


def _finite_or_none(value: float, scale: float) -> float | None:
    return value * scale if math.isfinite(value) else None


def pack_outputs(
    outputs: EcuOutputs,
    *,
    counter: int,
    final_drive_ratio: float,
    lag_s: float,
    overruns: int,
    input_fault: bool = False,
) -> tuple[can.Message, can.Message]:
    """(ClutchTorqueRequest, BacklashEcuStatus) for one cycle.

    The core's estimates are at the pinion; the status frame carries them at the wheel
    side (divided by the final-drive ratio), as the DBC says. The half gap sent is the
    one the ECU uses (the size estimate once valid and sane, else the nominal), so a
    receiver can tell contact (position = +/- half gap) from the frame alone.
    """
    mode = (
        ClutchRequestMode.CONTROLLED
        if outputs.request_mode == RequestMode.ACTIVE
        else ClutchRequestMode.PASS_THROUGH
    )
    torque = outputs.clutch_request_nm if math.isfinite(outputs.clutch_request_nm) else None
    if torque is None and mode is ClutchRequestMode.CONTROLLED:
        mode = ClutchRequestMode.PASS_THROUGH  # never send a controlled request without torque
    request = create_clutch_torque_request(torque_nm=torque, mode=mode, counter=counter)
    to_wheel = 1.0 / final_drive_ratio
    status = create_backlash_ecu_status(
        controller_mode=bus_controller_mode(outputs),
        contact_side=int(outputs.contact_side),
        backlash_position_rad=_finite_or_none(outputs.fd_position_rad, to_wheel),
        backlash_half_gap_rad=_finite_or_none(outputs.fd_half_gap_rad, to_wheel),
        position_estimate_valid=bool(outputs.position_valid),
        size_estimate_valid=bool(outputs.size_valid),
        input_fault=input_fault or bool(outputs.faults & _INPUT_FAULTS),
        observer_fault=bool(outputs.faults & _OBSERVER_FAULTS),
        overrun_count=min(overruns, _MAX_OVERRUN_COUNT),
        lag_ms=min(max(lag_s * 1e3, 0.0), _MAX_LAG_MS),
    )
    return request, status


def no_request_frame(counter: int) -> can.Message:
    """The final "no request" (mode 0) frame sent on shutdown: the actuator takes over."""
    return create_clutch_torque_request(
        torque_nm=None, mode=ClutchRequestMode.PASS_THROUGH, counter=counter
    )


#: Sub-cycle fractions the position observer may integrate when a gap opens inside a
#: cycle (ecu/position_observer.py rounds them to quarters).
_WARM_UP_FRACTIONS = (0.25, 0.5, 0.75)


def warm_up_core(core: Any, gear_ratios: tuple[float, ...], mass_kg: float) -> int:
    """Start-up only: build the core's lazily cached sub-cycle matrices before the timed
    loop, so the first crossing does not compute matrix exponentials inside a 10 ms cycle
    (measured: 44 ms at the first gap opening). Pure cache fill, no state; returns the
    number of matrices built, 0 when the core offers no such cache.

    Proposed instead (ECU core): ``ReducedDriveline.prewarm`` covering these fractions.
    """
    model = getattr(core, "model", None)
    build = getattr(model, "full_matrices", None)
    if build is None:
        return 0
    n = 0
    for ratio in gear_ratios:
        for locked in (False, True):
            for fd_gap in (False, True):
                for gb_gap in (False, True):
                    for fraction in _WARM_UP_FRACTIONS:
                        build(ratio, locked, fd_gap, gb_gap, mass_kg, fraction)
                        n += 1
    return n


class OracleTruth:
    """Evaluation only: SimTruthBacklash -> the core's oracle feed (pinion frame)."""

    def __init__(self, feed: Any, final_drive_ratio: float) -> None:
        self.feed = feed
        self.final_drive_ratio = final_drive_ratio

    def update(self, decoder: InputDecoder, now_s: float) -> None:
        truth = decoder.read(SimTruthBacklashRecord, now_s)
        pos = truth.true_final_drive_position_rad.value
        gap = truth.true_final_drive_half_gap_rad.value
        if pos is None or gap is None:
            return  # keep the last truth; the run is broken anyway
        if pos >= gap - _ORACLE_CONTACT_TOLERANCE_RAD:
            side = 1
        elif pos <= -gap + _ORACLE_CONTACT_TOLERANCE_RAD:
            side = -1
        else:
            side = 0
        n = self.final_drive_ratio
        self.feed.set(pos * n, gap * n, side)


class EcuShell:
    """Decoder + core + packer; the loop feeds it frames and cycle numbers.

    ``core_factory()`` builds a fresh core (also on a SimTick reset). With
    ``oracle_feed`` (evaluation only) SimTruthBacklash frames are decoded and written to
    that feed before every step.
    """

    def __init__(
        self,
        core_factory: Callable[[], EcuCore],
        *,
        period_s: float,
        final_drive_ratio: float,
        reference_torque_nm: float = DEFAULT_REFERENCE_TORQUE_NM,
        oracle_feed: Any | None = None,
    ) -> None:
        if not MIN_REFERENCE_TORQUE_NM <= reference_torque_nm <= MAX_REFERENCE_TORQUE_NM:
            raise ConfigError(
                f"reference torque must be within {MIN_REFERENCE_TORQUE_NM:g}-"
                f"{MAX_REFERENCE_TORQUE_NM:g} Nm ({REFERENCE_TORQUE_REASON}), got "
                f"{reference_torque_nm!r}"
            )
        self.core_factory = core_factory
        self.period_s = period_s
        self.final_drive_ratio = final_drive_ratio
        messages: tuple[str, ...] = ECU_INPUT_MESSAGES
        self.oracle: OracleTruth | None = None
        if oracle_feed is not None:
            # EVALUATION ONLY: the oracle controller reads the plant's truth from the bus.
            messages = (*ECU_INPUT_MESSAGES, "SimTruthBacklash")
            self.oracle = OracleTruth(oracle_feed, final_drive_ratio)
        self._messages = messages
        self.reference_torque_nm = reference_torque_nm
        self.decoder = InputDecoder(messages, allow_sim_truth=oracle_feed is not None)
        self.parser = InputParser(self.decoder, reference_torque_nm, period_s)
        self.core = core_factory()
        self.counter = 0
        self.last_cycle: int | None = None
        self.last_outputs: EcuOutputs | None = None
        #: the decoded inputs the last step ran on (offline tools read them: hil rerun)
        self.last_inputs: EcuInputs | None = None
        self._pending: list[can.Message] = []
        # an EndOfRun tick was run: the next tick is a new run's (lockstep --keep-running)
        self.run_ended = False

    # ------------------------------------------------------------ frames
    def ingest(self, msg: can.Message, time_s: float) -> None:
        """Feed one received frame, stamped with the loop's time (cycle x period, s)."""
        self.decoder.update_message(msg, time_s)

    def buffer(self, msg: can.Message) -> None:
        """Lockstep: keep a frame until the next SimTick says which cycle it belongs to.

        Bounded: without ticks (wrong timing mode, plant gone) the oldest frames go.
        """
        pending = self._pending
        if len(pending) >= _MAX_PENDING_FRAMES:
            del pending[: _MAX_PENDING_FRAMES // 2]
        pending.append(msg)

    def reset(self) -> None:
        self.decoder = InputDecoder(self._messages, allow_sim_truth=self.oracle is not None)
        self.parser = InputParser(self.decoder, self.reference_torque_nm, self.period_s)
        self.core = self.core_factory()
        self.last_cycle = None
        self.run_ended = False

    def on_tick(self, msg: can.Message) -> tuple[list[can.Message], bool]:
        """Lockstep: run the cycle a SimTick names. Returns (frames to send, end of run).

        A tick for a cycle already run (a repeated start-up tick) is ignored. The first
        tick after an EndOfRun starts a new run (the next plant's, to an ECU kept running):
        a fresh core and decoder, as a SimTick Reset gives and a new ECU process would
        have, with the frames that came before it kept as that tick's.
        """
        tick = parse_sim_tick(msg)
        if tick is None:
            return [], False
        if tick.reset:
            self.reset()
            self._pending.clear()
        elif self.run_ended and not (tick.end_of_run and tick.cycle == self.last_cycle):
            self.reset()  # (the EndOfRun tick itself once more starts nothing)
        if self.last_cycle is not None and tick.cycle <= self.last_cycle:
            self._pending.clear()
            return [], tick.end_of_run
        now = tick.cycle * self.period_s
        for pending in self._pending:
            self.decoder.update_message(pending, now)
        self._pending.clear()
        frames = self.step(tick.cycle, lag_s=0.0, overruns=0)
        self.run_ended = tick.end_of_run
        return frames, tick.end_of_run

    # -------------------------------------------------------------- step
    def step(self, cycle: int, *, lag_s: float, overruns: int) -> list[can.Message]:
        """Run the core for ``cycle`` on the freshest inputs; the two frames to send."""
        now = cycle * self.period_s
        inputs = self.parser.inputs(now)
        if self.oracle is not None:
            self.oracle.update(self.decoder, now)
        outputs = self.core.step(inputs, cycle)
        self.last_cycle = cycle
        self.last_outputs = outputs
        self.last_inputs = inputs
        request, status = pack_outputs(
            outputs,
            counter=self.counter,
            final_drive_ratio=self.final_drive_ratio,
            lag_s=lag_s,
            overruns=overruns,
        )
        self.counter = next_counter(self.counter)
        return [request, status]

    def final_frames(self) -> list[can.Message]:
        """Shutdown: one "no request" frame so the actuator falls back at once."""
        frame = no_request_frame(self.counter)
        self.counter = next_counter(self.counter)
        return [frame]

    @property
    def last_mode_name(self) -> str:
        if self.last_outputs is None:
            return "none"
        return bus_controller_mode(self.last_outputs).name.lower()
