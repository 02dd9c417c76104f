"""Control-quality and observer metrics of a closed-loop run (DESIGN.md section 7).

All figures come from the plant's truth (1 kHz) and the ECU's per-cycle
outputs. Definitions (units in the key names):

* ``time_to_contact_s``: demand change -> first true final-drive contact on
  the side the new demand drives towards.
* ``impact_speed_rad_s``: gap closing speed at that contact, at the pinion.
* ``pp_torque_nm``: peak-to-peak post-contact drive-shaft torque
  *oscillation*: over ``window_s`` after contact, the drive-shaft torque minus
  its centred moving average over one period of the first driveline mode
  (locked-clutch two-mass estimate from the truck's own parameters). A moving
  average over exactly one period removes that oscillation and keeps ramps.
  Only samples whose average has its whole period count: at the trace's end the
  average's window is cut short, and there a ramp reads as an oscillation (a run
  that ends inside the window is judged on the part of it that can be judged).
* ``pp_wheel_speed_rad_s``: the same on the wheel speed.
* ``t90_s``: demand change -> vehicle acceleration first covering 90 % of the
  way from its value before the change to the requested steady acceleration
  (engine torque at the end of the window through the whole driveline,
  minus the load), acceleration from the wheel speed smoothed over 20 ms.
  The window ends 2 s after the change, or just before the demand's next
  sign change if that comes first (a run with several reversals), or at the
  run's end (a run cut short: its request is the engine torque there).
* ``max_jerk_m_s3``: largest |da/dt| over ``window_s`` after the change (a
  smoothed over 50 ms), where the smoothing sees only computed accelerations (not
  the trace's first and last 20 ms, for which the wheel speed has no neighbours).
* ``position_rms_fraction``: RMS position error during true crossings at ECU
  cycles, as a fraction of the whole gap (2α).
* ``contact_delay_cycles``: per true contact after a gap of at least one ECU
  period (shorter bounces cannot be seen at the ECU's sample rate) and at
  least :data:`MIN_GAP_DEPTH_FRACTION` of the whole gap deep (a graze: the
  teeth unload to zero and touch again without measurably parting), |ECU
  contact flag time - true contact time| / ECU period, worst over the run;
  within one cycle means <= 1. No flag of that side within :data:`CONTACT_SEARCH_S`
  is inf, unless the run ends before that window does (then it is not judged).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from hil.closed_loop import ClosedLoopRun, FloatArray
from plant_sim.params import TruckParams

GAP = 0
#: a re-contact counts for the contact delay only after the teeth parted by at least this
#: fraction of the whole gap (2α): 0.8 mrad at the pinion for the default 40 mrad gap, a
#: mean relative speed of 0.08 rad/s over one 10 ms cycle. The grazes left out are a few
#: thousandths of the gap deep (0.3 % in a 60 t gear 4 tip-out: 0.12 mrad in 23 ms, a
#: relative speed under the output-shaft sensor's 0.013 rad/s resolution); the shallowest
#: real excursions the observer misses are 7-10 % deep and still count
MIN_GAP_DEPTH_FRACTION = 0.02
_DELAY_DIGITS = 9  # contact delays in ECU cycles, rounded to this many decimals


def finite_or_none(value: float) -> float | None:
    """``value``, or None where it is not finite (a JSON figure: NaN and inf are not JSON)."""
    return value if math.isfinite(value) else None


def jsonable(value: Any) -> Any:
    """``value`` (dicts, lists, tuples, numbers) with every float that is not finite as None
    and every dict key a string: what ``--json`` lines print (null, not NaN or Infinity)."""
    if isinstance(value, float):
        return finite_or_none(value)
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    return value


def first_mode_period_s(truck: TruckParams, gear: int) -> float:
    """Period of the first driveline mode, locked clutch, two-mass estimate at the wheel."""
    n_gb = truck.gearbox.ratio(gear)
    n_fd = truck.final_drive.ratio
    gb = truck.gearbox
    j1 = (truck.engine.inertia_kgm2 + gb.input_inertia_kgm2) * (n_gb * n_fd) ** 2 + (
        gb.output_inertia_kgm2 + truck.final_drive.pinion_inertia_kgm2
    ) * n_fd**2
    j2 = truck.vehicle.equivalent_inertia_kgm2
    k_p = truck.propshaft.stiffness_nm_per_rad * n_fd**2
    k_d = truck.driveshafts.stiffness_nm_per_rad
    k = k_p * k_d / (k_p + k_d)
    omega = math.sqrt(k * (1.0 / j1 + 1.0 / j2))
    return 2.0 * math.pi / omega


def centred_moving_average(x: FloatArray, n: int) -> FloatArray:
    """Centred moving average over ``n`` samples (edges: shrinking window)."""
    n = max(1, n)
    c = np.concatenate(([0.0], np.cumsum(x)))
    half = n // 2
    idx = np.arange(len(x))
    lo = np.clip(idx - half, 0, len(x))
    hi = np.clip(idx - half + n, 0, len(x))
    out: FloatArray = (c[hi] - c[lo]) / (hi - lo)
    return out


def whole_window(n_samples: int, n: int, margin: int = 0) -> np.ndarray:
    """Which of ``n_samples`` samples have the whole ``n``-sample window of
    :func:`centred_moving_average` inside ``[margin, n_samples - margin)``: the rest are
    averaged over a window the trace's ends cut short (or over ``margin`` samples at
    either end that hold no value)."""
    n = max(1, n)
    lo = np.arange(n_samples) - n // 2
    return (lo >= margin) & (lo + n <= n_samples - margin)


@dataclass(frozen=True)
class ManoeuvreMetrics:
    time_to_contact_s: float
    impact_speed_rad_s: float
    pp_torque_nm: float
    pp_wheel_speed_rad_s: float
    t90_s: float
    max_jerk_m_s3: float
    position_rms_fraction: float
    contact_delay_cycles: float  # worst |delay| over the run's contacts

    def as_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in self.__dict__.items()}


def demand_step_time_s(run: ClosedLoopRun) -> tuple[float, int]:
    """Time of the first demand sign change and the new demand's sign."""
    t = run.trace["t_s"]
    d = run.trace["demand_nm"]
    s0 = np.sign(d[0])
    k = int(np.argmax(np.sign(d) != s0))
    return float(t[k]), int(np.sign(d[k]))


