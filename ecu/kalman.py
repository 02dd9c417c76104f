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
matrix. The predict and the update are filterpy's equations written out, because
``EKF.update`` allocates a dozen arrays, inverts S explicitly and deep-copies z on every
call (about 4x the cost, measured with ``ecu bench``), and ``predict`` copies x and P
through ``np.copy``. The update whitens the innovation with the Cholesky factor of
S = H P Hᵀ + R and corrects P by G Gᵀ = K S Kᵀ: for the optimal gain, the Joseph form
expanded exactly, in three products instead of seven (:meth:`GuardedEkf._correct`).
``x``/``P`` stay in the filterpy object, so its attributes (``x``, ``P``, ``F``, ``B``,
``Q``, ``x_prior``, ``y``, ``S``) mean what they always mean, with one difference: the
predict and the update change ``x`` and ``P`` in place, so an array taken from them
follows the filter (copy it to keep a value), and ``P_prior`` is ``P`` itself.

The arithmetic runs in compiled kernels (numba, below), one call each for the
prediction, the innovation with its whitening, the correction and the finite check.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt
from filterpy.kalman import ExtendedKalmanFilter
from numba import njit
from scipy.linalg.lapack import dpotrf as _potrf
from scipy.stats import chi2

from ecu.model import FloatArray
from ecu.params import FilterGuards

_FULL_CHECK_CYCLES = 10
_MAX_INFLATION = 10.0
DROPPED_VAR = 1.0e6  # a measurement row's variance once it is left out of an update


# --- compiled kernels ----------------------------------------------------------------
# The filters have 5 and 8 states. At that size a numpy call is mostly its own overhead
# (about a microsecond each on these machines; an update made fifteen, the step 23
# products). Each kernel is one compiled call for what was three to fifteen numpy calls,
# written as plain loops, so each sum runs in the order the source gives (no
# reassociation, no fused multiply-add): the same inputs give the same bits, and no BLAS
# kernel picks the order by machine. They work in place, in arrays the filter owns,
# because an array a compiled function creates costs more to hand back to Python
# (~1.3 us) than its arithmetic. Each is compiled at import for the one signature it
# takes (C-contiguous float64), so no step waits for the compiler, and cached: beside
# this file, or in NUMBA_CACHE_DIR (the service sets one: its install is read-only).
_V = "float64[::1]"
_M = "float64[:, ::1]"


def _kernel(signature: str) -> Callable[[Callable[..., Any]], Any]:
    """``numba.njit(signature, cache=True)``, or without the cache when numba finds no
    writable place for one (it raises then): the kernel is compiled at every start."""

    def compile_kernel(fn: Callable[..., Any]) -> Any:
        try:
            return njit(signature, cache=True)(fn)
        except RuntimeError:  # "cannot cache function ...: no locator available"
            return njit(signature)(fn)

    return compile_kernel


@_kernel(f"void({_V}, {_V}, {_M}, {_M}, {_M}, float64, {_M}, {_M})")
def _predict_kernel(
    x: FloatArray,
    x_prior: FloatArray,
    p: FloatArray,
    phi: FloatArray,
    gamma: FloatArray,
    u: float,
    q: FloatArray,
    scratch: FloatArray,
) -> None:
    """In place: x = Φx + Γu (Γ a column; ``x_prior`` gets a copy), P = ΦPΦᵀ + Q,
    symmetric by construction (the upper triangle computed, the lower mirrored);
    ``scratch`` (n x n) holds ΦP."""
    n = x.shape[0]
    for i in range(n):
        acc = 0.0
        for k in range(n):
            acc += phi[i, k] * x[k]
        x_prior[i] = acc + gamma[i, 0] * u
    for i in range(n):
        x[i] = x_prior[i]
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += phi[i, k] * p[k, j]
            scratch[i, j] = acc
    for i in range(n):
        for j in range(i, n):
            acc = 0.0
            for k in range(n):
                acc += scratch[i, k] * phi[j, k]
            p[i, j] = acc + q[i, j]
            p[j, i] = p[i, j]


