"""Heavy-truck driveline with physical backlash, integrated exactly per mode.

Structure (DESIGN.md section 3)::

    engine Je ─ clutch (stick/slip) ─ Jin ─ gearbox mesh (n_gb, gap α_gb, k_g, c_g) ─ Jos
        ─ propeller shaft (k_p, c_p) ─ Jp ─ final drive (n_fd, gap α_fd) + drive shafts (k_d, c_d)
        ─ wheels + vehicle (Jw + m r²) ← rolling resistance, air drag, grade, brake

Why this scheme: between events the driveline is *linear*. Each backlash
joint is written with its shaft twist ``s`` and gap position ``θb`` as states
(displacement θd = s + θb). In contact θ̇b = 0 and ṡ = θ̇d; in the gap the
physical model (Lagerberg) gives T = k s + c ṡ = 0, so ṡ = -(k/c) s and
θ̇b = θ̇d + (k/c) s. Clutch stick merges the engine and input inertias; slip
transmits ±capacity. Engine torque and clutch capacity lags are linear states.
So for each discrete mode the flow over a step is ``x⁺ = Φ x + Γ u`` with
Φ, Γ from one matrix exponential (exact for the linear part, no stability
limit from the stiff mesh), and the only approximation is that the inputs
(engine torque command, delayed clutch request, external load torque) are
held over the step. Mode changes (gap closes, contact torque changes sign,
clutch slip speed crosses zero, stick torque exceeds capacity) are all zero
crossings of *linear* functions of the state; they are located inside the
step by regula falsi on the exact flow, the mode is switched and the rest of
the step is integrated in the new mode. No chattering window, no energy
created at switches (verified in tests/plant_sim).

Sign convention: positive speed/torque drives the truck forward. Joint
displacements are upstream-referred minus downstream (θ_in/n_gb - θ_os,
θ_p/n_fd - θ_w), so positive twist carries positive (driving) torque. Gap
positions are in [-α, +α]; +α is positive (drive) contact, -α negative
(coast) contact. Gearbox quantities are referred to the output shaft,
final-drive quantities to the wheel side.

This module is pure: no I/O, no clock, no randomness.
"""

from __future__ import annotations

import math
from bisect import bisect_left
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from scipy.linalg import expm

from plant_sim.errors import ConfigError
from plant_sim.params import TruckParams

FloatArray = npt.NDArray[np.float64]

# State vector layout.
W_E = 0  # engine speed, rad/s
W_IN = 1  # gearbox input shaft speed, rad/s
S_GB = 2  # gearbox mesh twist, rad at output shaft
B_GB = 3  # gearbox gap position, rad at output shaft, in [-α_gb, α_gb]
W_OS = 4  # gearbox output shaft speed, rad/s
S_P = 5  # propeller shaft twist, rad
W_P = 6  # pinion speed, rad/s
S_D = 7  # drive shaft twist, rad at wheel
B_FD = 8  # final-drive gap position, rad at wheel side, in [-α_fd/n_fd, α_fd/n_fd]
W_W = 9  # wheel speed, rad/s
T_E = 10  # engine (indicated minus drag) torque, Nm
CAP = 11  # clutch capacity, Nm >= 0
TH_OS = 12  # output shaft angle, rad (evaluation only)
TH_W = 13  # wheel angle, rad (evaluation only)
N_STATES = 14

# Input vector layout (held constant over a step).
U_TCMD = 0  # engine torque command after full-load/motoring limits, Nm
U_CREQ = 1  # clutch capacity request after the actuator dead time, Nm
U_LOAD = 2  # resisting torque at the wheels, Nm
N_INPUTS = 3

EVENT_LEVELS = 20
"""Events are located to dt / 2**EVENT_LEVELS (about 1 ns at dt = 1 ms) by dyadic bisection."""

# Clutch modes.
STICK = 0
SLIP_POS = 1  # engine faster than input shaft, clutch transmits +capacity
SLIP_NEG = -1

# Joint modes.
GAP = 0
CONTACT_POS = 1
CONTACT_NEG = -1


class Mode(NamedTuple):
    """Discrete mode: clutch in {STICK, SLIP_POS, SLIP_NEG}, joints in {GAP, ±CONTACT}."""

    clutch: int
    gearbox: int
    final_drive: int


@dataclass(frozen=True)
class _Linear:
    """Continuous-time linear model of one mode: ẋ = A x + B u."""

    a: FloatArray
    b: FloatArray


