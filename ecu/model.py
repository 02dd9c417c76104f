"""The ECU's reduced driveline model (docs/observer-model.md), exact per-mode discretisation.

Two inertias in the wheel frame joined by one lumped shaft (propeller shaft
referred through the final drive, in series with the drive shafts) and the
final-drive gap:

* J1 = everything upstream of the final-drive gap, referred to the wheel:
  output side (main/output shaft, pinion) plus the gearbox input side, plus
  the engine when the clutch is locked;
* J2 = wheels + vehicle, J_w + m r².

States (wheel frame, rad and rad/s; load in Nm at the wheel)::

    0 ω1   output shaft speed / n_fd
    1 ω2   wheel speed
    2 s    lumped shaft twist
    3 θ    gap position θb (position observer) or relative angle θd (size observer)
    4 T_L  resisting load torque (random walk)

Input: the torque source at the gearbox input, Nm (engine torque when the
clutch is locked, clutch torque when it slips), multiplied by n_gb · n_fd.
Contact mode: T = k s + c (ω1 - ω2) acts on both inertias. Gap mode: T = 0,
the twist relaxes (ṡ = -(k/c) s) and the gap position follows the physical
backlash law θ̇b = ω1 - ω2 + (k/c) s. The matrices of every mode are exact
zero-order-hold discretisations (one matrix exponential), cached.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Final

import numpy as np
import numpy.typing as npt
from scipy.linalg import expm

from ecu.params import DrivelineNominal

FloatArray = npt.NDArray[np.float64]
# one stretch of a cycle of the gearbox-aware model: (locked, fd_gap, gb_gap, fraction)
Segment = tuple[bool, bool, bool, float]

W1: Final = 0
W2: Final = 1
TWIST: Final = 2
ANGLE: Final = 3
LOAD: Final = 4
N_CORE: Final = 5

# gearbox-aware extension (position observer): upstream side and the gearbox gap
WU: Final = 5  # gearbox input side speed (engine too when locked) / (n_gb n_fd)
GB_ANGLE: Final = 6  # gearbox gap position / n_fd (wheel frame)
GB_TWIST: Final = 7  # gearbox mesh twist / n_fd (wheel frame)
N_FULL: Final = 8

_MASS_BUCKET_KG: Final = 250.0  # mass estimates are rounded to this before building matrices
FRACTIONS: Final = (1.0, 0.25, 0.5, 0.75)  # of a period: where a mode switch is located


class ReducedDriveline:
    """Per-mode discrete matrices ``x⁺ = Φ x + Γ u`` of the reduced model, cached."""

    def __init__(self, nominal: DrivelineNominal, period_s: float) -> None:
        self.nominal = nominal
        self.period_s = period_s
        self.n_fd = nominal.final_drive_ratio
        self.k = nominal.lumped_stiffness_nm_per_rad
        self.c = nominal.lumped_damping_nms_per_rad
        self._cache: dict[tuple[float, bool, bool, bool, float], tuple[FloatArray, FloatArray]] = {}
        # continuous (A, B) and the cycle-mean speed rows, per mode of either model (the
        # core model's keys have five entries, the full model's six: they cannot collide)
        self._ab: dict[tuple[float | bool, ...], tuple[FloatArray, FloatArray]] = {}
        self._mean_cache: dict[tuple[float | bool, ...], tuple[FloatArray, FloatArray]] = {}
        self._full_cache: dict[
            tuple[float, bool, bool, bool, float, float], tuple[FloatArray, FloatArray]
        ] = {}
        self._split_cache: dict[
            tuple[float, float, tuple[Segment, ...]], tuple[FloatArray, FloatArray]
        ] = {}

    def _upstream_drag(self, gear_ratio: float, locked: bool) -> float:
        """Viscous drag of the gearbox input side (and the engine when locked) at the wheel,
        Nm per rad/s of wheel-frame speed (input speed = n_tot x wheel-frame speed)."""
        nom = self.nominal
        b = nom.gearbox_viscous_loss_nms_per_rad + (
            nom.engine_viscous_loss_nms_per_rad if locked else 0.0
        )
        return b * (gear_ratio * self.n_fd) ** 2

    def upstream_inertia_kgm2(self, gear_ratio: float, locked: bool) -> float:
        """J1 at the wheel: output side, gearbox input side, engine if the clutch is locked."""
        nom = self.nominal
        n_tot = gear_ratio * self.n_fd
        j_in = nom.gearbox_input_inertia_kgm2 + (nom.engine_inertia_kgm2 if locked else 0.0)
        return j_in * n_tot**2 + nom.output_side_inertia_kgm2 * self.n_fd**2

    def matrices(
        self, gear_ratio: float, locked: bool, in_gap: bool, angle_is_gap: bool, mass_kg: float
    ) -> tuple[FloatArray, FloatArray]:
        """(Φ, Γ) of one mode; Γ is a column for the gearbox-input torque (Nm).

        ``angle_is_gap`` selects the meaning of state 3: the gap position θb
        (position observer) or the relative angle θd = s + θb (size observer).
        """
        mass = round(mass_kg / _MASS_BUCKET_KG) * _MASS_BUCKET_KG
        key = (gear_ratio, locked, in_gap, angle_is_gap, mass)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        j1 = self.upstream_inertia_kgm2(gear_ratio, locked)
        j2 = self.nominal.vehicle_inertia_kgm2(mass)
        k, c = self.k, self.c
        a = np.zeros((N_CORE, N_CORE))
        b = np.zeros((N_CORE, 1))
        b[W1, 0] = gear_ratio * self.n_fd / j1
        a[W2, LOAD] = -1.0 / j2
        if in_gap:
            a[TWIST, TWIST] = -k / c
            if angle_is_gap:
                a[ANGLE, W1], a[ANGLE, W2], a[ANGLE, TWIST] = 1.0, -1.0, k / c
        else:
            # shaft torque row T = k s + c (ω1 - ω2)
            a[W1, TWIST], a[W1, W1], a[W1, W2] = -k / j1, -c / j1, c / j1
            a[W2, TWIST], a[W2, W1], a[W2, W2] = k / j2, c / j2, -c / j2
            a[TWIST, W1], a[TWIST, W2] = 1.0, -1.0
        if not angle_is_gap:
            a[ANGLE, W1], a[ANGLE, W2] = 1.0, -1.0
        a[W1, W1] -= self._upstream_drag(gear_ratio, locked) / j1
        phi, gamma = _discretise(a, b, self.period_s)
        self._cache[key] = (phi, gamma)
        self._ab[key] = (a, b)
        return phi, gamma

    def mean_speed_rows(
        self, gear_ratio: float, locked: bool, in_gap: bool, angle_is_gap: bool, mass_kg: float
    ) -> tuple[FloatArray, FloatArray]:
        """(H̄, ū) of :meth:`matrices`' mode: the mean of (ω1, ω2) over the cycle just
        predicted is H̄ x⁺ + ū u (window-mean speed sensors, exact for the linear mode)."""
        mass = round(mass_kg / _MASS_BUCKET_KG) * _MASS_BUCKET_KG
        key = (gear_ratio, locked, in_gap, angle_is_gap, mass)
        hit = self._mean_cache.get(key)
        if hit is None:
            self.matrices(gear_ratio, locked, in_gap, angle_is_gap, mass_kg)
            hit = self._mean_rows_of(key)
        return hit

    def _mean_rows_of(self, key: tuple[float | bool, ...]) -> tuple[FloatArray, FloatArray]:
        """Mean rows of a mode whose (A, B) the matrix builder stored under ``key``."""
        hit = self._mean_cache[key] = _mean_rows(*self._ab[key], self.period_s)
        return hit

    def full_matrices(
        self,
        gear_ratio: float,
        locked: bool,
        fd_gap: bool,
        gb_gap: bool,
        mass_kg: float,
        fraction: float = 1.0,
    ) -> tuple[FloatArray, FloatArray]:
        """(Φ, Γ) of the gearbox-aware model (8 states) of one mode, cached.

        Three inertias in the wheel frame: upstream (gearbox input side, plus the
        engine when the clutch is locked) -- gearbox mesh and gap -- output side
        (output shaft, pinion) -- lumped shaft and final-drive gap -- wheels.
        State 3 is the final-drive gap position. ``fraction`` of the period
        (mode switches located inside a cycle) is cached like the full period.
        """
        mass = round(mass_kg / _MASS_BUCKET_KG) * _MASS_BUCKET_KG
        key = (gear_ratio, locked, fd_gap, gb_gap, mass, fraction)
        hit = self._full_cache.get(key)
        if hit is not None:
            return hit
        nom = self.nominal
        n_fd = self.n_fd
        n_tot = gear_ratio * n_fd
        j_u = (nom.gearbox_input_inertia_kgm2 + (nom.engine_inertia_kgm2 if locked else 0.0)) * (
            n_tot**2
        )
        j1 = nom.output_side_inertia_kgm2 * n_fd**2
        j2 = nom.vehicle_inertia_kgm2(mass)
        k, c = self.k, self.c
        kg = nom.gearbox_mesh_stiffness_nm_per_rad * n_fd**2
        cg = nom.gearbox_mesh_damping_nms_per_rad * n_fd**2
        a = np.zeros((N_FULL, N_FULL))
        b = np.zeros((N_FULL, 1))
        b[WU, 0] = n_tot / j_u
        a[W2, LOAD] = -1.0 / j2
        a[WU, WU] = -self._upstream_drag(gear_ratio, locked) / j_u
        # gearbox mesh torque row Tg = kg sg + cg (ωu - ω1) (zero in the gearbox gap)
        tg = np.zeros(N_FULL)
        if not gb_gap:
            tg[GB_TWIST], tg[WU], tg[W1] = kg, cg, -cg
            a[GB_TWIST, WU], a[GB_TWIST, W1] = 1.0, -1.0
        else:
            a[GB_TWIST, GB_TWIST] = -kg / cg
            a[GB_ANGLE, WU], a[GB_ANGLE, W1], a[GB_ANGLE, GB_TWIST] = 1.0, -1.0, kg / cg
        tfd = np.zeros(N_FULL)
        if not fd_gap:
            tfd[TWIST], tfd[W1], tfd[W2] = k, c, -c
            a[TWIST, W1], a[TWIST, W2] = 1.0, -1.0
        else:
            a[TWIST, TWIST] = -k / c
            a[ANGLE, W1], a[ANGLE, W2], a[ANGLE, TWIST] = 1.0, -1.0, k / c
        a[WU] -= tg / j_u
        a[W1] += (tg - tfd) / j1
        a[W2] += tfd / j2
        phi, gamma = _discretise(a, b, self.period_s * fraction)
        self._full_cache[key] = (phi, gamma)
        self._ab[key] = (a, b)
        return phi, gamma

    def full_mean_speed_rows(
        self, gear_ratio: float, locked: bool, fd_gap: bool, gb_gap: bool, mass_kg: float
    ) -> tuple[FloatArray, FloatArray]:
        """(H̄, ū) of :meth:`full_matrices`' mode over a whole period (see mean_speed_rows)."""
        mass = round(mass_kg / _MASS_BUCKET_KG) * _MASS_BUCKET_KG
        key = (gear_ratio, locked, fd_gap, gb_gap, mass, 1.0)
        hit = self._mean_cache.get(key)
        if hit is None:
            self.full_matrices(gear_ratio, locked, fd_gap, gb_gap, mass_kg)
            hit = self._mean_rows_of(key)
        return hit

    def split_mean_speed_rows(
        self, gear_ratio: float, mass_kg: float, segments: tuple[Segment, ...]
    ) -> tuple[FloatArray, FloatArray]:
        """(H, C) of a cycle run as ``segments`` of the gearbox-aware model, in order:
        the window mean of (ω1, ω2) over the whole cycle (rad/s, wheel frame) is
        H x⁺ + C u, x⁺ the state at the cycle's end and u the gearbox-input torque (Nm)
        each segment ran on, one column of C per segment. A segment is (locked, fd_gap,
        gb_gap, fraction of the period); the fractions sum to 1. Cached.

        The mean of segment i is H̄ᵢ xᵢ⁺ + ūᵢ uᵢ (:func:`_mean_rows` over its fraction),
        its end state xᵢ⁺ taken back from x⁺ through the later segments' Φ⁺ (x - Γ u).
        Exact for linear modes; what a cycle with a mode switch inside reports. Meant
        for cycles that end in contact: taken back through a gap mode, whose shaft
        twist decays within the segment, Φ⁺ would amplify what x⁺ barely holds.
        Built on first use, about 0.5 ms per sequence of stretches (not prewarmed: the
        position observer needs one only in a cycle with a double impact, and that cost
        sits well inside the 10 ms cycle).
        """
        mass = round(mass_kg / _MASS_BUCKET_KG) * _MASS_BUCKET_KG
        key = (gear_ratio, mass, segments)
        hit = self._split_cache.get(key)
        if hit is not None:
            return hit
        to_end = np.eye(N_FULL)  # segment i's end state = to_end x⁺ + from_u u
        from_u = np.zeros((N_FULL, len(segments)))
        h = np.zeros((2, N_FULL))
        c = np.zeros((2, len(segments)))
        for i in range(len(segments) - 1, -1, -1):
            locked, fd_gap, gb_gap, fraction = segments[i]
            phi, gamma = self.full_matrices(gear_ratio, locked, fd_gap, gb_gap, mass_kg, fraction)
            a, b = self._ab[(gear_ratio, locked, fd_gap, gb_gap, mass, fraction)]
            h_bar, u_bar = _mean_rows(a, b, self.period_s * fraction)
            h += fraction * (h_bar @ to_end)
            c += fraction * (h_bar @ from_u)
            c[:, i] += fraction * u_bar.ravel()
            back = np.linalg.pinv(phi, rcond=1e-10)
            to_end = back @ to_end
            from_u = back @ from_u
            from_u[:, i] -= (back @ gamma).ravel()
        hit = (np.ascontiguousarray(h), np.ascontiguousarray(c))
        self._split_cache[key] = hit
        return hit

    def mesh_torque_nm(self, x: FloatArray) -> float:
        """Gearbox mesh torque in contact, wheel frame."""
        nom = self.nominal
        kg = nom.gearbox_mesh_stiffness_nm_per_rad * self.n_fd**2
        cg = nom.gearbox_mesh_damping_nms_per_rad * self.n_fd**2
        return kg * x.item(GB_TWIST) + cg * (x.item(WU) - x.item(W1))

    def mesh_torque_rigid_nm(
        self, gear_ratio: float, locked: bool, source_nm: float, wu: float, shaft_nm: float
    ) -> float:
        """The gearbox mesh torque (wheel frame) that makes the input side and the output
        side accelerate together: the gearbox-input ``source_nm`` (Nm at the input shaft)
        less the upstream drag at ``wu`` against the shafts' ``shaft_nm``, shared by
        inertia. What the mesh carries once its own ringing has died."""
        n_tot = gear_ratio * self.n_fd
        j_1 = self.nominal.output_side_inertia_kgm2 * self.n_fd**2
        j_u = self.upstream_inertia_kgm2(gear_ratio, locked) - j_1
        drive = n_tot * source_nm - self._upstream_drag(gear_ratio, locked) * wu
        return (j_1 * drive + j_u * shaft_nm) / (j_u + j_1)

    def prewarm(self, gear_ratios: tuple[float, ...], mass_kg: float) -> None:
        """Build every mode's matrices for these gears now, not inside a control step."""
        for ratio in gear_ratios:
            for locked in (False, True):
                for in_gap in (False, True):
                    for angle_is_gap in (False, True):
                        self.matrices(ratio, locked, in_gap, angle_is_gap, mass_kg)
                        # (here angle_is_gap stands for the gearbox gap of the full model)
                        for fraction in FRACTIONS:
                            self.full_matrices(
                                ratio, locked, in_gap, angle_is_gap, mass_kg, fraction
                            )
                        # the cycle-mean speed rows too (pulse-timing sensors)
                        self.mean_speed_rows(ratio, locked, in_gap, False, mass_kg)
                        self.full_mean_speed_rows(ratio, locked, in_gap, angle_is_gap, mass_kg)

    def shaft_torque_nm(self, x: FloatArray) -> float:
        """Lumped shaft torque at the wheel in contact, k s + c (ω1 - ω2)."""
        return self.k * x.item(TWIST) + self.c * (x.item(W1) - x.item(W2))


