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
measurement matrix. filterpy's ``predict`` is used as is; the update applies
filterpy's own equations (gain from S = H P Hᵀ + R, Joseph form
P = (I-KH) P (I-KH)ᵀ + K R Kᵀ) in place, because ``EKF.update`` allocates a
dozen arrays, inverts S explicitly and deep-copies z on every call (about
4x the cost, measured with ``ecu bench``). ``x``/``P`` stay in the filterpy
object, so its attributes (``x``, ``P``, ``y``, ``S``, ``K``) mean what they
always mean. Products are ``ndarray.dot``, as filterpy writes them, not ``@``:
the same BLAS call with the same results, at half the call cost on 8x8 arrays
(0.34 against 0.69 us), which is most of a product this small.
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from scipy.linalg.lapack import dpotrf as _potrf
from scipy.stats import chi2

from ecu.model import FloatArray
from ecu.params import FilterGuards

_FULL_CHECK_CYCLES = 10
_MAX_INFLATION = 10.0
DROPPED_VAR = 1.0e6  # a measurement row's variance once it is left out of an update
_SUM = np.add.reduce  # ndarray.sum / .min without their Python wrappers (same results)
_MIN = np.minimum.reduce


def _small_inverse(s: FloatArray) -> FloatArray | None:
    """Inverse of a 1x1, 2x2 or 3x3 innovation covariance (closed form), None if singular."""
    if s.shape[0] == 1:
        v = float(s[0, 0])
        return np.array([[1.0 / v]]) if v > 0.0 and math.isfinite(v) else None
    if s.shape[0] == 3:
        (a, b, c), (d, e, f), (g, h, i) = s.tolist()
        co_a, co_b, co_c = e * i - f * h, -(d * i - f * g), d * h - e * g
        det = a * co_a + b * co_b + c * co_c
        if not (det > 0.0 and math.isfinite(det)):
            return None
        inv3: FloatArray = np.array(
            [
                [co_a, -(b * i - c * h), b * f - c * e],
                [co_b, a * i - c * g, -(a * f - c * d)],
                [co_c, -(a * h - b * g), a * e - b * d],
            ]
        )
        inv3 /= det
        return inv3
    if s.shape[0] == 2:
        (a, b), (c, d) = s.tolist()
        det = a * d - b * c
        if not (det > 0.0 and math.isfinite(det)):
            return None
        return np.array([[d / det, -b / det], [-c / det, a / det]])
    try:
        out: FloatArray = np.asarray(np.linalg.inv(s), dtype=np.float64)
    except np.linalg.LinAlgError:
        return None
    return out