def next_demand_change_s(run: ClosedLoopRun, t_step_s: float) -> float:
    """Time (s) of the demand's next sign change after the one at ``t_step_s`` (found as
    :func:`demand_step_time_s` finds that one); inf if the demand keeps its new sign to
    the end of the run (a single tip-in or tip-out)."""
    t = run.trace["t_s"]
    d = run.trace["demand_nm"]
    k_step = int(np.searchsorted(t, t_step_s))
    later = np.flatnonzero(np.sign(d[k_step:]) != np.sign(d[k_step]))
    return float(t[k_step + later[0]]) if len(later) else math.inf


def contacts(
    run: ClosedLoopRun, min_gap_s: float = 0.0, min_depth_fraction: float = 0.0
) -> list[tuple[float, int, float]]:
    """True final-drive contacts: (time s, side, closing speed rad/s at the pinion).

    ``min_gap_s``: only contacts that end a gap at least this long;
    ``min_depth_fraction``: ... in which the position got at least this fraction of the
    whole gap (2α) away from the flank it left (a crossing to the other side: ~1).
    """
    tr = run.trace
    mode = tr["fd_mode"]
    pos = tr["fd_gap_position_rad"]
    half = tr["fd_half_gap_rad"]
    t = tr["t_s"]
    if len(t) < 2:
        return []  # a single sample: nothing opens or closes
    dt = float(t[1] - t[0])
    opens = np.flatnonzero((mode[1:] == GAP) & (mode[:-1] != GAP)) + 1
    out = []
    for k in np.flatnonzero((mode[1:] != GAP) & (mode[:-1] == GAP)) + 1:
        before = opens[opens <= k]
        if min_gap_s > 0.0 and len(before) and (k - before[-1]) * dt < min_gap_s:
            continue
        if min_depth_fraction > 0.0 and len(before):
            k0 = int(before[-1])
            left = float(mode[k0 - 1])
            depth = float(np.max(np.abs(pos[k0:k] - left * half[k0:k]))) / (2.0 * half[k0])
            if depth < min_depth_fraction:
                continue
        speed = float(pos[k - 1] - pos[k - 2]) / dt if k >= 2 else math.nan
        out.append((float(t[k]), int(mode[k]), speed))
    return out


