"""The guards around filterpy's EKF: PD covariance, finite checks, gating, divergence."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from ecu import kalman
from ecu.kalman import DROPPED_VAR, GuardedEkf
from ecu.params import FilterGuards


def _filter(guards: FilterGuards | None = None) -> GuardedEkf:
    f = GuardedEkf(2, guards or FilterGuards(recovery_cycles=3))
    f.initialise(np.zeros(2), np.eye(2))
    return f


PHI = np.array([[1.0, 0.01], [0.0, 1.0]])
GAMMA = np.array([[0.0], [0.01]])
Q = np.diag([1e-8, 1e-4])
H = np.array([[1.0, 0.0]])
R = np.array([[1e-4]])


def _run(f: GuardedEkf, n: int, z: float = 0.0) -> None:
    for _ in range(n):
        f.predict(PHI, GAMMA, 0.0, Q)
        f.update(np.array([z]), H, R)


def test_covariance_stays_symmetric_positive_definite() -> None:
    f = _filter()
    rng = np.random.default_rng(1)
    for _ in range(500):
        f.predict(PHI, GAMMA, float(rng.normal()), Q)
        f.update(np.array([rng.normal() * 0.01]), H, R)
        p = f.kf.P
        assert np.array_equal(p, p.T)
        assert np.linalg.eigvalsh(p).min() > 0.0


def test_indefinite_covariance_is_repaired_with_an_eigenvalue_floor() -> None:
    f = _filter()
    f.kf.P = np.array([[1.0, 2.0], [2.0, 1.0]])  # eigenvalues 3, -1
    for _ in range(12):  # the update repairs; a full check runs at least every 10 updates
        f.predict(np.eye(2), GAMMA, 0.0, np.zeros((2, 2)))
        f.update(np.array([0.0]), np.array([[0.0, 1.0]]), R)
    assert np.linalg.eigvalsh(f.kf.P).min() >= f.guards.eigen_floor * 0.99
    assert f.repairs >= 1


def test_single_outlier_is_gated() -> None:
    f = _filter()
    _run(f, 50)
    x_before = f.kf.x.copy()
    f.predict(PHI, GAMMA, 0.0, Q)
    assert not f.update(np.array([5.0]), H, R)
    assert f.rejects == 1
    assert np.allclose(f.kf.x, PHI @ x_before)


def test_a_screened_row_beyond_its_sigmas_is_left_out_and_the_others_still_count() -> None:
    """Two rows measure the two states; the second reads 5 (its noise is 0.01): it is
    left out of this update (and of any later one with the same ``r``) and the state
    moves as with the first row alone; a sane second row is kept."""
    f, alone = _filter(), _filter()
    _run(f, 50)
    _run(alone, 50)
    h2 = np.eye(2)
    r = np.diag([1e-4, 1e-4])
    f.predict(PHI, GAMMA, 0.0, Q)
    alone.predict(PHI, GAMMA, 0.0, Q)
    assert f.update(np.array([0.02, 5.0]), h2, r, screen=(1, 8.0))
    assert alone.update(np.array([0.02]), H, R)
    assert f.last_dropped == pytest.approx(5.0, abs=0.1)
    assert r[1, 1] == DROPPED_VAR
    assert np.allclose(f.kf.x, alone.kf.x, rtol=0.0, atol=1e-6)
    assert f.kf.x[0] > 0.001  # the first row moved the state (from ~0)
    r = np.diag([1e-4, 1e-4])
    f.predict(PHI, GAMMA, 0.0, Q)
    f.update(np.array([0.02, 0.0]), h2, r, screen=(1, 8.0))
    assert f.last_dropped == 0.0
    assert r[1, 1] == 1e-4


def test_persistent_change_reopens_the_gate_and_is_followed() -> None:
    f = _filter()
    _run(f, 50)
    _run(f, 60, z=1.0)  # a real step, not an outlier
    assert abs(f.kf.x[0] - 1.0) < 0.05
    assert f.valid


def test_non_finite_state_resets_and_marks_invalid_then_recovers() -> None:
    f = _filter()
    _run(f, 10)
    f.kf.x[0] = math.nan
    assert not f.check()
    assert not f.valid and f.resets == 1
    assert np.isfinite(f.kf.x).all()
    _run(f, 3)
    assert f.valid


def test_sustained_huge_innovations_count_as_divergence() -> None:
    g = FilterGuards(divergence_nis=100.0, divergence_cycles=3, max_consecutive_rejects=100)
    f = _filter(g)
    _run(f, 30)
    _run(f, 3, z=100.0)
    assert f.resets == 1
    assert not f.valid


@pytest.mark.parametrize("rows", [1, 2, 3])
def test_gates_follow_the_measurement_dimension(rows: int) -> None:
    f = GuardedEkf(3, FilterGuards())
    assert f._gates[rows] > 0.0
    assert f._gates[3] > f._gates[2] > f._gates[1]


def test_frozen_states_are_considered_not_estimated() -> None:
    """Schmidt-Kalman: a frozen state keeps its value, its covariance stays consistent."""
    f = GuardedEkf(2, FilterGuards())
    f.initialise(np.array([0.0, 1.0]), np.array([[1.0, 0.5], [0.5, 1.0]]))
    h = np.array([[1.0, 1.0]])  # the measurement sees both
    assert f.update(np.array([3.0]), h, R, frozen=(1,))
    assert f.kf.x[1] == 1.0  # the considered parameter did not move
    assert f.kf.x[0] == pytest.approx(1.0, abs=1e-4)  # gain P h/S = 1/2 of the innovation 2
    p = f.kf.P
    assert np.allclose(p, p.T) and np.all(np.linalg.eigvalsh(p) > 0.0)
    assert p[1, 1] == pytest.approx(1.0)  # no information was claimed about it
    assert p[0, 0] < 1.0
    g = GuardedEkf(2, FilterGuards())
    g.initialise(np.array([0.0, 1.0]), np.array([[1.0, 0.5], [0.5, 1.0]]))
    g.update(np.array([3.0]), h, R)
    assert g.kf.x[1] != 1.0 and g.kf.P[1, 1] < 1.0  # unfrozen, the same data moves it


def test_slow_states_learn_nothing_from_an_ungated_innovation_beyond_the_gate() -> None:
    """A crossing's ungated update lets a switching-model error through for the fast
    states; the slow ones (the position observer's road load) are held as consider states
    when its NIS is beyond the gate, and learn as usual from one within it."""
    h = np.array([[1.0, 1.0]])
    p0 = np.array([[1.0, 0.5], [0.5, 1.0]])
    outlier = GuardedEkf(2, FilterGuards())
    outlier.initialise(np.array([0.0, 1.0]), p0)
    z = np.array([1.0 + 30.0 * math.sqrt(3.0)])  # 30 σ of S = h P hᵀ + R
    assert outlier.update(z, h, R, gated=False, slow=(1,))
    assert outlier.last_nis > outlier.gate(1)
    assert outlier.kf.x[1] == 1.0 and outlier.kf.P[1, 1] == pytest.approx(1.0)
    assert outlier.kf.x[0] > 10.0  # the fast state still follows it
    within = GuardedEkf(2, FilterGuards())
    within.initialise(np.array([0.0, 1.0]), p0)
    assert within.update(np.array([2.0]), h, R, gated=False, slow=(1,))
    assert within.last_nis < within.gate(1)
    assert within.kf.x[1] != 1.0 and within.kf.P[1, 1] < 1.0
    gated = GuardedEkf(2, FilterGuards(max_consecutive_rejects=1))
    gated.initialise(np.array([0.0, 1.0]), p0)
    assert gated.update(z, h, R, gated=True, slow=(1,))  # re-opened: a real change
    assert gated.kf.x[1] != 1.0  # a gated filter that re-opens learns it everywhere


def _joseph(
    x: np.ndarray, p: np.ndarray, z: np.ndarray, h: np.ndarray, r: np.ndarray, frozen: list[int]
) -> tuple[np.ndarray, np.ndarray]:
    """The textbook Joseph-form update with the Schmidt gain (frozen rows of K zero)."""
    s = h @ p @ h.T + r
    k = p @ h.T @ np.linalg.inv(s)
    k[frozen, :] = 0.0
    i_kh = np.eye(len(x)) - k @ h
    return x + k @ (z - h @ x), i_kh @ p @ i_kh.T + k @ r @ k.T


@pytest.mark.parametrize("rows", [1, 2, 3])
@pytest.mark.parametrize("frozen", [(), (2,), (1, 4)])
def test_the_update_is_the_joseph_form_with_or_without_consider_states(
    rows: int, frozen: tuple[int, ...]
) -> None:
    """The whitened update (K y = G v, P - G Gᵀ, the frozen block kept) gives the Joseph
    form's state and covariance, for 1-3 rows and with consider states."""
    rng = np.random.default_rng(rows * 10 + len(frozen))
    n = 6
    a = rng.normal(size=(n, n))
    p = a @ a.T + 0.1 * np.eye(n)
    x = rng.normal(size=n)
    h = rng.normal(size=(rows, n))
    r = np.diag(rng.uniform(0.1, 1.0, size=rows))
    z = h @ x + rng.normal(size=rows)
    f = GuardedEkf(n, FilterGuards())
    f.initialise(x, p)
    assert f.update(z, h, r.copy(), gated=False, frozen=frozen)
    x_ref, p_ref = _joseph(x, p, z, h, r, list(frozen))
    np.testing.assert_allclose(f.kf.x, x_ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(f.kf.P, p_ref, rtol=1e-9, atol=1e-12)
    assert np.array_equal(f.kf.P, f.kf.P.T)  # the correction is symmetric by construction
    assert f.last_nis == pytest.approx(
        float((z - h @ x) @ np.linalg.solve(h @ p @ h.T + r, z - h @ x))
    )


def test_an_innovation_covariance_that_is_not_positive_definite_is_a_divergence() -> None:
    f = _filter()
    bad_r = np.array([[-2.0]])  # S = H P Hᵀ + R = -1: no Cholesky factor
    assert not f.update(np.array([0.0]), H, bad_r, gated=False)
    assert not f.valid and f.resets == 1


def test_more_than_three_measurement_rows_is_a_one_line_error() -> None:
    f = GuardedEkf(4, FilterGuards())
    f.initialise(np.zeros(4), np.eye(4))
    with pytest.raises(ValueError, match="1 to 3 measurement rows, not 4"):
        f.update(np.zeros(4), np.eye(4), np.eye(4))


def test_the_prediction_is_the_textbook_one_and_exactly_symmetric() -> None:
    rng = np.random.default_rng(7)
    n = 8
    a = rng.normal(size=(n, n))
    p = a @ a.T + 0.1 * np.eye(n)
    x = rng.normal(size=n)
    phi = np.eye(n) + 0.05 * rng.normal(size=(n, n))
    gamma = rng.normal(size=(n, 1))
    q = np.diag(rng.uniform(0.0, 1e-3, size=n))
    f = GuardedEkf(n, FilterGuards())
    f.initialise(x, p)
    f.predict(phi, gamma, 2.5, q)
    np.testing.assert_allclose(f.kf.x, phi @ x + gamma[:, 0] * 2.5, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(f.kf.P, phi @ p @ phi.T + q, rtol=1e-12, atol=1e-14)
    assert np.array_equal(f.kf.P, f.kf.P.T)
    assert np.array_equal(f.kf.x_prior, f.kf.x) and f.kf.x_prior is not f.kf.x


def test_the_kernels_are_compiled_at_import_so_no_step_waits_for_the_compiler() -> None:
    """Each kernel holds its one compiled signature before any filter runs, and running a
    filter adds none (an ECU cycle never stalls for seconds in numba's compiler)."""
    kernels = [
        kalman._predict_kernel,
        kalman._whiten_kernel,
        kalman._innovation_kernel,
        kalman._correct_kernel,
        kalman._finite_kernel,
    ]
    assert [len(k.signatures) for k in kernels] == [1] * len(kernels)
    f = _filter()
    _run(f, 5)
    assert f.check()
    assert [len(k.signatures) for k in kernels] == [1] * len(kernels)


def test_without_a_writable_cache_the_kernels_still_compile(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """numba raises when it finds no writable place for its cache (a read-only install
    without NUMBA_CACHE_DIR): the kernel is then compiled without one, not lost."""
    calls: list[bool] = []

    def njit(signature: str, cache: bool = False) -> Callable[[Callable[..., Any]], Any]:
        calls.append(cache)
        if cache:
            raise RuntimeError("cannot cache function 'f': no locator available for file 'f.py'")
        return lambda fn: ("compiled", signature, fn)

    monkeypatch.setattr(kalman, "njit", njit)

    def double(x: float) -> float:
        return 2.0 * x

    assert kalman._kernel("float64(float64)")(double) == ("compiled", "float64(float64)", double)
    assert calls == [True, False]


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_a_non_finite_covariance_alone_resets_the_filter(bad: float) -> None:
    """The state finite, P not (a variance gone to inf, a NaN covariance term): the filter
    has diverged all the same and starts again from its initial covariance."""
    f = _filter()
    _run(f, 10)
    f.kf.P[0, 1] = f.kf.P[1, 0] = bad
    assert not f.check()
    assert f.resets == 1 and not f.valid
    assert np.array_equal(f.kf.P, np.eye(2))


def test_a_state_whose_sum_overflows_is_a_divergence() -> None:
    f = _filter()
    f.kf.x[:] = 1e308  # each finite, their sum is not
    assert not f.check()
    assert f.resets == 1


def test_after_a_reset_one_outlier_is_gated_again() -> None:
    """The consecutive-reject count starts over at a reset: outliers before it do not make
    the first one after it a "persistent change" to follow."""
    g = FilterGuards(recovery_cycles=3, max_consecutive_rejects=3)
    f = _filter(g)
    _run(f, 50)
    for _ in range(g.max_consecutive_rejects - 1):
        f.predict(PHI, GAMMA, 0.0, Q)
        assert not f.update(np.array([5.0]), H, R)
    f.reset()  # P back to the identity: a reading of 5 is still beyond the gate
    f.predict(PHI, GAMMA, 0.0, Q)
    assert not f.update(np.array([5.0]), H, R)
    assert f.kf.x[0] == 0.0


def test_a_distrusted_filter_needs_the_full_recovery_time_again() -> None:
    """Distrusted while recovering from a reset (two of three sane updates done): valid
    only after three more, not after the one that completes the old count."""
    f = _filter()
    _run(f, 10)
    f.reset()
    _run(f, 2)
    assert not f.valid
    f.distrust()
    _run(f, 2)
    assert not f.valid
    _run(f, 1)
    assert f.valid


def test_a_persistent_change_opens_the_gate_at_most_tenfold_per_update() -> None:
    """The update that follows a persistent innovation inflates P by nis/gate, but by at
    most kalman._MAX_INFLATION (10): a 1.0 step against a 0.01 noise is followed by part
    of the way in that update, not all of it at once."""
    g = FilterGuards(recovery_cycles=3, max_consecutive_rejects=3)
    f = _filter(g)
    _run(f, 50)
    for _ in range(g.max_consecutive_rejects - 1):
        f.predict(PHI, GAMMA, 0.0, Q)
        assert not f.update(np.array([1.0]), H, R)
    f.predict(PHI, GAMMA, 0.0, Q)
    x0, p00 = float(f.kf.x[0]), float(f.kf.P[0, 0])
    assert (1.0 - x0) ** 2 / (p00 + R[0, 0]) > 10.0 * f.gate(1)  # inflation capped here
    assert f.update(np.array([1.0]), H, R)
    gain = kalman._MAX_INFLATION * p00 / (kalman._MAX_INFLATION * p00 + R[0, 0])
    assert f.kf.x[0] == pytest.approx(x0 + gain * (1.0 - x0), rel=1e-9)
    assert f.kf.x[0] < 0.9
