"""Clutch torque controllers behind one interface (openpilot-style: state in, actuator out).

Every controller maps one cycle's :class:`ControlInputs` to a clutch capacity
request (Nm, before the supervisor's envelope and rate limit) and a phase.
Shared contact behaviour: the clutch passes the full engine torque with a
reserve, capacity = gain·max(|engine torque|, |demand|) + offset + K·|slip|
(it never slips in contact, locks a slipping clutch, yet can cut the torque
within one actuator lag when a crossing starts). A crossing starts when the
driver demand turns against the contact side by more than ``trigger_demand_nm``.

* :class:`ObserverController`: the thesis's switching controller. Crossing:
  capacity = clamp(Kp·(α̂ - d·θ̂b), min, max) with d the target side, and at most
  ``coast_gap_torque_nm`` in a tip-out's gap while the clutch does not slip against
  the crossing, and at most ``high_gear_crossing_torque_nm`` in a tip-in's crossing in
  the high gears (total ratio up to ``high_gear_crossing_max_total_ratio``);
  hand-back at contact: capacity = s·|engine torque| + K·max(0, d·slip), rate-limited (on the
  coast side below gear 12 s·max(|engine torque|, |demand|): the drag it falls to),
  with s the share of the engine torque a locked clutch carries (both sides,
  see :attr:`ControlInputs.lock_share`), so the clutch locks with
  zero slip derivative instead of throwing the engine's flare into the
  driveline; back to contact once slip < lock (drive side ``lock_slip_rad_s``;
  coast side ``coast_lock_slip_rad_s``, near zero, because the contact capacity
  sticks the clutch at once and the slip left is a torque step); a demand that
  reverses during the hand-back starts a new crossing from the side just reached.
* :class:`BaselineController`: the production two ramps, slow for a fixed
  (calibrated) time, then fast, up to the fully engaged clutch; then the
  shared contact capacity.

The oracle is an :class:`ObserverController` fed the plant's true backlash
state by :mod:`ecu.evaluation`.
"""

from __future__ import annotations

import enum
from typing import NamedTuple, Protocol

from ecu.params import BaselineParams, EcuParams, ObserverControllerParams


class Phase(enum.IntEnum):
    CONTACT = 0
    CROSSING = 1  # observer law between the teeth
    HANDBACK = 2  # observer law: slip-controlled lock-up
    SLOW_RAMP = 3  # baseline
    FAST_RAMP = 4  # baseline


class ControlInputs(NamedTuple):
    """One cycle's view for a controller. Angles at the pinion (rad), torques at the engine (Nm).

    ``contact_side`` is +1/-1 in contact, 0 in the gap (from the position
    observer, the oracle, or for the baseline the engine-torque sign). Immutable; a named
    tuple because one is built every cycle (a frozen dataclass's guarded writes cost
    ~2 us more).
    """

    demand_nm: float
    engine_torque_nm: float
    slip_rad_s: float  # engine minus gearbox input speed
    position_rad: float
    half_gap_rad: float
    contact_side: int
    total_ratio: float = 1.0  # gearbox x final drive, for rates referred to the wheel
    #: J_drv / (J_e + J_drv), J_drv the driven inertia at the clutch (gearbox input side
    #: plus output side and vehicle through the gear): the share of the engine torque the
    #: clutch carries once locked. A slipping clutch at that torque accelerates the input
    #: side as fast as the engine, so the slip derivative is zero (docs/ecu.md, hand-back)
    lock_share: float = 1.0
    #: period of the slipping driveline's first mode (s): the input side and output side
    #: against the vehicle through the shafts, the engine off the clutch (0: unknown)
    slip_mode_period_s: float = 0.0
    #: the slip comes from engine and output-shaft samples received this cycle; False while
    #: either is held (a frame not received, a screened sample): a held engine speed
    #: against a fresh output shaft reads the slip closing when it is not
    slip_fresh: bool = True
    #: the ECU's estimate of the clutch capacity this cycle (Nm): its own requests through
    #: the actuator's dead time and lag (``ecu.core.ClutchActuatorModel``); 0: unknown.
    #: A drive hand-back's ramp starts from it (docs/ecu.md, "Hand-back from the capacity")
    capacity_nm: float = 0.0