class GuardedEkf:
    """One EKF with guards; ``x``/``P`` live in ``self.kf`` (filterpy)."""

    def __init__(self, dim_x: int, guards: FilterGuards) -> None:
        self.guards = guards
        self.kf = ExtendedKalmanFilter(dim_x=dim_x, dim_z=2)
        self.dim_x = dim_x
        self._x0: FloatArray = np.zeros(dim_x)
        self._p0: FloatArray = np.eye(dim_x)
        self.valid = True
        self.resets = 0
        self.last_nis = 0.0
        self.last_y: FloatArray = np.zeros(0)
        self.last_s: FloatArray = np.zeros((0, 0))
        #: the innovation of the row the last update left out as an outlier, 0.0 if none
        self.last_dropped = 0.0
        self.rejects = 0
        self._consecutive_rejects = 0
        self._divergent_cycles = 0
        self._good_cycles = 0
        self._u: FloatArray = np.zeros(1)
        self._eye: FloatArray = np.eye(dim_x)
        self._since_check = 0
        self.repairs = 0
        # NIS gates with the same false-reject probability for 1..3 measurement rows
        self._gates = {n: float(chi2.ppf(1.0 - guards.gate_probability, n)) for n in (1, 2, 3)}

    def gate(self, rows: int) -> float:
        """The NIS gate for a measurement of ``rows`` (1..3) rows."""
        return self._gates[rows]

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

    def distrust(self) -> None:
        """Mark invalid without touching the state: valid again after ``recovery_cycles``
        sane updates (an external plausibility check found the estimate wrong)."""
        self.valid = False
        self._good_cycles = 0

    def predict(self, phi: FloatArray, gamma: FloatArray, u: float, q: FloatArray) -> None:
        kf = self.kf
        kf.F = phi
        kf.B = gamma
        kf.Q = q
        self._u[0] = u
        kf.predict(self._u)  # F P Fᵀ + Q: the update that follows repairs P

    def update(
        self,
        z: FloatArray,
        h: FloatArray,
        r: FloatArray,
        gated: bool = True,
        frozen: tuple[int, ...] = (),
        screen: tuple[int, float] | None = None,
        slow: tuple[int, ...] = (),
    ) -> bool:
        """Gated update with measurement matrix ``h`` (rows <= 3); True if accepted.

        ``frozen``: *consider* states (Schmidt-Kalman): their gain rows are zero,
        so this measurement does not move them, while the Joseph form keeps
        their covariance and cross-covariances consistent with the correction of
        the others. For a parameter this measurement carries no trustworthy
        information about (the compliance scale at low twist).

        ``screen`` (row, sigmas): that row, when its innovation is beyond ``sigmas``
        of its own variance, is left out (``r`` is diagonal: its variance becomes
        :data:`DROPPED_VAR`, in ``r`` itself, so later updates with the same ``r`` leave
        it out too) and its innovation kept in :attr:`last_dropped`; the other rows
        still count, gated or not.

        ``slow``: states that change slowly by model (random walks: a road load) and are
        held as ``frozen`` for an update let through ungated (``gated=False``) whose NIS is
        beyond the gate: such an innovation is the switching model's error at an instant of
        switching, which the fast states must follow and a slow state would keep for good.
        """
        kf = self.kf
        y = z - h.dot(kf.x)
        pht = kf.P.dot(h.T)
        s = h.dot(pht) + r
        self.last_dropped = 0.0
        if screen is not None:
            i, sigmas = screen
            yi = float(y[i])
            if yi * yi > sigmas * sigmas * float(s[i, i]):
                s[i, i] += DROPPED_VAR - r[i, i]
                r[i, i] = DROPPED_VAR
                self.last_dropped = yi
        si = _small_inverse(s)
        nis = float(y.dot(si).dot(y)) if si is not None else math.inf
        self.last_nis = nis
        self.last_y, self.last_s = y, s  # this update's innovation and its covariance
        g = self.guards
        if not math.isfinite(nis):
            self._diverged()
            return False
        if gated and nis > g.divergence_nis:
            self._divergent_cycles += 1
            if self._divergent_cycles >= g.divergence_cycles:
                self._diverged()
                return False
        else:
            self._divergent_cycles = 0
        gate = self._gates[h.shape[0]]
        if gated and nis > gate:
            self._consecutive_rejects += 1
            self.rejects += 1
            if self._consecutive_rejects < g.max_consecutive_rejects:
                return False
            # persistent innovation: a real change; open up and follow it
            kf.P *= min(_MAX_INFLATION, nis / gate)
        self._consecutive_rejects = 0
        assert si is not None
        if slow and not gated and nis > gate:
            frozen = (*frozen, *slow)
        self._joseph_update(y, s, si, pht, h, r, frozen)
        self._repair()
        if not self.valid:
            self._good_cycles += 1
            if self._good_cycles >= g.recovery_cycles:
                self.valid = True
        return True

    def _joseph_update(
        self,
        y: FloatArray,
        s: FloatArray,
        si: FloatArray,
        pht: FloatArray,
        h: FloatArray,
        r: FloatArray,
        frozen: tuple[int, ...] = (),
    ) -> None:
        kf = self.kf
        k = pht.dot(si)
        for i in frozen:
            k[i, :] = 0.0
        kf.x += k.dot(y)
        i_kh = self._eye - k.dot(h)
        p = i_kh.dot(kf.P).dot(i_kh.T) + k.dot(r).dot(k.T)
        # symmetrised here (the Joseph form is symmetric only up to rounding): as a
        # new array, p + pᵀ costs a third less than p += pᵀ, which must copy pᵀ first
        p = p + p.T
        p *= 0.5
        kf.P = p
        kf.y, kf.S, kf.K = y, s, k

    def check(self) -> bool:
        """Finite state and covariance; resets (and returns False) if not."""
        kf = self.kf
        # one reduction each: x·x and a sum are finite only if every element is (one
        # that overflows from finite elements, |x| beyond 1e154 or P's beyond 1e308, is a
        # divergence too); x·x is BLAS's ddot, half the cost of the ufunc's own reduce,
        # which is what ndarray.sum calls through a Python wrapper
        x = kf.x
        if not (math.isfinite(x.dot(x)) and math.isfinite(_SUM(kf.P, None))):
            self._diverged()
            return False
        return True

    def _diverged(self) -> None:
        self.reset()

    def _repair(self) -> None:
        """Keep the (symmetrised) P positive definite.

        A full check (Cholesky, LAPACK's ``dpotrf`` called directly: numpy's
        wrapper costs six times as much for the same answer) runs when a
        diagonal element is not positive and every ``_FULL_CHECK_CYCLES``
        steps; if it fails, eigenvalues are floored at ``guards.eigen_floor``.
        """
        p = self.kf.P
        self._since_check += 1
        if self._since_check < _FULL_CHECK_CYCLES and _MIN(p.diagonal()) > 0.0:
            return
        self._since_check = 0
        if _potrf(p, 1, 0)[1] != 0:  # info: 0 = factorised, so positive definite
            self.repairs += 1
            w, v = np.linalg.eigh(p)
            np.maximum(w, self.guards.eigen_floor, out=w)
            self.kf.P = (v * w) @ v.T
