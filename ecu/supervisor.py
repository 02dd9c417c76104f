"""Mode logic: input validity and observer health decide who controls the clutch.

States (:class:`ControllerMode`): OBSERVER (or ORACLE in evaluation builds),
BASELINE, PASS_THROUGH. Events are evaluated every cycle:

=================  ======================================  ==========================
state              event                                   next state
=================  ======================================  ==========================
OBSERVER/ORACLE    baseline inputs lost (demand)           PASS_THROUGH at once
OBSERVER/ORACLE    observer inputs lost                    BASELINE at once
OBSERVER/ORACLE    observer bad, not in a hand-back        BASELINE at once
OBSERVER/ORACLE    observer bad in a hand-back             same state until the
                                                           hand-back ends
BASELINE           baseline inputs lost                    PASS_THROUGH at once
BASELINE           observer usable ``recovery_cycles``     OBSERVER (preferred), only
                   and the controller is in contact        between crossings
PASS_THROUGH       baseline inputs good ``recovery_cycles``  BASELINE
any                nothing changes                         same state
=================  ======================================  ==========================

PASS_THROUGH is the documented safe state: request mode NO_REQUEST and a
request ramping to fully engaged (what the actuator does by itself when the
requests stop), so the truck drives as if the ECU were absent.

A hand-back (the slip-controlled lock-up after a contact) uses neither estimate: its
request is the lock share of the engine torque plus a slip term, from the engine torque
and the speeds. Handing it to the baseline mid-way put the clutch at full capacity
against a slipping engine, a lock-up jerk as large as the baseline's own (a gear 1
tip-in at 2000 Nm whose size observer diverged in the hand-back: cut 0 %). So a bad
observer waits for the hand-back to end; lost observer inputs (the speeds the slip comes
from, a forward gear) do not.
"""

from __future__ import annotations

from ecu.signals import ControllerMode


class Supervisor:
    """The controller-mode state machine (pure, one call per cycle)."""

    def __init__(self, preferred: ControllerMode, recovery_cycles: int) -> None:
        if preferred == ControllerMode.PASS_THROUGH:
            raise ValueError("PASS_THROUGH is a fallback, not a preferred mode")
        self.preferred = preferred
        self.recovery_cycles = recovery_cycles
        self.mode = ControllerMode.PASS_THROUGH
        self._observer_good = 0
        self._baseline_good = 0

    def step(
        self,
        baseline_inputs_ok: bool,
        observer_inputs_ok: bool,
        observers_ok: bool,
        controller_in_contact: bool,
        controller_in_handback: bool,
    ) -> ControllerMode:
        observer_usable = observer_inputs_ok and observers_ok
        self._baseline_good = self._baseline_good + 1 if baseline_inputs_ok else 0
        self._observer_good = self._observer_good + 1 if observer_usable else 0
        mode = self.mode
        if not baseline_inputs_ok:
            mode = ControllerMode.PASS_THROUGH
        elif mode in (ControllerMode.OBSERVER, ControllerMode.ORACLE):
            if not observer_inputs_ok or not (observers_ok or controller_in_handback):
                mode = ControllerMode.BASELINE
        elif mode == ControllerMode.BASELINE:
            if (
                self.preferred != ControllerMode.BASELINE
                and self._observer_good >= self.recovery_cycles
                and controller_in_contact
            ):
                mode = self.preferred
        elif self._baseline_good >= self.recovery_cycles:
            mode = ControllerMode.BASELINE
        self.mode = mode
        return mode
