"""A speed sample the position observer would act on alone: run that cycle both ways and
let the next sample decide (docs/observer-model.md, "Speed spikes").

Pulse-timing speed sensors glitch: a missed or doubled pulse gives one sample far off. In
settled contact the position observer's gates and outlier screens keep such a sample
out. In a crossing they cannot: there the switching model is expected to be off, nothing
is gated, and a low gear's real impacts depart from the model by more than a spike does,
so no test on the sample itself tells them apart (a screen on the output-shaft
innovation in a crossing took the clean gear 1 tip-outs from 16 to 51 % of the gap). Two
samples do: a spike is one sample, a real departure persists.

So in a cycle where the position observer is in a gap or not yet settled in contact, and
this cycle's sample would make it act on one sample's evidence (:meth:`SpikeGuard.triggered`):

* the clutch unlocked on one sample (the engine running away from the locked model, or
  the measured slip pushing the gearbox mesh into its flank): it is confirmed only by
  the next samples anyway, but the cycle run slipping has already moved every state;
* or the output-shaft innovation is beyond :data:`INNOVATION_SIGMAS` (a real impact reads
  10-20σ; the 3 rad/s spikes of bench/spike_faults.py 40σ), unless the observer closed
  its final drive or its gearbox mesh on the crossing's far flank in that cycle (an
  impact is due there: held, a real one started the hand-back a cycle late); the
  gearbox mesh's exemption does not stand when the final drive closed back on the flank
  it opened from in that cycle (one output-shaft sample behind both neighbours closes
  both meshes at once, on opposite sides),

the cycle is run a second time from the state before it, on a copy, with that cycle's
engine and output-shaft samples held (not received: the observer's own rule for a lost
frame). The ECU runs on the held copy for this cycle and keeps the other. The next cycle
both step. If the held copy's next sample still shows the departure (its output-shaft
innovation at least :data:`PERSIST_FRACTION` of the one set aside, which was beyond
3σ; or its engine still running away by that fraction of what it did, which was beyond
the 4 rad/s unlock bound), it was real: the ECU goes back to the observer that took the
sample. Otherwise the held copy runs on.

Cost: the state before the cycle is copied (~15 µs) only in a cycle a cheap test on the
raw samples says may trigger (:meth:`SpikeGuard.before_step`); a triggered cycle and the
one after it step the observer twice. Off (``position_observer.spike_guard = false``) it
does nothing. It stays out of the model bank's windows (the bank runs several observers
itself) and does not chain: a trigger in the cycle after one is decided as before.
"""

from __future__ import annotations

import math
from typing import Any, Final

from ecu.model_bank import clone, copy_into
from ecu.position_observer import GAP, UNLOCK_SLIP_RAD_S, BacklashPositionObserver

#: output-shaft innovation (wheel frame, in σ of its innovation) that is held in a crossing
INNOVATION_SIGMAS: Final = 25.0
#: the held copy's next innovation this fraction of the one set aside: the departure is real
PERSIST_FRACTION: Final = 0.5
#: the innovation set aside must have been this many σ for its persistence to count
PERSIST_MIN_SIGMAS: Final = 3.0
#: before the step, the raw samples that may trigger: the measured slip beyond the unlock
#: bound, the engine this far from the locked model's input side before its prediction
#: (the prediction moves it by well under 2 rad/s a cycle at the engine), the output shaft
#: this many σ (its measurement's and the model's) from the model's before the prediction
PRE_RUN_AWAY_RAD_S: Final = 2.0
PRE_OUTPUT_SHAFT_SIGMAS: Final = 10.0

# the position observer's step arguments this module reads and sets, by their place in
# BacklashPositionObserver.step's positional order (ecu.core passes them so; a test checks
# each place against the name it stands for)
_W1, _W1_VAR, _W_E, _GEAR, _ENGINE_FRESH, _W1_FRESH = 0, 2, 4, 8, 11, 12