class ClutchController(Protocol):
    """What the supervisor drives: one request per cycle, a phase, a side, a reset."""

    name: str
    phase: Phase
    side: int
    timed_out: bool

    def reset(self, side: int, request_nm: float) -> None: ...

    def step(self, inp: ControlInputs) -> float:
        """One cycle: the clutch capacity request, Nm at the clutch (>= 0)."""
        ...


def _engine_or_demand_nm(inp: ControlInputs) -> float:
    """The larger of |engine torque| and |demand| (Nm): where the engine torque is going
    as well as where it is (its own lag trails a demand step)."""
    return max(abs(inp.engine_torque_nm), abs(inp.demand_nm))


def contact_capacity_nm(p: ObserverControllerParams, inp: ControlInputs) -> float:
    """Capacity passing the full engine torque with a reserve (plus a lock-up term if slipping)."""
    torque = _engine_or_demand_nm(inp)
    return (
        p.reserve_gain * torque
        + p.reserve_offset_nm
        + p.lock_slip_gain_nms_per_rad * abs(inp.slip_rad_s)
    )


class ObserverController:
    """Switching controller on (size, position) estimates."""

    name = "observer"

    def __init__(self, params: EcuParams) -> None:
        self.p: ObserverControllerParams = params.observer_controller
        self.dt_s = params.period_s
        self.max_nm = params.driveline.max_clutch_torque_nm
        self.phase = Phase.CONTACT
        self.side = 1
        self.target = 1
        self.timed_out = False
        self._cycles = 0
        self._timeout = params.cycles(self.p.crossing_timeout_s)
        self._handback_timeout = params.cycles(self.p.handback_timeout_s)
        self._last_nm = self.max_nm
        self._locked_cycles = 0
        self._handback_cycles = 0

    def reset(self, side: int, request_nm: float) -> None:
        self.phase = Phase.CONTACT
        self.side = side if side != 0 else 1
        self._last_nm = request_nm
        self.timed_out = False

    def _start_crossing(self, side: int) -> None:
        """From contact on ``side`` towards the other flank."""
        self.phase = Phase.CROSSING
        self.side, self.target = side, -side
        self._cycles = 0
        self.timed_out = False

    def _start_handback(self, capacity_nm: float) -> None:
        self.phase = Phase.HANDBACK
        self._locked_cycles = 0
        self._handback_cycles = 0
        if self.target > 0:
            # the drive ramp starts from the capacity the clutch still has, not from the
            # crossing's last request: the actuator is 10 + 30 ms behind, and a ramp from
            # the request first takes the capacity further down, to raise it again later
            # (gears 8 and up, where the hand-back is a ramp: t90 up to 1.13x in gear 8;
            # docs/ecu.md, "Hand-back from the capacity"). Not on the coast side: there
            # it cost the tip-outs' cut and the low gears' rebounds
            self._last_nm = max(self._last_nm, capacity_nm)

    def _lock_up(self) -> None:
        self.phase = Phase.CONTACT
        self.side = self.target

    def step(self, inp: ControlInputs) -> float:
        """One cycle: the clutch capacity request, Nm at the clutch (>= 0; before the
        supervisor's clip to [0, max clutch torque] and its rate limit)."""
        p = self.p
        if self.phase == Phase.CONTACT:
            if inp.contact_side != 0:
                self.side = inp.contact_side
            if self.side * inp.demand_nm < -p.trigger_demand_nm:
                self._start_crossing(self.side)
            else:
                out = contact_capacity_nm(p, inp)
                self._last_nm = out
                return out
        elif self.phase == Phase.HANDBACK and self.target * inp.demand_nm < -p.trigger_demand_nm:
            # the driver reversed again before the clutch locked: the teeth are on the
            # target side, so this is a new crossing from there (the coast hand-back, which
            # locks up only at near-zero slip, can last a second)
            self._start_crossing(self.target)
        if self.phase == Phase.CROSSING:
            self._cycles += 1
            if inp.contact_side == self.target:
                self._start_handback(inp.capacity_nm)
            elif (
                inp.contact_side == self.side and self.target * inp.demand_nm < -p.trigger_demand_nm
            ):
                # driver changed his mind before the gap opened
                self.phase = Phase.CONTACT
                out = contact_capacity_nm(p, inp)
                self._last_nm = out
                return out
            elif self._cycles >= self._timeout:
                self.timed_out = True
                self._start_handback(inp.capacity_nm)
            else:
                remaining = max(0.0, inp.half_gap_rad - self.target * inp.position_rad)
                t = p.kp_nm_per_rad * remaining
                cap = p.max_crossing_torque_nm
                if self.target > 0 and inp.total_ratio <= p.high_gear_crossing_max_total_ratio:
                    # a high gear's tip-in: the clutch must come down far enough to break
                    # loose before the contact (docs/ecu.md, "High-gear tip-in crossing
                    # torque")
                    cap = p.high_gear_crossing_torque_nm
                upper = max(p.min_torque_nm, min(cap, abs(inp.demand_nm)))
                t = min(upper, max(p.min_torque_nm, t))
                if (
                    self.target < 0
                    and inp.contact_side == 0
                    and self.target * inp.slip_rad_s > -p.lock_slip_rad_s
                ):
                    # a tip-out's gap, the clutch stuck or slipping towards the coast side:
                    # what it carries pulls the light gap side onto the coast flank (the
                    # engine's drag through a stuck clutch), so less is a softer impact. A
                    # clutch slipping the other way (the unwound shafts throwing the input
                    # side back, low gears) brakes the crossing instead and keeps the law's
                    # torque (docs/ecu.md, "Coast gap torque")
                    t = min(t, p.coast_gap_torque_nm)
                self._last_nm = t
                return t
        # HANDBACK: lock up with the slip going smoothly to zero. The clutch aims at the torque it
        # carries once locked (the lock share of the engine torque) plus a slip term, so
        # the slip decays to zero with zero derivative (dslip/dt = -K slip / J_eff); aiming
        # at the full engine torque instead decelerates the engine at lock-up and drops the
        # torque by (1 - share) at once: 43 % of it in gear 4 at 15 t, where that step was
        # most of the post-contact oscillation. In coast too (the engine's drag): with the
        # lock-up at near-zero slip the (1 - share) step was what was left of the tip-outs'
        # lock-up bump (docs/ecu.md, "Coast lock-up")
        slip = self.target * inp.slip_rad_s
        share = inp.lock_share
        if self.target < 0 and inp.total_ratio > p.coast_handback_drag_min_total_ratio:
            # a tip-out's contact comes while the engine torque is still falling through
            # zero to its drag: aim at the drag (the coast demand) so the request does not
            # dip below it, the clutch letting go of the engine while the shafts ring
            # (docs/ecu.md, "Coast hand-back on the drag")
            engine = _engine_or_demand_nm(inp)
        else:
            engine = abs(inp.engine_torque_nm)
        lock_torque = share * engine
        want = lock_torque + p.handback_slip_gain_nms_per_rad * max(0.0, slip)
        k = self._handback_cycles
        self._handback_cycles += 1
        # shaped on the drive side where the slipping driveline's mode is slow (low gears):
        # there a ramp at the calibrated rate reached 90 % of the acceleration 1.6x later
        # than the baseline. Boost, dip, then the lock torque: the mode is pushed, then
        # stopped again (docs/ecu.md, "Shaped hand-back")
        period = inp.slip_mode_period_s
        shaping = self.target > 0 and period >= p.handback_shape_min_period_s
        level = self._shape_level(k, period) if shaping else None
        if level is not None:
            out = level * lock_torque
        elif shaping:
            out = want
        else:
            # the same drive-shaft torque rate in every gear: slower at the clutch in low
            # gears; on the drive side in the high gears at most the clutch rate too: there
            # the wheel rate rang the locked driveline's first mode, and a tip-in has the
            # time (docs/ecu.md, "Hand-back rate at the clutch")
            rate = p.handback_rate_wheel_nm_per_s / inp.total_ratio
            if self.target > 0 and inp.total_ratio <= p.handback_rate_clutch_max_total_ratio:
                rate = min(rate, p.handback_rate_clutch_nm_per_s)
            step = rate * self.dt_s
            out = min(want, self._last_nm + step)
        out = max(out, p.min_torque_nm)
        self._last_nm = out
        if level is not None:
            self._locked_cycles = 0  # the shape runs to its end before a lock-up counts
        elif not inp.slip_fresh:
            # a held sample says nothing new about the slip: the count waits for a fresh
            # one. Counted, two EEC1 frames lost in a gear 10 tip-in's flare read as a
            # lock-up, the request jumped to the contact capacity against a slipping clutch,
            # and the position filter diverged and reset (bench/spike_faults.py --drops)
            pass
        elif abs(inp.slip_rad_s) < (
            p.lock_slip_rad_s if self.target > 0 else p.coast_lock_slip_rad_s
        ):
            self._locked_cycles += 1
            if self._locked_cycles >= 2:
                self._lock_up()
        else:
            self._locked_cycles = 0
        if self.phase == Phase.HANDBACK and self._handback_cycles >= self._handback_timeout:
            self._lock_up()
        return out

    def _shape_level(self, k: int, period_s: float) -> float | None:
        """The shaped hand-back's level (x the lock torque) in its cycle ``k``, None once
        the shape has run (each step handback_shape_periods[i] x the mode period, rounded to
        whole cycles)."""
        p = self.p
        end = 0
        for level, span in zip(p.handback_shape_levels, p.handback_shape_periods, strict=True):
            end += round(span * period_s / self.dt_s)
            if k < end:
                return level
        return None