@_kernel(f"float64({_M}, {_V}, {_M}, {_V})")
def _whiten_kernel(s: FloatArray, y: FloatArray, w: FloatArray, v: FloatArray) -> float:
    """For an innovation covariance S = L Lᵀ (Cholesky) and its innovation y: writes
    W = L⁻ᵀ into ``w`` and the whitened innovation v = L⁻¹y into ``v``, and returns
    NIS = |v|² = yᵀS⁻¹y; inf when S is not positive definite or not finite.

    With them the update needs no S⁻¹: G = PHᵀW gives the correction K y = G v of the
    state (K = PHᵀS⁻¹ = G Wᵀ) and K S Kᵀ = G Gᵀ (= PHᵀS⁻¹HP, symmetric by
    construction) of the covariance."""
    m = y.shape[0]
    lo = np.zeros((m, m))
    for j in range(m):
        d = s[j, j]
        for k in range(j):
            d -= lo[j, k] * lo[j, k]
        if not 0.0 < d < np.inf:  # (NaN fails both)
            return np.inf
        lo[j, j] = np.sqrt(d)
        for i in range(j + 1, m):
            e = s[i, j]
            for k in range(j):
                e -= lo[i, k] * lo[j, k]
            lo[i, j] = e / lo[j, j]
    for i in range(m):  # w = L⁻ᵀ, upper triangular: L⁻¹ by forward substitution, transposed
        for j in range(m):
            w[i, j] = 0.0
    for j in range(m):
        w[j, j] = 1.0 / lo[j, j]
        for i in range(j + 1, m):
            e = 0.0
            for k in range(j, i):
                e -= lo[i, k] * w[j, k]
            w[j, i] = e / lo[i, i]
    nis = 0.0
    for i in range(m):
        acc = 0.0
        for k in range(i + 1):
            acc += w[k, i] * y[k]
        v[i] = acc
        nis += acc * acc
    return nis


@_kernel(
    f"UniTuple(float64, 2)({_V}, {_M}, {_M}, {_V}, {_M}, int64, float64,"
    f" {_V}, {_M}, {_M}, {_M}, {_V})"
)
def _innovation_kernel(
    x: FloatArray,
    p: FloatArray,
    h: FloatArray,
    z: FloatArray,
    r: FloatArray,
    screen_row: int,
    screen_sigmas: float,
    y: FloatArray,
    pht: FloatArray,
    s: FloatArray,
    w: FloatArray,
    v: FloatArray,
) -> tuple[float, float]:
    """Writes the innovation y = z - Hx, PHᵀ, S = HPHᵀ + R and their whitening (W, v,
    :func:`_whiten_kernel`) into the arrays given; returns (NIS, the innovation of the
    row screened out or 0.0).

    ``screen_row`` >= 0: that row, when its innovation is beyond ``screen_sigmas`` of its
    own variance, is left out: its variance becomes DROPPED_VAR, in ``r`` itself too."""
    m, n = h.shape
    for i in range(m):
        acc = 0.0
        for k in range(n):
            acc += h[i, k] * x[k]
        y[i] = z[i] - acc
    for i in range(n):
        for j in range(m):
            acc = 0.0
            for k in range(n):
                acc += p[i, k] * h[j, k]
            pht[i, j] = acc
    for i in range(m):
        for j in range(m):
            acc = 0.0
            for k in range(n):
                acc += h[i, k] * pht[k, j]
            s[i, j] = acc + r[i, j]
    dropped = 0.0
    if screen_row >= 0:
        yi = y[screen_row]
        if yi * yi > screen_sigmas * screen_sigmas * s[screen_row, screen_row]:
            s[screen_row, screen_row] += DROPPED_VAR - r[screen_row, screen_row]
            r[screen_row, screen_row] = DROPPED_VAR
            dropped = yi
    return _whiten_kernel(s, y, w, v), dropped


@_kernel(f"float64({_V}, {_M}, {_M}, {_M}, {_V}, boolean[::1], {_M})")
def _correct_kernel(
    x: FloatArray,
    p: FloatArray,
    pht: FloatArray,
    w: FloatArray,
    v: FloatArray,
    frozen: npt.NDArray[np.bool_],
    g: FloatArray,
) -> float:
    """In place: x += K y and P -= K S Kᵀ (symmetric by construction), through
    G = PHᵀW (into ``g``, n x m): K y = G v, K S Kᵀ = G Gᵀ; the ``frozen`` states as
    :meth:`GuardedEkf._correct` says. Returns P's smallest diagonal element (NaN if one
    is NaN)."""
    n, m = pht.shape
    for i in range(n):
        for j in range(m):
            acc = 0.0
            for k in range(m):
                acc += pht[i, k] * w[k, j]
            g[i, j] = acc
    low = np.inf
    nan = False
    for i in range(n):
        for j in range(i, n):
            if not (frozen[i] and frozen[j]):
                acc = 0.0
                for k in range(m):
                    acc += g[i, k] * g[j, k]
                p[i, j] -= acc
            p[j, i] = p[i, j]
        d = p[i, i]
        nan = nan or d != d
        low = min(low, d)
    for i in range(n):
        if not frozen[i]:
            acc = 0.0
            for k in range(m):
                acc += g[i, k] * v[k]
            x[i] += acc
    return np.nan if nan else low


