"""The ECU's reduced driveline model: discretisation, mean-speed rows, upstream drag."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ecu.model import (
    TWIST,
    W1,
    W2,
    WU,
    ReducedDriveline,
    _discretise,
    adapted_driveline,
    shared_driveline,
)
from ecu.params import load_params


def _model(**driveline: float) -> ReducedDriveline:
    p = load_params()
    return ReducedDriveline(replace(p.driveline, **driveline), p.period_s)


@pytest.mark.parametrize(
    ("locked", "fd_gap", "gb_gap"),
    [(True, False, False), (False, False, False), (True, True, False), (False, True, True)],
)
def test_mean_speed_rows_are_the_mean_over_the_cycle(
    locked: bool, fd_gap: bool, gb_gap: bool
) -> None:
    """H̄ x⁺ + ū u equals the mean of ω1, ω2 over the step, from a fine simulation."""
    m = _model()
    gear, mass, u = 2.01, 40000.0, 800.0
    phi, gamma = m.full_matrices(gear, locked, fd_gap, gb_gap, mass)
    h_bar, u_bar = m.full_mean_speed_rows(gear, locked, fd_gap, gb_gap, mass)
    a, b = m._ab[(gear, locked, fd_gap, gb_gap, mass, 1.0)]
    n = 4000
    phi_f, gamma_f = _discretise(a, b, m.period_s / n)
    # a state the dynamics can produce: a random start, settled for ten cycles
    x = np.random.default_rng(3).normal(size=phi.shape[0]) * 0.01
    x[W1] = x[W2] = x[WU] = 10.0
    for _ in range(10):
        x = phi @ x + gamma[:, 0] * u
    x0 = x.copy()
    integral = np.zeros(2)
    for _ in range(n):
        x_next = phi_f @ x + gamma_f[:, 0] * u
        integral += 0.5 * (x[[W1, W2]] + x_next[[W1, W2]]) * (m.period_s / n)
        x = x_next
    x_end = phi @ x0 + gamma[:, 0] * u
    assert np.allclose(x, x_end, rtol=1e-9, atol=1e-9)
    mean = integral / m.period_s
    assert np.allclose(h_bar @ x_end + u_bar * u, mean, rtol=1e-7, atol=1e-7)
    assert np.all(np.isfinite(h_bar)) and np.abs(h_bar).max() < 1e3


@pytest.mark.parametrize(
    ("segments", "atol"),
    [
        # a coast impact's cascade: the gearbox mesh open for a quarter, then closed on its
        # far side, the final drive in contact; the clutch slipping. Exact
        (((False, False, True, 0.25), (False, False, False, 0.75)), 1e-6),
        # a quarter meshed before it, the clutch locked: the mesh twist at the opening is
        # gone from x⁺ (it decays in ~30 µs in the gap), taken back as the least-norm one;
        # with the mesh near zero torque there (it opens at the zero crossing) 5e-5 rad/s
        (((True, False, False, 0.25), (True, False, True, 0.25), (True, False, False, 0.5)), 1e-4),
        # one stretch: the one-mode rows
        (((False, True, False, 1.0),), 1e-6),
    ],
)
def test_split_mean_rows_are_the_mean_over_a_cycle_with_mode_switches(
    segments: tuple[tuple[bool, bool, bool, float], ...], atol: float
) -> None:
    """H x⁺ + C u equals the mean of ω1, ω2 (rad/s, wheel frame) over a cycle run in
    stretches of different modes, each on its own source torque, from a fine simulation
    of those stretches; a single stretch gives the one-mode rows."""
    m = _model()
    gear, mass = 13.28, 40000.0
    torques = (150.0, 120.0, 90.0)[: len(segments)]
    x = np.zeros(8)
    x[W1], x[W2], x[WU] = 15.0, 15.1, 15.0  # the mesh unloaded, the shafts winding up
    x[TWIST] = 1e-4
    integral = np.zeros(2)
    n = 2000
    for (locked, fd_gap, gb_gap, fraction), u in zip(segments, torques, strict=True):
        m.full_matrices(gear, locked, fd_gap, gb_gap, mass, fraction)
        a, b = m._ab[(gear, locked, fd_gap, gb_gap, mass, fraction)]
        t = m.period_s * fraction / n
        phi_f, gamma_f = _discretise(a, b, t)
        for _ in range(n):
            x_next = phi_f @ x + gamma_f[:, 0] * u
            integral += 0.5 * (x[[W1, W2]] + x_next[[W1, W2]]) * t
            x = x_next
    h, c = m.split_mean_speed_rows(gear, mass, segments)
    mean = integral / m.period_s
    assert np.allclose(h @ x + c @ np.array(torques), mean, rtol=0.0, atol=atol)
    if len(segments) == 1:
        h_bar, u_bar = m.full_mean_speed_rows(gear, *segments[0][:3], mass)
        assert np.allclose(h, h_bar) and np.allclose(c[:, 0], u_bar.ravel())
    assert m.split_mean_speed_rows(gear, mass, segments)[0] is h  # cached


def test_upstream_drag_slows_the_upstream_side_in_proportion_to_its_speed() -> None:
    with_drag = _model()
    without = _model(engine_viscous_loss_nms_per_rad=0.0, gearbox_viscous_loss_nms_per_rad=0.0)
    x = np.zeros(8)
    x[WU] = x[W1] = 10.0  # wheel-frame speed, contact, no twist
    for locked in (True, False):
        phi_d, _ = with_drag.full_matrices(2.01, locked, False, False, 40000.0)
        phi_0, _ = without.full_matrices(2.01, locked, False, False, 40000.0)
        assert (phi_d @ x)[WU] < (phi_0 @ x)[WU]
    # locked, the engine's drag is added: a larger loss than the gearbox's alone
    d_locked = (without.full_matrices(2.01, True, False, False, 4e4)[0] @ x)[WU] - (
        with_drag.full_matrices(2.01, True, False, False, 4e4)[0] @ x
    )[WU]
    d_slip = (without.full_matrices(2.01, False, False, False, 4e4)[0] @ x)[WU] - (
        with_drag.full_matrices(2.01, False, False, False, 4e4)[0] @ x
    )[WU]
    assert d_locked > 0.0 and d_slip > 0.0
    # the core model (size observer) has the drag on its upstream speed too
    core_d, _ = with_drag.matrices(2.01, True, False, False, 40000.0)
    core_0, _ = without.matrices(2.01, True, False, False, 40000.0)
    xc = np.zeros(5)
    xc[W1] = xc[W2] = 10.0
    assert (core_d @ xc)[W1] < (core_0 @ xc)[W1]
    assert (core_d @ xc)[TWIST] != (core_0 @ xc)[TWIST]


def test_adapted_model_is_the_nominal_with_shafts_lambda_times_as_compliant() -> None:
    p = load_params()
    nominal = shared_driveline(p.driveline, p.period_s)
    assert adapted_driveline(p.driveline, p.period_s, 1.0) is nominal
    soft = adapted_driveline(p.driveline, p.period_s, 1.1)
    assert soft.k == pytest.approx(nominal.k / 1.1, rel=1e-12)
    assert soft.c == pytest.approx(nominal.c, rel=1e-12)  # damping parameters kept
    # the same twist carries 1/1.1 of the torque: λ = true twist / nominal model twist
    x = np.zeros(8)
    x[TWIST] = 0.01
    assert soft.shaft_torque_nm(x) == pytest.approx(nominal.shaft_torque_nm(x) / 1.1)
