"""Backlash position observer: switching EKF on the final-drive gap (docs/observer-model.md).

Modes: CONTACT_POS (+α), CONTACT_NEG (-α), GAP. Switching conditions:

* contact σ -> GAP when the estimated lumped shaft torque has turned against
  the contact, σ·T̂ < -``open_torque_nm`` (the teeth cannot pull);
* GAP -> contact ±1 when the estimated gap position reaches ±α̂, or (if
  enabled) when a contact-at-the-near-side hypothesis explains the speed
  measurements better than the gap model by ``likelihood_margin`` in NIS
  (catches a contact when α̂ is too large).

Entering contact pins θb = σ·α̂ with (almost) zero variance. α̂ is an input
every cycle (the size observer's estimate, or the nominal value).
Positions are reported at the pinion (× n_fd), like the plant's truth.
"""

from __future__ import annotations

from typing import Final

import numpy as np

from ecu.kalman import GuardedEkf
from ecu.model import ANGLE, LOAD, N_CORE, TWIST, W1, W2, FloatArray, ReducedDriveline
from ecu.params import EcuParams

CONTACT_POS: Final = 1
CONTACT_NEG: Final = -1
GAP: Final = 0

_PINNED_VAR_RAD2: Final = 1.0e-12
_NEAR_CONTACT_FRACTION: Final = 0.6  # likelihood test only in the last 40 % of the travel