#: how far (s) from a true contact the ECU's contact flag is looked for; a contact closer
#: than this to the run's end with no flag yet is not judged (the flag may be due after it)
CONTACT_SEARCH_S = 0.2


def observer_errors(run: ClosedLoopRun) -> tuple[float, float]:
    """(RMS position error in crossings / whole gap, worst |contact delay| in ECU cycles;
    inf when a contact has no flag within CONTACT_SEARCH_S of it)."""
    e = run.ecu
    in_gap = e["true_fd_mode"] == GAP
    est = e["ecu_position_rad"]
    ok = in_gap & np.isfinite(est)
    if ok.any():
        err = est[ok] - e["true_position_rad"][ok]
        rms = float(np.sqrt(np.mean(err**2)) / (2.0 * np.mean(e["true_half_gap_rad"][ok])))
    else:
        rms = math.nan
    t_e = e["ecu_t_s"]
    side = e["ecu_contact_side"]
    flags = np.flatnonzero((side[1:] != 0) & (side[:-1] == 0)) + 1
    worst = 0.0
    for t_c, s, _ in contacts(
        run, min_gap_s=run.ecu_period_s, min_depth_fraction=MIN_GAP_DEPTH_FRACTION
    ):
        cands = [k for k in flags if side[k] == s and abs(t_e[k] - t_c) < CONTACT_SEARCH_S]
        if not cands:
            if t_c + CONTACT_SEARCH_S > t_e[-1]:
                continue  # the run ended before the ECU's flag was due: not judged
            return rms, math.inf
        k = min(cands, key=lambda i: abs(t_e[i] - t_c))
        # both clocks run on the plant's step grid: round off the float noise, so a flag
        # exactly one cycle after a contact on a cycle boundary reads 1, not 1 + 1e-15
        worst = max(worst, round(abs(t_e[k] - t_c) / run.ecu_period_s, _DELAY_DIGITS))
    return rms, worst