class BaselineController:
    """Production two-ramp strategy with calibrated, fixed timing."""

    name = "baseline"

    def __init__(self, params: EcuParams) -> None:
        self.p: BaselineParams = params.baseline
        self.c: ObserverControllerParams = params.observer_controller  # shared contact policy
        self.dt_s = params.period_s
        self.phase = Phase.CONTACT
        self.side = 1
        self.target = 1
        self.timed_out = False
        self._cycles = 0
        self._slow_cycles = 0
        self.max_nm = params.driveline.max_clutch_torque_nm
        self._last_nm = self.max_nm
        self._tip_in = params.cycles(self.p.tip_in_slow_time_s)
        self._tip_out = params.cycles(self.p.tip_out_slow_time_s)

    def reset(self, side: int, request_nm: float) -> None:
        self.phase = Phase.CONTACT
        self.side = side if side != 0 else 1
        self._last_nm = request_nm

    def step(self, inp: ControlInputs) -> float:
        """One cycle: the clutch capacity request, Nm at the clutch (>= 0; before the
        supervisor's clip and rate limit)."""
        c, p = self.c, self.p
        full = contact_capacity_nm(c, inp)
        if self.phase == Phase.CONTACT:
            # production logic has no observer: the side is the engine torque's sign
            # (settled: engine torque near the demand and of the same sign)
            te = inp.engine_torque_nm
            settled = abs(te - inp.demand_nm) < 0.2 * abs(inp.demand_nm) + c.trigger_demand_nm
            if abs(te) > c.trigger_demand_nm and settled and te * inp.demand_nm > 0:
                self.side = 1 if te > 0 else -1
            if self.side * inp.demand_nm < -c.trigger_demand_nm:
                self.phase = Phase.SLOW_RAMP
                self.target = -self.side
                self._cycles = 0
                self._slow_cycles = self._tip_in if self.target > 0 else self._tip_out
            else:
                self._last_nm = full
                return full
        self._cycles += 1
        if self.phase == Phase.SLOW_RAMP:
            out = p.slow_start_nm + p.slow_rate_nm_per_s * self.dt_s * (self._cycles - 1)
            if self._cycles >= self._slow_cycles:
                self.phase = Phase.FAST_RAMP
            self._last_nm = out
            return out
        # production: the fast ramp runs up to the fully engaged clutch
        out = self._last_nm + p.fast_rate_nm_per_s * self.dt_s
        if out >= self.max_nm:
            self.phase = Phase.CONTACT
            self.side = self.target
            out = self.max_nm
        self._last_nm = out
        return out