def _discretise(a: FloatArray, b: FloatArray, t_s: float) -> tuple[FloatArray, FloatArray]:
    """ZOH (Φ, Γ) of ẋ = a x + b u over ``t_s`` (one matrix exponential)."""
    n = a.shape[0]
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n] = a
    aug[:n, n:] = b
    e = expm(aug * t_s)
    return np.ascontiguousarray(e[:n, :n]), np.ascontiguousarray(e[:n, n:])


def _mean_rows(a: FloatArray, b: FloatArray, t_s: float) -> tuple[FloatArray, FloatArray]:
    """Mean-speed rows of (ω1, ω2) over a ZOH step of ẋ = a x + b u.

    One matrix exponential of [[a, b, 0], [0, 0, 0], [E, 0, 0]] (E picks ω1, ω2)
    gives Φ, Γ and the integrals ∫ω dt = Ψ x⁻ + Λ u over the step. With
    x⁻ = Φ⁺ (x⁺ - Γ u) (pseudo-inverse) the mean speeds are H̄ x⁺ + ū u,
    H̄ = Ψ Φ⁺ / t, ū = (Λ - Ψ Φ⁺ Γ) / t: what a pulse-timing sensor reports over
    the step.
    """
    n = a.shape[0]
    aug = np.zeros((n + 3, n + 3))
    aug[:n, :n] = a
    aug[:n, n : n + 1] = b
    aug[n + 1, W1] = aug[n + 2, W2] = 1.0
    e = expm(aug * t_s)
    phi, gamma = e[:n, :n], e[:n, n]
    psi, lam = e[n + 1 :, :n], e[n + 1 :, n]
    # Φ has near-zero singular values where a stiff mode decays within the step (the
    # gearbox mesh in its gap relaxes in ~30 µs): x⁻'s part in them is gone from x⁺ and
    # adds nothing measurable to the mean, so the pseudo-inverse drops it
    psi_phi_inv = psi @ np.linalg.pinv(phi, rcond=1e-10)
    return (
        np.ascontiguousarray(psi_phi_inv / t_s),
        np.ascontiguousarray((lam - psi_phi_inv @ gamma) / t_s),
    )


