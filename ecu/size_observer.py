"""Backlash size observer: EKF on the model *without* the gap, offsets o+ and o-.

States: the reduced model's core (ω1, ω2, s, θd, T_L), the two offsets o+
and o- and the compliance scale λ (true twist / model twist), all in the
wheel frame. The odometry θd = θ_os/n_fd - θ_w is a measurement: with
pulse-timing sensors (``sensors.speeds_are_period_means``) the rectangle sum
of the measured relative speed, i.e. the angle travelled up to the CAN
quantisation (``ecu.core``). In positive contact θd = λ s + o+ is applied as
a measurement, in negative contact θd = λ s + o-; in the waiting mode
neither offset is touched and the speeds follow the torque-free model, or
the contact model when the new contact was already made as the wait began
(``_start_wait``). The
relation is bilinear (linearised at the prediction); its variance is
offset_noise² + (ε s)², ε = ``twist_model_error_fraction``. λ is learned
only at settled twist >= ``compliance_min_twist_gaps`` half-gaps and is a
consider state (not moved) elsewhere.

Modes follow the sign of the gearbox-input torque (engine torque when the
clutch is locked, clutch torque when it slips): contact σ -> WAITING when
σ·T < -hysteresis; WAITING -> contact τ (τ = sign of T) after
``wait_time_s`` once the position observer also reports contact on τ, or
after ``max_wait_time_s`` regardless. Size (half-gap) = (o+ - o-)/2.

Outliers: the gate of :class:`ecu.kalman.GuardedEkf` rejects them; a run of
rejections re-opens it so slow or stepwise changes (wear) are followed, and
the first offset measurements after each crossing are not gated.

With instantaneous speed samples (``speeds_are_period_means = false``) the
odometry falls back to the position observer's θ̂b + ŝ, which in steady
contact reads σ·α̂ + ŝ: then the offsets return 2α̂ and a gap larger than α̂
is never learned (docs/observer-model.md, "Size observer").
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np

from ecu.kalman import GuardedEkf
from ecu.model import (
    _MASS_BUCKET_KG,
    ANGLE,
    LOAD,
    N_CORE,
    TWIST,
    W1,
    W2,
    FloatArray,
    ReducedDriveline,
)
from ecu.params import EcuParams

O_POS: Final = 5
O_NEG: Final = 6
LAMBDA: Final = 7  # compliance scale: true twist / model twist (k̂ / k), 1 = nominal stiffness
N_SIZE: Final = 8

POSITIVE: Final = 1
NEGATIVE: Final = -1
WAITING: Final = 0
_UNGATED_CYCLES: Final = 3
_FROZEN_LAMBDA: Final = (LAMBDA,)
_CHANGE_SIGMAS: Final = 3.0  # first offset innovation after a crossing beyond this: size changed


class BacklashSizeObserver:
    """Estimates the final-drive half-gap from offsets learned in both contacts."""

    def __init__(self, params: EcuParams, model: ReducedDriveline) -> None:
        self.params = params
        self.p = params.size_observer
        self.model = model
        self.n_fd = model.n_fd
        self.ekf = GuardedEkf(N_SIZE, params.guards)
        self.mode = POSITIVE
        self.target = POSITIVE
        self.reversals = 0
        self._wait_cycles = 0
        self._min_wait = params.cycles(self.p.wait_time_s)
        self._max_wait = params.cycles(self.p.max_wait_time_s)
        self._mode_cache: dict[
            tuple[float, bool, bool, int], tuple[FloatArray, FloatArray, FloatArray, float, float]
        ] = {}
        self._q_contact = np.zeros((N_SIZE, N_SIZE))
        p = self.p
        q = self._q_contact
        q[W1, W1] = q[W2, W2] = p.speed_process_noise_rad_s**2
        q[TWIST, TWIST] = p.twist_process_noise_rad**2
        q[LOAD, LOAD] = p.load_process_noise_nm**2
        q[LAMBDA, LAMBDA] = p.compliance_process_noise**2
        # size change (wear, temperature): o+ - o- random walk, split over both offsets
        self._q_size = 0.5 * p.size_process_noise_rad**2
        self._q_wait = q.copy()
        self._q_slip = np.zeros((N_SIZE, N_SIZE))  # the cycle's Q while the clutch slips
        self._q_wait[W1, W1] = p.gap_speed_process_noise_rad_s**2
        self._h_speed = np.zeros((2, N_SIZE))
        self._h_speed[0, W1] = 1.0
        self._h_speed[1, W2] = 1.0
        self._h_pos = np.zeros((3, N_SIZE))
        self._h_pos[:2] = self._h_speed
        self._h_pos[2, TWIST], self._h_pos[2, O_POS] = 1.0, 1.0
        self._h_neg = np.zeros((3, N_SIZE))
        self._h_neg[:2] = self._h_speed
        self._h_neg[2, TWIST], self._h_neg[2, O_NEG] = 1.0, 1.0
        # window-mean speed sensors: speed rows = mean over the cycle (see the position observer)
        self._period_means = params.sensors.speeds_are_period_means
        self._hm_speed = self._h_speed.copy()
        self._hm_pos = self._h_pos.copy()
        self._hm_neg = self._h_neg.copy()
        # the H̄ each of them holds (the mode cache's arrays; None: not written yet)
        self._hm_rows: list[FloatArray | None] = [None, None, None]
        self._z2 = np.zeros(2)
        self._r2 = np.zeros((2, 2))
        self._z3 = np.zeros(3)
        self._r3 = np.zeros((3, 3))
        self._initialised = False
        self._fresh_cycles = 0
        self._in_contact_wait = False
        self.changes_detected = 0
        nominal_wheel = params.driveline.fd_half_gap_rad / params.driveline.final_drive_ratio
        self._nominal_alpha_wheel = nominal_wheel
        self._forget_var = (self.p.offset_forgetting_fraction * nominal_wheel) ** 2

    def initialise(
        self,
        w1: float,
        w2: float,
        torque_sign: int,
        half_gap_wheel_rad: float,
        twist0_rad: float = 0.0,
    ) -> None:
        """Start in contact on the torque's side; the odometry's zero is here.

        θd (the odometry) starts at 0, so o_side = 0 - s with the twist s still
        unknown: o_side inherits the twist's uncertainty, and the other offset
        is o_side -/+ 2α̂ with the size uncertain by ``initial_size_std_fraction``.
        """
        side = POSITIVE if torque_sign >= 0 else NEGATIVE
        a = half_gap_wheel_rad
        own = O_POS if side == POSITIVE else O_NEG
        other = O_NEG if side == POSITIVE else O_POS
        x0 = np.zeros(N_SIZE)
        x0[W1], x0[W2] = w1, w2
        x0[TWIST] = twist0_rad
        x0[LAMBDA] = lam = self.p.initial_compliance_scale
        x0[own] = -lam * twist0_rad  # θd = λ s + o_side = 0 here
        x0[other] = x0[own] - side * 2.0 * a
        sn = self.params.sensors
        p0 = np.zeros((N_SIZE, N_SIZE))
        p0[W1, W1] = (sn.output_shaft_speed_noise_rad_s / self.n_fd) ** 2 * 4.0
        p0[W2, W2] = sn.wheel_speed_noise_rad_s**2 * 4.0
        p0[LOAD, LOAD] = 3000.0**2
        var_s = (0.3 * abs(twist0_rad) + 0.005) ** 2
        var_l = self.p.stiffness_uncertainty_fraction**2
        size_var = (2.0 * self.p.initial_size_std_fraction * a) ** 2
        # o_side = -λ s with s and λ independent: linearised, δo = -λ δs - s δλ. (With
        # the λ term left out, o + λ s would start known exactly and the first steady
        # cycles would "learn" λ = its start value from no information at all.)
        var_o = lam * lam * var_s + twist0_rad * twist0_rad * var_l
        p0[TWIST, TWIST] = var_s
        p0[LAMBDA, LAMBDA] = var_l
        p0[own, own] = var_o
        p0[other, other] = var_o + size_var
        p0[own, other] = p0[other, own] = var_o
        for o in (own, other):
            p0[o, TWIST] = p0[TWIST, o] = -lam * var_s
            p0[o, LAMBDA] = p0[LAMBDA, o] = -twist0_rad * var_l
        p0[ANGLE, ANGLE] = 1e-12  # unused state (odometry is a measurement here)
        p0 += np.eye(N_SIZE) * 1e-14
        self.ekf.initialise(x0, p0)
        self.mode = side
        self.target = side
        self._initialised = True

    def resync(
        self,
        w1: float,
        w2: float,
        torque_sign: int,
        twist0_rad: float = 0.0,
        relative_angle_rad: float = 0.0,
    ) -> None:
        """Inputs came back after an outage (or the filter was reset): restart the
        dynamics and the odometry's zero, keep the learned size (o+ - o-)."""
        kf = self.ekf.kf
        side = POSITIVE if torque_sign >= 0 else NEGATIVE
        size = kf.x.item(O_POS) - kf.x.item(O_NEG)
        kf.x[W1], kf.x[W2], kf.x[TWIST] = w1, w2, twist0_rad
        own = O_POS if side == POSITIVE else O_NEG
        kf.x[own] = relative_angle_rad - kf.x.item(LAMBDA) * twist0_rad
        kf.x[O_NEG if side == POSITIVE else O_POS] = kf.x[own] - side * size
        self.mode = self.target = side
        self._in_contact_wait = False
        self._open_twist(twist0_rad)

    @property
    def initialised(self) -> bool:
        return self._initialised

    @property
    def valid(self) -> bool:
        return self.ekf.valid and self.reversals >= self.p.valid_after_reversals

    @property
    def healthy(self) -> bool:
        return self.ekf.valid

    @property
    def half_gap_rad(self) -> float:
        """Estimated final-drive half-gap at the pinion, rad."""
        x = self.ekf.kf.x
        value: float = 0.5 * (x.item(O_POS) - x.item(O_NEG)) * self.n_fd
        return value

    def _mode_matrices(
        self, gear_ratio: float, locked: bool, waiting: bool, mass_kg: float
    ) -> tuple[FloatArray, FloatArray, FloatArray, float, float]:
        """(Φ, Γ) of the 8 states for one mode (core model, θd slot held, offsets and λ
        constant) and the core's cycle-mean speed rows (H̄, ū), cached per mode."""
        key = (gear_ratio, locked, waiting, round(mass_kg / _MASS_BUCKET_KG))
        hit = self._mode_cache.get(key)
        if hit is None:
            phi5, gamma5 = self.model.matrices(gear_ratio, locked, waiting, False, mass_kg)
            phi = np.eye(N_SIZE)
            phi[:N_CORE, :N_CORE] = phi5
            phi[ANGLE, :] = 0.0
            phi[ANGLE, ANGLE] = 1.0
            gamma = np.zeros((N_SIZE, 1))
            gamma[:N_CORE] = gamma5
            gamma[ANGLE] = 0.0
            h_bar, u_bar = self.model.mean_speed_rows(gear_ratio, locked, waiting, False, mass_kg)
            hit = (phi, gamma, h_bar, u_bar.item(0), u_bar.item(1))
            self._mode_cache[key] = hit
        return hit

    def _alpha_wheel(self) -> float:
        """Current half-gap estimate at the wheel (rad), at least a tenth of the nominal."""
        x = self.ekf.kf.x
        return max(0.5 * (x.item(O_POS) - x.item(O_NEG)), 0.1 * self._nominal_alpha_wheel)

    @property
    def compliance_scale(self) -> float:
        """λ alone (cheap: read every cycle)."""
        value: float = self.ekf.kf.x.item(LAMBDA)
        return value

    @property
    def compliance(self) -> tuple[float, float]:
        """(λ, std of λ): the shafts' compliance against the nominal model (true twist /
        model twist; 1.1 = 10 % softer than nominal)."""
        kf = self.ekf.kf
        return kf.x.item(LAMBDA), math.sqrt(max(kf.P.item(LAMBDA, LAMBDA), 0.0))

    @property
    def offsets_rad(self) -> tuple[float, float]:
        """(o+, o-) at the wheel, rad."""
        x = self.ekf.kf.x
        return x.item(O_POS), x.item(O_NEG)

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
        position_contact_side: int,
        position_twist_rad: float,
        engine_torque_nm: float,
        relative_angle_rad: float,
        relative_angle_var: float,
    ) -> None:
        """One cycle.

        Units and frames (positive = driving forward): ``w1`` the output-shaft speed / n_fd
        and ``w2`` the mean driven-wheel speed, rad/s in the wheel frame, ``w1_var`` and
        ``w2_var`` their measurement variances, (rad/s)²; ``source_torque_nm`` the torque
        at the gearbox input over the cycle (Nm: the engine's through a locked clutch,
        ±capacity while it slips; the position observer's), ``locked`` whether its clutch
        was locked; ``engine_torque_nm`` the engine's actual torque, Nm;
        ``gear_ratio`` the gearbox ratio n_gb; ``mass_kg`` the vehicle mass in use;
        ``position_twist_rad`` the position observer's lumped shaft twist on the nominal
        model, rad at the wheel (positive carries drive torque).
        ``position_contact_side``: the position observer's mode (+1, -1, 0 gap);
        ``relative_angle_rad``: the ECU's odometry of θd = θ_os/n_fd - θ_w since
        the observers started (wheel frame); ``relative_angle_var`` its
        variance growth over this cycle.
        """
        ekf = self.ekf
        kf = ekf.kf
        if not ekf.check():
            kf.x[W1], kf.x[W2] = w1, w2
        self._mode_logic(engine_torque_nm, position_contact_side, position_twist_rad)
        waiting = self.mode == WAITING
        free = waiting and not self._in_contact_wait
        phi, gamma, h_bar, ub0, ub1 = self._mode_matrices(gear_ratio, locked, free, mass_kg)
        q = self._q_wait if free else self._q_contact
        # the odometry drifts (integrated speed noise): o+ and o- follow it together
        q[O_POS, O_POS] = q[O_NEG, O_NEG] = relative_angle_var + self._q_size
        q[O_POS, O_NEG] = q[O_NEG, O_POS] = relative_angle_var - self._q_size
        if not locked:
            # the slipping clutch's torque is the capacity estimate, not a measurement: its
            # error into the speeds' process noise (into the twist's too, the size beside the
            # baseline controller on softer shafts ended 23 % off: docs/observer-model.md)
            p = self.p
            sig = p.slip_torque_error_fraction * abs(source_torque_nm) + p.slip_torque_error_nm
            var = sig * sig
            g1, g2 = gamma.item(W1, 0), gamma.item(W2, 0)
            qs = self._q_slip
            np.copyto(qs, q)  # and scalar writes: with np.outer the ECU step was 13 µs slower
            qs[W1, W1] += g1 * g1 * var
            qs[W2, W2] += g2 * g2 * var
            qs[W1, W2] += g1 * g2 * var
            qs[W2, W1] = qs[W1, W2]
            q = qs  # the speeds only
        ekf.predict(phi, gamma, source_torque_nm, q)
        h_speed, h_pos, h_neg = self._h_speed, self._h_pos, self._h_neg
        if self._period_means:
            # the mode's cycle-mean rows into its measurement matrix, only when they change
            # (they are cached per mode: the same object while the mode holds)
            if waiting:
                h_speed = self._hm_speed
                if self._hm_rows[0] is not h_bar:
                    h_speed[:2, :N_CORE] = h_bar
                    self._hm_rows[0] = h_bar
            elif self.mode == POSITIVE:
                h_pos = self._hm_pos
                if self._hm_rows[1] is not h_bar:
                    h_pos[:2, :N_CORE] = h_bar
                    self._hm_rows[1] = h_bar
            else:
                h_neg = self._hm_neg
                if self._hm_rows[2] is not h_bar:
                    h_neg[:2, :N_CORE] = h_bar
                    self._hm_rows[2] = h_bar
            w1 -= ub0 * source_torque_nm
            w2 -= ub1 * source_torque_nm
        if waiting:
            self._z2[0], self._z2[1] = w1, w2
            self._r2[0, 0], self._r2[1, 1] = w1_var, w2_var
            ekf.update(self._z2, h_speed, self._r2)
            return
        # contact σ: speeds and the offset relation θd = λ s + o_σ in one update; the
        # relation is bilinear in (λ, s): linearised at the prediction, its row is
        # [.. λ at s, 1 at o_σ, s at λ] and z gets + λ s so that y = θd - (λ s + o_σ)
        twist = kf.x.item(TWIST)
        lam = kf.x.item(LAMBDA)
        own = O_POS if self.mode == POSITIVE else O_NEG
        h = h_pos if self.mode == POSITIVE else h_neg
        h[2, TWIST] = lam
        h[2, LAMBDA] = twist
        z, r = self._z3, self._r3
        z[0], z[1], z[2] = w1, w2, relative_angle_rad + lam * twist
        r[0, 0], r[1, 1] = w1_var, w2_var
        p = self.p
        r[2, 2] = p.offset_noise_rad**2 + (p.twist_model_error_fraction * twist) ** 2
        # the first offset measurements after a crossing carry the news: never gate them;
        # and if the first one is far off (a size change: wear, a step), say so in P
        if self._fresh_cycles == _UNGATED_CYCLES:
            y = relative_angle_rad - (lam * twist + kf.x.item(own))
            row = h[2]
            s_row = float(row.dot(kf.P).dot(row)) + r[2, 2]
            if y * y > _CHANGE_SIGMAS**2 * s_row:
                kf.P[own, own] += y * y
                self.changes_detected += 1
        gated = self._fresh_cycles == 0
        # λ is learned only where the twist is large against the gap and the contact has
        # settled: at low twist a small model error would read as a large compliance error
        informative = gated and abs(twist) >= p.compliance_min_twist_gaps * self._alpha_wheel()
        self._fresh_cycles = max(0, self._fresh_cycles - 1)
        resets = ekf.resets
        ekf.update(z, h, r, gated, frozen=() if informative else _FROZEN_LAMBDA, slow=(LOAD,))
        if ekf.resets != resets:
            # diverged: the reset state is stale, restart from the measurements now
            self.resync(w1, w2, self.mode, position_twist_rad, relative_angle_rad)

    def _mode_logic(self, torque: float, position_side: int, twist: float) -> None:
        hyst = self.p.sign_hysteresis_nm
        if self.mode != WAITING:
            if self.mode * torque < -hyst:
                self.mode = WAITING
                self.target = 1 if torque > 0 else -1
                self._start_wait(position_side, twist)
            return
        self._wait_cycles += 1
        if self.target * torque < -hyst:
            # torque turned back before the new contact: wait for the other side again
            self.target = -self.target
            self._start_wait(position_side, twist)
            return
        done = self._wait_cycles >= self._min_wait and position_side == self.target
        if done or self._wait_cycles >= self._max_wait:
            self.mode = self.target
            self.reversals += 1
            if not self._in_contact_wait:
                self._open_twist(twist)
            self._in_contact_wait = False
            self._fresh_cycles = _UNGATED_CYCLES
            # forget a little at every new contact, so a size change is followed
            own = O_POS if self.mode == POSITIVE else O_NEG
            self.ekf.kf.P[own, own] += self._forget_var

    def _start_wait(self, position_side: int, twist: float) -> None:
        """A wait for the ``target`` contact begins. If the position observer already
        reports that contact (a fast crossing, over before the torque sign turned), there
        is no gap left to wait through: the dynamics stay on the contact model from the
        observer's twist and only the offset measurements wait (on the free model, a
        slipping clutch's input-side speed state drifts off the contact model's, and
        the first offset measurement read that as a size change)."""
        self._wait_cycles = 0
        self._in_contact_wait = position_side == self.target
        if self._in_contact_wait:
            self._open_twist(twist)

    def _open_twist(self, twist: float = 0.0) -> None:
        """At a new contact, restart the twist from the position observer's contact model."""
        kf = self.ekf.kf
        kf.x[TWIST] = twist
        p: FloatArray = kf.P
        p[TWIST, :] = 0.0
        p[:, TWIST] = 0.0
        p[TWIST, TWIST] = (0.1 * abs(twist) + 2.0e-4) ** 2