class DrivelineModel:
    """The linear-per-mode driveline for one truck and one gear.

    Builds the per-mode matrices, their exact discretisations (cached), the
    event functions, and shaft torques from states. Gear changes build a new
    model (cheap; cached by the plant).
    """

    def __init__(self, truck: TruckParams, gear: int) -> None:
        self.truck = truck
        self.gear = gear
        gb, fd, eng = truck.gearbox, truck.final_drive, truck.engine
        self.n_gb = gb.ratio(gear)
        self.n_fd = fd.ratio
        self.j_e = eng.inertia_kgm2
        self.j_in = gb.input_inertia_kgm2
        self.j_os = gb.output_inertia_kgm2
        self.j_p = fd.pinion_inertia_kgm2
        self.j_v = truck.vehicle.equivalent_inertia_kgm2
        self.b_e = eng.viscous_loss_nms_per_rad
        self.b_in = gb.viscous_loss_nms_per_rad
        self.k_g = gb.mesh_stiffness_nm_per_rad
        self.c_g = gb.mesh_damping_nms_per_rad
        self.k_p = truck.propshaft.stiffness_nm_per_rad
        self.c_p = truck.propshaft.damping_nms_per_rad
        self.k_d = truck.driveshafts.stiffness_nm_per_rad
        self.c_d = truck.driveshafts.damping_nms_per_rad
        self.tau_e = eng.torque_lag_s
        cl = truck.clutch
        self.tau_c = 0.0 if cl.ideal_actuator else cl.actuator_lag_s
        self.dt_s = truck.simulation.dt_s
        self._linear: dict[Mode, _Linear] = {}
        self.rows = self._joint_rows()
        self._stick_rows = {
            GAP: self._stick_clutch_row(GAP),
            CONTACT_POS: self._stick_clutch_row(CONTACT_POS),
        }
        self._discrete: dict[Mode, list[FloatArray]] = {}
        self._events: dict[Mode, tuple[FloatArray, FloatArray]] = {}

    # ----------------------------------------------------------------- torques
    def _joint_rows(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Rows r with T = r·x for the mesh, propshaft and drive shafts *in contact*."""
        r_gb = np.zeros(N_STATES)
        r_gb[S_GB] = self.k_g
        r_gb[W_IN] = self.c_g / self.n_gb
        r_gb[W_OS] = -self.c_g
        r_p = np.zeros(N_STATES)
        r_p[S_P] = self.k_p
        r_p[W_OS] = self.c_p
        r_p[W_P] = -self.c_p
        r_d = np.zeros(N_STATES)
        r_d[S_D] = self.k_d
        r_d[W_P] = self.c_d / self.n_fd
        r_d[W_W] = -self.c_d
        return r_gb, r_p, r_d

    def stick_clutch_row(self, gb_mode: int) -> FloatArray:
        """Row r with T_clutch = r·x when the clutch sticks (engine and input locked)."""
        return self._stick_rows[GAP if gb_mode == GAP else CONTACT_POS]

    def _stick_clutch_row(self, gb_mode: int) -> FloatArray:
        r_gb, _, _ = self.rows
        if gb_mode == GAP:
            r_gb = np.zeros(N_STATES)
        j_sum = self.j_e + self.j_in
        row = np.zeros(N_STATES)
        row[T_E] += self.j_in / j_sum
        row[W_E] += -self.j_in * self.b_e / j_sum
        row += (self.j_e / j_sum) * (r_gb / self.n_gb)
        row[W_IN] += self.j_e * self.b_in / j_sum
        return row

    # ------------------------------------------------------------ linear model
    def linear(self, mode: Mode) -> _Linear:
        """ẋ = A x + B u of one mode (cached)."""
        lin = self._linear.get(mode)
        if lin is not None:
            return lin
        a = np.zeros((N_STATES, N_STATES))
        b = np.zeros((N_STATES, N_INPUTS))
        r_gb, r_p, r_d = self.rows
        t_gb = r_gb if mode.gearbox != GAP else np.zeros(N_STATES)
        t_d = r_d if mode.final_drive != GAP else np.zeros(N_STATES)

        # clutch torque row (state part) and its input part (none: capacity is a state)
        if mode.clutch == STICK:
            # both speeds get the locked-pair acceleration
            acc = np.zeros(N_STATES)
            acc[T_E] += 1.0
            acc[W_E] -= self.b_e
            acc[W_IN] -= self.b_in
            acc -= t_gb / self.n_gb
            acc /= self.j_e + self.j_in
            a[W_E] = acc
            a[W_IN] = acc
        else:
            t_c = np.zeros(N_STATES)
            t_c[CAP] = float(mode.clutch)
            a[W_E] = -t_c / self.j_e
            a[W_E, T_E] += 1.0 / self.j_e
            a[W_E, W_E] -= self.b_e / self.j_e
            a[W_IN] = (t_c - t_gb / self.n_gb) / self.j_in
            a[W_IN, W_IN] -= self.b_in / self.j_in

        _joint_rows(a, mode.gearbox, S_GB, B_GB, W_IN, 1.0 / self.n_gb, W_OS, self.k_g, self.c_g)
        a[W_OS] = (t_gb - r_p) / self.j_os
        a[S_P, W_OS] = 1.0
        a[S_P, W_P] = -1.0
        a[W_P] = (r_p - t_d / self.n_fd) / self.j_p
        _joint_rows(a, mode.final_drive, S_D, B_FD, W_P, 1.0 / self.n_fd, W_W, self.k_d, self.c_d)
        a[W_W] = t_d / self.j_v
        b[W_W, U_LOAD] = -1.0 / self.j_v
        if self.tau_e > 0.0:
            a[T_E, T_E] = -1.0 / self.tau_e
            b[T_E, U_TCMD] = 1.0 / self.tau_e
        if self.tau_c > 0.0:
            a[CAP, CAP] = -1.0 / self.tau_c
            b[CAP, U_CREQ] = 1.0 / self.tau_c
        a[TH_OS, W_OS] = 1.0
        a[TH_W, W_W] = 1.0
        lin = _Linear(a, b)
        self._linear[mode] = lin
        return lin

    def flow_matrices(self, mode: Mode) -> list[FloatArray]:
        """[Φ Γ] for the dyadic sub-steps dt/2^l, l = 0..EVENT_LEVELS (cached per mode).

        x(t + dt/2^l) = Φ_l x + Γ_l u with u held. One matrix exponential at the
        finest level, then exact squaring up (E_{l-1} = E_l²), so every level is
        consistent with the others to rounding.
        """
        cached = self._discrete.get(mode)
        if cached is not None:
            return cached
        lin = self.linear(mode)
        n = N_STATES + N_INPUTS
        aug = np.zeros((n, n))
        aug[:N_STATES, :N_STATES] = lin.a
        aug[:N_STATES, N_STATES:] = lin.b
        e = expm(aug * (self.dt_s / 2**EVENT_LEVELS))
        levels = [e]
        for _ in range(EVENT_LEVELS):
            e = e @ e
            levels.append(e)
        if not np.isfinite(e).all():
            # the state would turn NaN in the first step and fail far from the cause
            raise ConfigError(
                f"truck {self.truck.name!r} in gear {self.gear}: the driveline's flow over "
                f"dt_s = {self.dt_s:g} s overflows (not finite): a stiffness, damping or "
                "inertia many orders of magnitude outside a truck's range"
            )
        levels.reverse()
        out = [np.ascontiguousarray(m[:N_STATES, :]) for m in levels]
        self._discrete[mode] = out
        return out

    # ------------------------------------------------------------------ events
    def event_functions(self, mode: Mode) -> tuple[FloatArray, FloatArray]:
        """(G, g0) with event functions g = G x + g0 that stay >= 0 while in ``mode``.

        Row order: gearbox joint (2 rows), final-drive joint (2 rows), clutch
        (2 rows). Unused rows are identically +1. The half-gap offsets are
        filled in by the caller (they change with wear events), so g0 here
        holds a 1 where the row needs the half-gap and 0 otherwise.
        """
        cached = self._events.get(mode)
        if cached is not None:
            return cached
        g = np.zeros((6, N_STATES))
        g0 = np.zeros(6)
        r_gb, _, r_d = self.rows
        for base, jmode, pos, row in (
            (0, mode.gearbox, B_GB, r_gb),
            (2, mode.final_drive, B_FD, r_d),
        ):
            if jmode == GAP:
                g[base, pos] = -1.0  # α - θb >= 0
                g[base + 1, pos] = 1.0  # θb + α >= 0
                g0[base] = g0[base + 1] = 1.0  # marker: add α
            else:
                g[base] = row * float(jmode)  # contact torque keeps its sign
                g0[base + 1] = 1.0e30  # unused
        if mode.clutch == STICK:
            row = self.stick_clutch_row(mode.gearbox)
            g[4] = -row
            g[4, CAP] += 1.0  # C - T_c >= 0
            g[5] = row
            g[5, CAP] += 1.0  # C + T_c >= 0
        else:
            g[4, W_E] = float(mode.clutch)
            g[4, W_IN] = -float(mode.clutch)  # slip speed keeps its sign
            g0[5] = 1.0e30
        self._events[mode] = (g, g0)
        return g, g0


def _joint_rows(
    a: FloatArray,
    jmode: int,
    s_idx: int,
    b_idx: int,
    up_idx: int,
    up_gain: float,
    down_idx: int,
    k: float,
    c: float,
) -> None:
    """Fill the twist and gap-position rows of one backlash joint."""
    if jmode != GAP:
        a[s_idx, up_idx] = up_gain
        a[s_idx, down_idx] = -1.0
        return
    # in the gap: T = 0; twist relaxes with time constant c/k, the gap absorbs the rest
    a[b_idx, up_idx] = up_gain
    a[b_idx, down_idx] = -1.0
    if c > 0.0:
        a[s_idx, s_idx] = -k / c
        a[b_idx, s_idx] = k / c


def interp(x: float, xs: tuple[float, ...], ys: tuple[float, ...]) -> float:
    """Piecewise-linear interpolation held flat outside the table (scalar, allocation-free)."""
    if x <= xs[0]:
        return ys[0]
    if x >= xs[-1]:
        return ys[-1]
    i = bisect_left(xs, x, 1)  # the first breakpoint at or above x (xs ascending)
    x0, x1 = xs[i - 1], xs[i]
    return ys[i - 1] + (ys[i] - ys[i - 1]) * (x - x0) / (x1 - x0)


def smooth_sign(v: float, width: float) -> float:
    """A sign function that fades linearly-ish to 0 within ``width`` of zero."""
    return v / math.sqrt(v * v + width * width)