class BacklashPositionObserver:
    """Switching EKF estimating the final-drive gap position."""

    def __init__(self, params: EcuParams, model: ReducedDriveline) -> None:
        self.params = params
        self.p = params.position_observer
        self.model = model
        self.n_fd = model.n_fd
        self.ekf = GuardedEkf(N_CORE, params.guards)
        self.mode = CONTACT_POS
        self.contact_event = False  # a gap -> contact switch happened this cycle
        self._h = np.zeros((2, N_CORE))
        self._h[0, W1] = 1.0
        self._h[1, W2] = 1.0
        self._r = np.zeros((2, 2))
        self._z = np.zeros(2)
        self._q_contact = np.zeros((N_CORE, N_CORE))
        self._q_gap = np.zeros((N_CORE, N_CORE))
        p = self.p
        for q in (self._q_contact, self._q_gap):
            q[W1, W1] = q[W2, W2] = p.speed_process_noise_rad_s**2
            q[TWIST, TWIST] = p.twist_process_noise_rad**2
            q[LOAD, LOAD] = p.load_process_noise_nm**2
        self._q_gap[ANGLE, ANGLE] = p.gap_process_noise_rad**2
        self._q_gap[W1, W1] = p.gap_speed_process_noise_rad_s**2
        self._q_contact[ANGLE, ANGLE] = _PINNED_VAR_RAD2
        self._x_alt = np.zeros(N_CORE)
        self._initialised = False

    # ------------------------------------------------------------------ api
    def initialise(self, w1: float, w2: float, torque_sign: int, half_gap_wheel_rad: float) -> None:
        """Start in contact on the side of the input torque sign, shafts unknown."""
        side = CONTACT_POS if torque_sign >= 0 else CONTACT_NEG
        x0 = np.array([w1, w2, 0.0, side * half_gap_wheel_rad, 0.0])
        sn = self.params.sensors
        p0 = np.diag(
            [
                (sn.output_shaft_speed_noise_rad_s / self.n_fd) ** 2 * 4.0,
                sn.wheel_speed_noise_rad_s**2 * 4.0,
                (0.05) ** 2,  # twist: up to ~9 kNm at the wheel
                _PINNED_VAR_RAD2,
                (3000.0) ** 2,
            ]
        )
        self.ekf.initialise(x0, p0)
        self.mode = side
        self._initialised = True

    @property
    def initialised(self) -> bool:
        return self._initialised

    @property
    def valid(self) -> bool:
        return self.ekf.valid

    @property
    def position_rad(self) -> float:
        """Gap position at the pinion, rad, in [-α̂, α̂]."""
        return float(self.ekf.kf.x[ANGLE]) * self.n_fd

    @property
    def shaft_torque_nm(self) -> float:
        """Lumped shaft torque estimate at the wheel (0 in the gap)."""
        if self.mode == GAP:
            return 0.0
        return self.model.shaft_torque_nm(self.ekf.kf.x)

    def step(
        self,
        w1: float,
        w2: float,
        w1_var: float,
        w2_var: float,
        source_torque_nm: float,
        locked: bool,
        gear_ratio: float,
        mass_kg: float,
        half_gap_wheel_rad: float,
    ) -> None:
        """One cycle: predict with the input over the last cycle, update with the speeds."""
        ekf = self.ekf
        kf = ekf.kf
        self.contact_event = False
        if not ekf.check():
            self._after_reset(w1, w2, half_gap_wheel_rad)
        in_gap = self.mode == GAP
        phi, gamma = self.model.matrices(gear_ratio, locked, in_gap, True, mass_kg)
        x_prev = kf.x
        if in_gap and self.p.detect_contact_by_likelihood:
            self._x_alt[:] = x_prev
        ekf.predict(phi, gamma, source_torque_nm, self._q_gap if in_gap else self._q_contact)
        z = self._z
        z[0], z[1] = w1, w2
        r = self._r
        r[0, 0], r[1, 1] = w1_var, w2_var
        alpha = half_gap_wheel_rad
        if in_gap and self.p.detect_contact_by_likelihood:
            self._likelihood_contact(
                phi, gamma, gear_ratio, locked, mass_kg, source_torque_nm, alpha
            )
        if not ekf.update(z, self._h, r) and not ekf.valid:
            self._after_reset(w1, w2, alpha)
            return
        self._switch(alpha)

    # ------------------------------------------------------------ internals
    def _after_reset(self, w1: float, w2: float, alpha: float) -> None:
        x = self.ekf.kf.x
        x[W1], x[W2] = w1, w2
        x[ANGLE] = self.mode * alpha if self.mode != GAP else 0.0

    def _likelihood_contact(
        self,
        _phi: FloatArray,
        _gamma: FloatArray,
        gear_ratio: float,
        locked: bool,
        mass_kg: float,
        u: float,
        alpha: float,
    ) -> None:
        """Compare 'still in the gap' with 'touched the near side during the last cycle'."""
        kf = self.ekf.kf
        x_alt = self._x_alt
        side = 1 if x_alt[ANGLE] >= 0.0 else -1
        if side * x_alt[ANGLE] < _NEAR_CONTACT_FRACTION * alpha:
            return
        phi_c, gamma_c = self.model.matrices(gear_ratio, locked, False, True, mass_kg)
        x_alt[ANGLE] = side * alpha
        xc = phi_c @ x_alt + gamma_c[:, 0] * u
        pc = kf.P  # the gap prior's covariance is a fair stand-in for both hypotheses
        s = self._h @ pc @ self._h.T + self._r
        y_gap = self._z - self._h @ kf.x
        y_con = self._z - self._h @ xc
        nis_gap = float(y_gap @ np.linalg.solve(s, y_gap))
        nis_con = float(y_con @ np.linalg.solve(s, y_con))
        if nis_gap - nis_con > self.p.likelihood_margin:
            kf.x[:] = xc
            self._enter_contact(side, alpha)

    def _enter_contact(self, side: int, alpha: float) -> None:
        kf = self.ekf.kf
        kf.x[ANGLE] = side * alpha
        kf.P[ANGLE, :] = 0.0
        kf.P[:, ANGLE] = 0.0
        kf.P[ANGLE, ANGLE] = _PINNED_VAR_RAD2
        self.mode = side
        self.contact_event = True

    def _switch(self, alpha: float) -> None:
        x = self.ekf.kf.x
        if self.mode == GAP:
            if x[ANGLE] >= alpha:
                self._enter_contact(CONTACT_POS, alpha)
            elif x[ANGLE] <= -alpha:
                self._enter_contact(CONTACT_NEG, alpha)
            return
        torque = self.model.shaft_torque_nm(x)
        if self.mode * torque < -self.p.open_torque_nm:
            self.mode = GAP
            return
        # pinned side follows a changing α̂ (size estimate) while in contact
        x[ANGLE] = self.mode * alpha