class SpikeGuard:
    """Decides, around each position observer step, which observer the ECU runs on."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self._spare: BacklashPositionObserver | None = None  # the copy the held run uses
        self._before: BacklashPositionObserver | None = None  # this cycle's state before
        self._kept: BacklashPositionObserver | None = None  # the observer that took it
        self._innovation = 0.0  # the kept one's output-shaft innovation, rad/s (wheel)
        self._innovation_var = 1.0
        self._run_away = 0.0  # ... and its engine run-away, rad/s at the engine
        self._odometry_switch = 0.0
        #: added to the size observer's odometry this cycle (rad, wheel frame): the kept
        #: observer's terms of the held cycle in place of the held copy's, when it is
        #: reinstated
        self.odometry_correction_rad = 0.0
        #: since the start: cycles whose state was copied before the step, cycles held, and
        #: how many of those the next sample showed real
        self.copies = 0
        self.holds = 0
        self.reinstated = 0

    def reset(self) -> None:
        """Forget a pending decision (an observer restart, a model bank window)."""
        self._before = None
        self._kept = None
        self.odometry_correction_rad = 0.0

    def before_step(self, obs: BacklashPositionObserver, args: tuple[Any, ...]) -> None:
        """Copy ``obs``'s state before this cycle's step when its samples (``args``, the
        observer's step arguments) may trigger a held run."""
        self._before = None
        self.odometry_correction_rad = 0.0
        if not self.enabled or self._kept is not None:
            return
        if obs.mode != GAP and obs.gb_mode != GAP and obs.settled():
            return
        w1, w1_var, w_e = float(args[_W1]), float(args[_W1_VAR]), float(args[_W_E])
        if not (args[_ENGINE_FRESH] and args[_W1_FRESH]):
            return  # a held sample is already no measurement
        n_tot = float(args[_GEAR]) * obs.n_fd
        spread = math.sqrt(w1_var + obs.output_speed_var)
        may = abs(w1 - obs.output_speed_wheel_rad_s) > PRE_OUTPUT_SHAFT_SIGMAS * spread
        if obs.locked:
            may = (
                may
                or abs(w_e - w1 * n_tot) > UNLOCK_SLIP_RAD_S
                or abs(w_e - obs.upstream_speed_wheel_rad_s * n_tot) > PRE_RUN_AWAY_RAD_S
            )
        if not may:
            return
        spare = self._spare
        if spare is None or spare.model is not obs.model:
            spare = self._spare = clone(obs)  # (once, and after an adopted model)
        copy_into(spare, obs)
        self._before = spare
        self.copies += 1

    def after_step(
        self, obs: BacklashPositionObserver, args: tuple[Any, ...]
    ) -> BacklashPositionObserver:
        """After ``obs`` has stepped on ``args``: the observer the ECU runs from now on."""
        kept = self._kept
        if kept is not None:
            self._kept = None
            kept.engine_inertia_std_fraction = obs.engine_inertia_std_fraction
            kept.step(*args)
            return self._decide(obs, kept)
        before = self._before
        self._before = None
        if before is None or not self.triggered(before, obs):
            return obs
        held = list(args)
        held[_ENGINE_FRESH] = held[_W1_FRESH] = False
        before.engine_inertia_std_fraction = obs.engine_inertia_std_fraction
        before.step(*held)
        if not before.valid:
            self._spare = before
            return obs
        self._kept, self._spare = obs, None
        self._innovation, self._innovation_var = obs.output_innovation
        self._run_away = obs.run_away_rad_s
        self._odometry_switch = obs.odometry_terms_rad - before.odometry_terms_rad
        self.holds += 1
        before.log_event("spike guard: this cycle's engine and output-shaft samples held")
        return before

    @staticmethod
    def triggered(before: BacklashPositionObserver, after: BacklashPositionObserver) -> bool:
        """Did this cycle's samples make the observer act on one sample's evidence
        (``before`` its state before the step, ``after`` after it)?"""
        if after.unconfirmed_one_sample_unlock and not before.unconfirmed_one_sample_unlock:
            return True
        fd_gap = before.mode == GAP
        if fd_gap and after.mode == -before.fd_opened_from:
            return False  # the final drive closed on the crossing's far flank: an impact
        if (
            before.gb_mode == GAP
            and after.gb_mode == -before.gb_opened_from
            and not (fd_gap and after.mode == before.fd_opened_from)
        ):
            # ... or the gearbox mesh did. Not when the final drive closed back on the flank
            # it opened from in that cycle: a gearbox impact drives the output shaft on
            # towards the final drive's far flank, while one sample reading the output
            # shaft behind (or ahead of) both its neighbours closes both meshes at once, on
            # opposite sides (a -3 rad/s spike in a gear 10 tip-in's double gap)
            return False
        y, var = after.output_innovation
        return abs(y) > INNOVATION_SIGMAS * math.sqrt(var)

    def _decide(
        self, held: BacklashPositionObserver, kept: BacklashPositionObserver
    ) -> BacklashPositionObserver:
        """The cycle after a held one, both stepped: back to ``kept`` if the departure
        persisted in ``held``'s view."""
        y = abs(held.output_innovation[0])
        shaft = abs(self._innovation) > PERSIST_MIN_SIGMAS * math.sqrt(self._innovation_var)
        real = shaft and y > PERSIST_FRACTION * abs(self._innovation)
        run_away = abs(self._run_away)
        if run_away > UNLOCK_SLIP_RAD_S and abs(held.run_away_rad_s) > PERSIST_FRACTION * run_away:
            real = True
        if not (real and kept.valid):
            self._spare = kept
            return held
        self._spare = held
        self.odometry_correction_rad = self._odometry_switch
        self.reinstated += 1
        kept.log_event("spike guard: the departure persisted, back to the samples")
        return kept