@_kernel(f"boolean({_V}, {_M})")
def _finite_kernel(x: FloatArray, p: FloatArray) -> bool:
    """True if the sums of x and of P are finite: a sum is finite only if every element is
    (one that overflows from finite elements, beyond 1e308, is a divergence too)."""
    sx = 0.0
    for i in range(x.shape[0]):
        sx += x[i]
    sp = 0.0
    for i in range(p.shape[0]):
        for j in range(p.shape[1]):
            sp += p[i, j]
    return math.isfinite(sx) and math.isfinite(sp)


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
        self._masks: dict[tuple[int, ...], np.ndarray] = {}
        # the arrays the compiled kernels write into, owned here (see _predict_kernel);
        # per measurement rows m: y, PHᵀ, S, W, v and G
        self._x_prior: FloatArray = np.zeros(dim_x)
        self._scratch: FloatArray = np.zeros((dim_x, dim_x))
        self._work = {
            m: (np.zeros(m), np.zeros((dim_x, m)), np.zeros((m, m)), np.zeros((m, m)), np.zeros(m))
            for m in (1, 2, 3)
        }
        self._g = {m: np.zeros((dim_x, m)) for m in (1, 2, 3)}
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
        """x = Φx + Γu, P = ΦPΦᵀ + Q, in place: filterpy's ``predict`` equations, written
        out (its ``predict_x`` call and two ``np.copy`` calls were a tenth of the step).
        ``F``, ``B``, ``Q`` and ``x_prior`` mean what filterpy's do; ``P_prior`` is ``P``
        itself, not a copy (nothing here reads it)."""
        kf = self.kf
        kf.F = phi
        kf.B = gamma
        kf.Q = q
        _predict_kernel(kf.x, self._x_prior, kf.P, phi, gamma, u, q, self._scratch)
        kf.x_prior = self._x_prior
        kf.P_prior = kf.P  # the update that follows repairs P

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
        rows = h.shape[0]
        if rows > 3:
            raise ValueError(f"a Kalman update takes 1 to 3 measurement rows, not {rows}")
        row, sigmas = screen if screen is not None else (-1, 0.0)
        y, pht, s, w, v = self._work[rows]
        nis, self.last_dropped = _innovation_kernel(
            kf.x, kf.P, h, z, r, row, sigmas, y, pht, s, w, v
        )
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
        gate = self._gates[rows]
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
            self.last_s = s
            nis = _whiten_kernel(s, y, w, v)
            if not math.isfinite(nis):
                self._diverged()
                return False
        self._consecutive_rejects = 0
        if slow and not gated and nis > gate:
            frozen = (*frozen, *(i for i in slow if i not in frozen))  # each state once
        self._correct(y, s, w, v, pht, frozen)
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
        v: FloatArray,
        pht: FloatArray,
        frozen: tuple[int, ...] = (),
    ) -> None:
        """x += K y and P -= K S Kᵀ, the optimal gain K = PHᵀS⁻¹ through the whitened
        G = PHᵀW, W = L⁻ᵀ (S = L Lᵀ), v = L⁻¹y: K y = G v, K S Kᵀ = G Gᵀ.

        For the optimal gain this is the Joseph form (I-KH)P(I-KH)ᵀ + KRKᵀ expanded, in
        three products instead of seven. With ``frozen`` (Schmidt) states the gain's rows
        for them are zero, and the same expansion gives P - G Gᵀ everywhere but the frozen
        x frozen block, which keeps its value: element ij of the Joseph form's correction
        is M_ij·(1 - (1 - d_i)(1 - d_j)), d_i = 0 on a frozen row. The kernel computes
        the upper triangle and mirrors it, so P leaves the correction (and the prediction)
        exactly symmetric."""
        kf = self.kf
        mask = self._masks.get(frozen)
        if mask is None:
            mask = np.zeros(self.dim_x, dtype=np.bool_)
            mask[list(frozen)] = True
            self._masks[frozen] = mask
        low = _correct_kernel(kf.x, kf.P, pht, w, v, mask, self._g[pht.shape[1]])
        kf.y, kf.S = y, s
        self._repair(low)

    def check(self) -> bool:
        """Finite state and covariance; resets (and returns False) if not."""
        kf = self.kf
        if not _finite_kernel(kf.x, kf.P):
            self._diverged()
            return False
        return True

    def _diverged(self) -> None:
        self.reset()

    def _repair(self, low: float) -> None:
        """Keep P symmetric and positive definite.

        ``low`` is P's smallest diagonal element (the correction's). A full check runs when
        it is not positive and every ``_FULL_CHECK_CYCLES`` updates: P is symmetrised (the
        kernels keep it symmetric; a P set from outside may not be), then factorised
        (Cholesky, LAPACK's ``dpotrf`` called directly: numpy's wrapper costs six times as
        much for the same answer); if that fails, eigenvalues are floored at
        ``guards.eigen_floor``.
        """
        p = self.kf.P
        self._since_check += 1
        if self._since_check < _FULL_CHECK_CYCLES and low > 0.0:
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