def manoeuvre_metrics(run: ClosedLoopRun, window_s: float = 1.5) -> ManoeuvreMetrics:
    """Figures of a single tip-in or tip-out run; NaN for the manoeuvre's figures when the
    demand never changes sign in the run (e.g. a run cut short before its step, or a
    trace of a single sample)."""
    tr = run.trace
    t = tr["t_s"]
    if len(t) < 2 or not np.any(np.sign(tr["demand_nm"]) != np.sign(tr["demand_nm"][0])):
        rms, delay = observer_errors(run)
        nan = math.nan
        return ManoeuvreMetrics(nan, nan, nan, nan, nan, nan, rms, delay)
    dt = float(t[1] - t[0])
    t_step, sign = demand_step_time_s(run)
    cs = [c for c in contacts(run) if c[0] > t_step and c[1] == sign]
    gear = int(tr["gear"][0])
    period = first_mode_period_s(run.truck, gear)
    n_ma = max(1, round(period / dt))
    radius = run.truck.vehicle.wheel_radius_m
    if cs:
        t_c, _, impact = cs[0]
        win = (t >= t_c) & (t <= t_c + window_s) & whole_window(len(t), n_ma)
        tds = tr["driveshaft_torque_nm"]
        w = tr["wheel_speed_rad_s"]
        if win.any():
            pp_t = float(np.ptp((tds - centred_moving_average(tds, n_ma))[win]))
            pp_w = float(np.ptp((w - centred_moving_average(w, n_ma))[win]))
        else:  # the run ends within half a mode period of the contact
            pp_t = pp_w = math.nan
    else:
        t_c, impact, pp_t, pp_w = math.nan, math.nan, math.nan, math.nan
    # acceleration and t90
    w = tr["wheel_speed_rad_s"]
    lag = max(1, round(0.02 / dt))
    acc = np.zeros_like(w)
    acc[lag:-lag] = (w[2 * lag :] - w[: -2 * lag]) / (2 * lag * dt) * radius
    k0 = int(np.searchsorted(t, t_step))
    a0 = float(np.mean(acc[max(lag, k0 - 100) : k0]))
    k_end = min(len(t) - 1 - lag, int(np.searchsorted(t, t_step + window_s + 0.5)))
    # the steady request is the one this step asked for: in a run that reverses again
    # (load_reversals: every 1.5 s) the engine torque 2 s on belongs to the next step
    t_next = next_demand_change_s(run, t_step)
    if math.isfinite(t_next):
        k_end = min(k_end, int(np.searchsorted(t, t_next)) - 1)
    truck = run.truck
    n_tot = truck.gearbox.ratio(gear) * truck.final_drive.ratio
    gb, fd = truck.gearbox, truck.final_drive
    j_tot = (
        truck.vehicle.equivalent_inertia_kgm2
        + (gb.output_inertia_kgm2 + fd.pinion_inertia_kgm2) * fd.ratio**2
        + (gb.input_inertia_kgm2 + truck.engine.inertia_kgm2) * n_tot**2
    )
    te_end = float(tr["engine_torque_nm"][k_end])
    v = tr["vehicle_speed_m_s"]
    veh = truck.vehicle
    a_req = np.empty_like(w)
    load = veh.mass_kg * veh.gravity_m_per_s2 * veh.rolling_resistance_coeff + (
        0.5 * veh.air_density_kg_per_m3 * veh.drag_area_m2 * v * np.abs(v)
    )
    a_req[:] = radius * (te_end * n_tot - load * radius) / j_tot
    frac = sign * (acc - a0) - 0.9 * sign * (a_req - a0)
    after = np.flatnonzero((t > t_step) & (frac >= 0.0) & (np.arange(len(t)) < k_end))
    t90 = float(t[after[0]] - t_step) if len(after) else math.nan
    n_j = max(1, round(0.05 / dt))
    a_s = centred_moving_average(acc, n_j)
    jerk = np.abs(np.diff(a_s)) / dt
    # acc is 0 in the first and last ``lag`` samples: no jerk from those
    smoothed = whole_window(len(t), n_j, margin=lag)
    jwin = (t[1:] > t_step) & (t[1:] <= t_step + window_s) & smoothed[1:] & smoothed[:-1]
    max_jerk = float(np.max(jerk[jwin])) if jwin.any() else math.nan
    rms, delay = observer_errors(run)
    return ManoeuvreMetrics(
        time_to_contact_s=t_c - t_step,
        impact_speed_rad_s=abs(impact),
        pp_torque_nm=pp_t,
        pp_wheel_speed_rad_s=pp_w,
        t90_s=t90,
        max_jerk_m_s3=max_jerk,
        position_rms_fraction=rms,
        contact_delay_cycles=delay,
    )


def size_errors_after_reversals(run: ClosedLoopRun, settle_s: float = 0.4) -> list[float]:
    """|size estimate - true| / true, sampled ``settle_s`` after each true contact."""
    e = run.ecu
    t_e = e["ecu_t_s"]
    out = []
    for t_c, _, _ in contacts(run):
        k = int(np.searchsorted(t_e, t_c + settle_s))
        if k >= len(t_e):
            break
        est, true = e["ecu_half_gap_estimate_rad"][k], e["true_half_gap_rad"][k]
        out.append(abs(est - true) / true)
    return out