def adapted_driveline(
    nominal: DrivelineNominal,
    period_s: float,
    compliance_scale: float,
    engine_inertia_scale: float = 1.0,
) -> ReducedDriveline:
    """The model of a truck whose shafts are ``compliance_scale`` (λ = true twist / nominal
    model twist) times as compliant as ``nominal``'s, and whose engine inertia is
    ``engine_inertia_scale`` times the nominal one: both shafts' stiffness divided by λ,
    damping parameters kept (so the lumped damping is unchanged). Not prewarmed: adopting
    a learned value must not stall a control step, so each matrix (~50 µs) is built on
    first use.
    """
    # one cache key however the call is spelt (lru_cache keys keyword and default
    # arguments apart from positional ones)
    return _adapted_driveline(nominal, period_s, compliance_scale, engine_inertia_scale)


@functools.lru_cache(maxsize=64)
def _adapted_driveline(
    nominal: DrivelineNominal,
    period_s: float,
    compliance_scale: float,
    engine_inertia_scale: float,
) -> ReducedDriveline:
    if compliance_scale == 1.0 and engine_inertia_scale == 1.0:
        return shared_driveline(nominal, period_s)
    adapted = dataclasses.replace(
        nominal,
        propshaft_stiffness_nm_per_rad=nominal.propshaft_stiffness_nm_per_rad / compliance_scale,
        driveshaft_stiffness_nm_per_rad=nominal.driveshaft_stiffness_nm_per_rad / compliance_scale,
        engine_inertia_kgm2=nominal.engine_inertia_kgm2 * engine_inertia_scale,
    )
    return ReducedDriveline(adapted, period_s)


@functools.lru_cache(maxsize=16)
def shared_driveline(nominal: DrivelineNominal, period_s: float) -> ReducedDriveline:
    """A prewarmed model shared by every ECU with the same nominal truck (matrices are
    pure functions of the parameters, so sharing cannot couple two ECUs' behaviour)."""
    model = ReducedDriveline(nominal, period_s)
    model.prewarm(nominal.gear_ratios, nominal.vehicle_mass_kg)
    return model
