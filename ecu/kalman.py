"""filterpy's ExtendedKalmanFilter with the guards it lacks.

filterpy gives the predict/update vocabulary and holds the state. Around it this
module adds: a periodic symmetrisation and Cholesky check with an eigenvalue-floor
repair when P stops being positive definite, finite-value checks, innovation gating
on the normalised innovation squared (NIS, chi-square), a re-opening gate (a run of
rejected innovations is a real change, not an outlier: P is inflated so the filter
follows it), and divergence detection (non-finite state, or NIS far beyond the gate
for several cycles) that resets the filter and marks it invalid until it has seen
sane innovations for a while.

The models here are linear per mode, so the "Jacobian" is the constant measurement
matrix. The predict and the update are filterpy's equations written out in place,
because ``EKF.update`` allocates a dozen arrays, inverts S explicitly and deep-copies
z on every call (about 4x the cost, measured with ``ecu bench``), and ``predict``
copies x and P through ``np.copy``. The update whitens the innovation with the
Cholesky factor of S = H P Hᵀ + R (closed form up to 3x3) and corrects P by
G Gᵀ = K S Kᵀ: for the optimal gain, the Joseph form expanded exactly, in three
products instead of seven (:meth:`GuardedEkf._correct`). ``x``/``P`` stay in the
filterpy object, so its attributes (``x``, ``P``, ``F``, ``B``, ``Q``, ``x_prior``,
``y``, ``S``) mean what they always mean. Products are ``ndarray.dot``, as filterpy
writes them, not ``@``: the same BLAS call with the same results, at half the call
cost on 8x8 arrays (0.34 against 0.69 us), which is most of a product this small.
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
_INF = math.inf


def _whiten(s: list[list[float]], y: list[float]) -> tuple[FloatArray, list[float], float] | None:
    """For a 1x1..3x3 innovation covariance S = L Lᵀ (Cholesky, closed form) and its
    innovation y: (W, v, NIS) with W = L⁻ᵀ, the whitened innovation v = L⁻¹y and
    NIS = |v|² = yᵀS⁻¹y; None if S is not positive definite or not finite.

    With them the update needs no S⁻¹: G = PHᵀW gives the correction K y = G v of the
    state (K = PHᵀS⁻¹ = G Wᵀ) and K S Kᵀ = G Gᵀ (= PHᵀS⁻¹HP, symmetric by
    construction) of the covariance."""
    m = len(s)
    if m > 3:
        raise ValueError(f"a Kalman update takes 1 to 3 measurement rows, not {m}")
    a = s[0][0]
    if not 0.0 < a < _INF:  # (NaN fails both)
        return None
    l11 = math.sqrt(a)
    i11 = 1.0 / l11
    if m == 1:
        v1 = y[0] * i11
        return np.array([[i11]]), [v1], v1 * v1
    l21 = s[1][0] * i11
    d2 = s[1][1] - l21 * l21
    if not 0.0 < d2 < _INF:
        return None
    l22 = math.sqrt(d2)
    i22 = 1.0 / l22
    i21 = -l21 * i11 * i22
    v1 = y[0] * i11
    v2 = i21 * y[0] + i22 * y[1]
    if m == 2:
        return np.array([[i11, i21], [0.0, i22]]), [v1, v2], v1 * v1 + v2 * v2
    l31 = s[2][0] * i11
    l32 = (s[2][1] - l31 * l21) * i22
    d3 = s[2][2] - l31 * l31 - l32 * l32
    if not 0.0 < d3 < _INF:
        return None
    i33 = 1.0 / math.sqrt(d3)
    i32 = -l32 * i22 * i33
    i31 = -(l31 * i11 + l32 * i21) * i33
    v3 = i31 * y[0] + i32 * y[1] + i33 * y[2]
    w: FloatArray = np.array([[i11, i21, i31], [0.0, i22, i32], [0.0, 0.0, i33]])
    return w, [v1, v2, v3], v1 * v1 + v2 * v2 + v3 * v3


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
        self._ones: FloatArray = np.ones(dim_x * dim_x)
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
        """x = Φx + Γu, P = ΦPΦᵀ + Q: filterpy's ``predict`` equations, written out (its
        ``predict_x`` call and two ``np.copy`` calls were a tenth of the step). ``F``, ``B``,
        ``Q`` and ``x_prior`` mean what filterpy's do; ``P_prior`` is the predicted P
        itself, not a copy (nothing here reads it)."""
        kf = self.kf
        kf.F = phi
        kf.B = gamma
        kf.Q = q
        self._u[0] = u
        x = phi.dot(kf.x)
        x += gamma.dot(self._u)
        kf.x = x
        kf.P = kf.P_prior = phi.dot(kf.P).dot(phi.T) + q  # the update that follows repairs P
        kf.x_prior = x.copy()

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
        so this measurement does not move them, while their covariance and
        cross-covariances stay consistent with the correction of the others (the
        Joseph form's, :meth:`_correct`). For a parameter this measurement carries no
        trustworthy information about (the compliance scale at low twist).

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
        white = _whiten(s.tolist(), y.tolist())
        nis = white[2] if white is not None else math.inf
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
            # persistent innovation: a real change; open up and follow it (the gain from
            # the inflated P, which the correction below starts from)
            inflation = min(_MAX_INFLATION, nis / gate)
            kf.P *= inflation
            pht *= inflation
            s = h.dot(pht) + r
            white = _whiten(s.tolist(), y.tolist())
            if white is None:
                self._diverged()
                return False
        self._consecutive_rejects = 0
        assert white is not None
        if slow and not gated and nis > gate:
            frozen = (*frozen, *(i for i in slow if i not in frozen))  # each state once
        self._correct(y, s, white[0], white[1], pht, frozen)
        self._repair()
        if not self.valid:
            self._good_cycles += 1
            if self._good_cycles >= g.recovery_cycles:
                self.valid = True
        return True

    def _correct(
        self,
        y: FloatArray,
        s: FloatArray,
        w: FloatArray,
        v: list[float],
        pht: FloatArray,
        frozen: tuple[int, ...] = (),
    ) -> None:
        """x += K y and P -= K S Kᵀ, the optimal gain K = PHᵀS⁻¹ through the whitened
        G = PHᵀW, W = L⁻ᵀ (S = L Lᵀ), v = L⁻¹y: K y = G v, K S Kᵀ = G Gᵀ.

        For the optimal gain this is the Joseph form (I-KH)P(I-KH)ᵀ + KRKᵀ expanded, in
        three products instead of seven. With ``frozen`` (Schmidt) states the gain's rows
        for them are zero, and the same expansion gives P - G Gᵀ everywhere but the frozen
        x frozen block, which keeps its value: element ij of the Joseph form's correction
        is M_ij·(1 - (1 - d_i)(1 - d_j)), d_i = 0 on a frozen row. G Gᵀ is symmetric by
        construction, so P stays as symmetric as the prediction left it (the periodic
        full check in :meth:`_repair` symmetrises it)."""
        kf = self.kf
        g = pht.dot(w)
        p0 = kf.P
        p = p0 - g.dot(g.T)
        dx = g.dot(v)
        for i in frozen:
            dx[i] = 0.0
            for j in frozen:
                p[i, j] = p0[i, j]
        kf.x += dx
        kf.P = p
        kf.y, kf.S = y, s

    def check(self) -> bool:
        """Finite state and covariance; resets (and returns False) if not."""
        kf = self.kf
        # a sum is finite only if every element is (one that overflows from finite
        # elements, beyond 1e308, is a divergence too): P's through BLAS's ddot against
        # ones (half the cost of the ufunc's own reduce), the state's in Python (a third of
        # x·x: most of a numpy call on 8 elements is the call)
        if not (math.isfinite(sum(kf.x.tolist())) and math.isfinite(kf.P.ravel().dot(self._ones))):
            self._diverged()
            return False
        return True

    def _diverged(self) -> None:
        self.reset()

    def _repair(self) -> None:
        """Keep P symmetric and positive definite.

        A full check runs when a diagonal element is not positive and every
        ``_FULL_CHECK_CYCLES`` updates: P is symmetrised (the prediction's F P Fᵀ is
        symmetric only up to rounding; the correction keeps whatever asymmetry it finds),
        then factorised (Cholesky, LAPACK's ``dpotrf`` called directly: numpy's wrapper
        costs six times as much for the same answer); if that fails, eigenvalues are
        floored at ``guards.eigen_floor``.
        """
        p = self.kf.P
        self._since_check += 1
        if self._since_check < _FULL_CHECK_CYCLES and min(p.diagonal().tolist()) > 0.0:
            return
        self._since_check = 0
        p = p + p.T
        p *= 0.5
        self.kf.P = p
        if _potrf(p, 1, 0)[1] != 0:  # info: 0 = factorised, so positive definite
            self.repairs += 1
            w, v = np.linalg.eigh(p)
            np.maximum(w, self.guards.eigen_floor, out=w)
            p = (v * w) @ v.T
            p = p + p.T
            p *= 0.5
            self.kf.P = p
