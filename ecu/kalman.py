"""filterpy's ExtendedKalmanFilter with the guards it lacks.

filterpy gives the predict/update vocabulary and the Joseph-form covariance
update. Around it this module adds: symmetrisation after every step, a
Cholesky check with an eigenvalue-floor repair when P stops being positive
definite, finite-value checks, innovation gating on the normalised
innovation squared (NIS, chi-square), a re-opening gate (a run of rejected
innovations is a real change, not an outlier: P is inflated so the filter
follows it), and divergence detection (non-finite state, or NIS far beyond
the gate for several cycles) that resets the filter and marks it invalid
until it has seen sane innovations for a while.

The models here are linear per mode, so the "Jacobian" is the constant
measurement matrix; the callbacks handed to filterpy return preallocated
arrays (no per-step closures).
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from ecu.model import FloatArray
from ecu.params import FilterGuards


class GuardedEkf:
    """One EKF with guards; ``x``/``P`` live in ``self.kf`` (filterpy)."""

    def __init__(self, dim_x: int, guards: FilterGuards) -> None:
        self.guards = guards
        self.kf = ExtendedKalmanFilter(dim_x=dim_x, dim_z=2)
        self.dim_x = dim_x
        self._h: FloatArray = np.zeros((2, dim_x))
        self._x0: FloatArray = np.zeros(dim_x)
        self._p0: FloatArray = np.eye(dim_x)
        self.valid = True
        self.resets = 0
        self.last_nis = 0.0
        self.rejects = 0
        self._consecutive_rejects = 0
        self._divergent_cycles = 0
        self._good_cycles = 0
        self._u: FloatArray = np.zeros(1)

    # filterpy callbacks: constant H, prediction H x
    def _jacobian(self, _x: FloatArray) -> FloatArray:
        return self._h

    def _hx(self, x: FloatArray) -> FloatArray:
        out: FloatArray = self._h @ x
        return out

    def initialise(self, x0: FloatArray, p0: FloatArray) -> None:
        """Set the state and covariance (also remembered for divergence resets)."""
        self._x0 = x0.copy()
        self._p0 = p0.copy()
        self.kf.x = x0.copy()
        self.kf.P = p0.copy()

    def reset(self, x0: FloatArray | None = None) -> None:
        """Back to the initial covariance (and ``x0`` or the initial state); mark invalid."""
        self.kf.x = (self._x0 if x0 is None else x0).copy()
        self.kf.P = self._p0.copy()
        self.valid = False
        self.resets += 1
        self._good_cycles = 0
        self._divergent_cycles = 0
        self._consecutive_rejects = 0

    def predict(self, phi: FloatArray, gamma: FloatArray, u: float, q: FloatArray) -> None:
        kf = self.kf
        kf.F = phi
        kf.B = gamma
        kf.Q = q
        self._u[0] = u
        kf.predict(self._u)
        self._repair()

    def update(self, z: FloatArray, h: FloatArray, r: FloatArray) -> bool:
        """Gated update with measurement matrix ``h`` (rows <= 2); True if accepted."""
        kf = self.kf
        rows = h.shape[0]
        if rows != self._h.shape[0]:
            self._h = np.zeros((rows, self.dim_x))
        self._h[:] = h
        y = z - h @ kf.x
        s = h @ kf.P @ h.T + r
        try:
            nis = float(y @ np.linalg.solve(s, y))
        except np.linalg.LinAlgError:
            nis = math.inf
        self.last_nis = nis
        g = self.guards
        if not math.isfinite(nis):
            self._diverged()
            return False
        if nis > g.divergence_nis:
            self._divergent_cycles += 1
            if self._divergent_cycles >= g.divergence_cycles:
                self._diverged()
                return False
        else:
            self._divergent_cycles = 0
        if nis > g.gate_chi2:
            self._consecutive_rejects += 1
            self.rejects += 1
            if self._consecutive_rejects < g.max_consecutive_rejects:
                return False
            # persistent innovation: a real change; open up and follow it
            kf.P *= nis / g.gate_chi2
        self._consecutive_rejects = 0
        kf.update(z, self._jacobian, self._hx, R=r)
        self._repair()
        if not self.valid:
            self._good_cycles += 1
            if self._good_cycles >= g.recovery_cycles:
                self.valid = True
        return True

    def check(self) -> bool:
        """Finite state and covariance; resets (and returns False) if not."""
        kf = self.kf
        if not (np.isfinite(kf.x).all() and np.isfinite(kf.P).all()):
            self._diverged()
            return False
        return True

    def _diverged(self) -> None:
        self.reset()

    def _repair(self) -> None:
        """Keep P symmetric positive definite (symmetrise; eigenvalue floor if needed)."""
        p = self.kf.P
        p += p.T
        p *= 0.5
        try:
            np.linalg.cholesky(p)
        except np.linalg.LinAlgError:
            w, v = np.linalg.eigh(p)
            np.maximum(w, self.guards.eigen_floor, out=w)
            self.kf.P = (v * w) @ v.T
