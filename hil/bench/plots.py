"""Figures of the results page (matplotlib, Agg, deterministic: no timestamps in the PNGs)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.figure import Figure

from hil.bench import tradeoff
from hil.bench.bound import two_inertia_bound
from hil.bench.runner import RunResult
from hil.bench.suite import CONTROLLERS
from hil.bench.sweep import SWEEPS, curve, reference
from hil.closed_loop import ClosedLoopRun
from plant_sim.params import TruckParams

COLOURS = {"baseline": "tab:red", "observer": "tab:blue", "oracle": "tab:green"}
MARKERS = {"baseline": "s", "observer": "o", "oracle": "^"}
_PNG_META = {"Software": None}  # keep the PNG bytes independent of the matplotlib version


def _save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100, metadata=_PNG_META)
    plt.close(fig)
    return path


def plot_bound(
    results: Sequence[RunResult],
    truck: TruckParams,
    gear: int,
    allowed_nm: Sequence[float],
    path: Path,
    nominal: Callable[[RunResult], bool] = lambda r: False,
) -> Path:
    """Left: the nominal runs' commanded crossings over the bound curves (``nominal`` picks
    the runs). Right: every commanded crossing of ``results`` against its own bound."""
    fig, ax = plt.subplots(1, 2, figsize=(13, 5.2))
    a = ax[0]
    styles = ("-", "--", ":", "-.")
    for i, c_nm in enumerate(allowed_nm):
        for direction, colour in ((1, "k"), (-1, "0.5")):
            b = two_inertia_bound(truck, gear, direction=direction, clutch_torque_nm=c_nm)
            v, t = b.curve(400)
            name = "tip-in" if direction > 0 else "tip-out"
            a.plot(
                v,
                t * 1e3,
                styles[i % 4],
                color=colour,
                lw=1.2,
                label=f"bound {name}, C ≤ {c_nm:.0f} Nm",
            )
    for c in CONTROLLERS:
        pts = [
            (x.impact_speed_rad_s, x.duration_s)
            for r in results
            if r.case.controller == c and nominal(r)
            for x in r.crossings
            if x.commanded
        ]
        if pts:
            v, t = np.array(pts).T
            a.scatter(v, t * 1e3, c=COLOURS[c], marker=MARKERS[c], s=36, label=c, zorder=3)
    a.set_xscale("log")
    a.set_yscale("log")
    a.set_xlim(0.05, 20.0)
    a.set_xlabel("impact speed across the gap [rad/s at the pinion]")
    a.set_ylabel("time in the gap [ms]")
    a.set_title(f"{truck.name}, gear {gear}: crossings vs the push-then-coast bound", fontsize=10)
    a.grid(True, which="both", alpha=0.3)
    a.legend(fontsize=7, loc="upper right")
    a = ax[1]
    for c in CONTROLLERS:
        pts = [
            (x.impact_speed_rad_s, x.duration_s / x.bound_full_s)
            for r in results
            if r.case.controller == c
            for x in r.crossings
            if x.commanded and math.isfinite(x.bound_full_s) and x.bound_full_s > 0
        ]
        if pts:
            v, ratio = np.array(pts).T
            a.scatter(v, ratio, c=COLOURS[c], marker=MARKERS[c], s=14, alpha=0.6, label=c)
    a.axhline(1.0, color="k", lw=1)
    a.set_xscale("log")
    a.set_yscale("log")
    a.set_xlabel("impact speed [rad/s at the pinion]")
    a.set_ylabel("time in gap / bound at full clutch capacity")
    a.set_title(
        "every commanded crossing of the suite vs its own bound (1 = physically fastest)",
        fontsize=10,
    )
    a.grid(True, which="both", alpha=0.3)
    a.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def plot_sweeps(results: Sequence[RunResult], path: Path) -> Path:
    """Rows: p-p shaft torque oscillation, t90; columns: the four sweeps."""
    keys = (("pp_torque_nm", "p-p shaft torque osc. [kNm]", 1e-3), ("t90_s", "t90 [ms]", 1e3))
    names = ("size", "stiffness", "inertia", "noise")
    fig, ax = plt.subplots(len(keys), len(names), figsize=(16, 7.5), squeeze=False)
    for j, name in enumerate(names):
        spec = SWEEPS[name]
        group = f"sweep:{name}"
        for i, (key, label, scale) in enumerate(keys):
            a = ax[i][j]
            for c in CONTROLLERS:
                xs, med, worst = curve(results, group, spec.variable, c, key)
                if name == "size":
                    if c == "observer" and xs:
                        x = np.array(xs) * 100
                        a.plot(
                            x, np.array(med) * scale, "-o", color=COLOURS[c], label=f"{c} median"
                        )
                        a.plot(
                            x, np.array(worst) * scale, ":", color=COLOURS[c], label=f"{c} worst"
                        )
                    elif c != "observer":
                        ref = reference(results, group, c, key)
                        if math.isfinite(ref):
                            a.axhline(
                                ref * scale, color=COLOURS[c], ls="--", label=f"{c} (no size input)"
                            )
                elif xs:
                    a.plot(
                        xs,
                        np.array(med) * scale,
                        "-" + MARKERS[c],
                        color=COLOURS[c],
                        label=f"{c} median",
                    )
                    a.plot(xs, np.array(worst) * scale, ":", color=COLOURS[c])
            if name == "size":
                a.axvspan(-30, 30, color="0.9", zorder=0)
            a.set_xlabel(spec.label, fontsize=8)
            a.set_ylabel(label, fontsize=8)
            a.grid(True, alpha=0.3)
            if i == 0:
                a.set_title(name, fontsize=10)
                a.legend(fontsize=6)
    fig.tight_layout()
    return _save(fig, path)


def plot_monte_carlo(results: Sequence[RunResult], path: Path) -> Path:
    """Left: CDF of p-p torque per controller. Right: observer/baseline ratio vs mass and gap."""
    mc = [r for r in results if r.case.group == "montecarlo"]
    fig, ax = plt.subplots(1, 2, figsize=(13, 4.8))
    for c in CONTROLLERS:
        vals = np.sort(
            [
                m["pp_torque_nm"]
                for r in mc
                if r.case.controller == c
                for m in r.manoeuvres
                if math.isfinite(m["pp_torque_nm"])
            ]
        )
        if len(vals):
            ax[0].step(
                vals / 1e3,
                np.arange(1, len(vals) + 1) / len(vals),
                where="post",
                color=COLOURS[c],
                label=c,
            )
    ax[0].set_xlabel("p-p shaft torque oscillation after contact [kNm]")
    ax[0].set_ylabel("fraction of random trucks")
    ax[0].grid(True, alpha=0.3)
    ax[0].legend()
    by: dict[str, dict[str, RunResult]] = {}
    for r in mc:
        by.setdefault(r.case.situation, {})[r.case.controller] = r
    pts = []
    for pair in by.values():
        if "observer" in pair and "baseline" in pair:
            a = pair["observer"].manoeuvres[0]["pp_torque_nm"]
            b = pair["baseline"].manoeuvres[0]["pp_torque_nm"]
            if math.isfinite(a) and math.isfinite(b) and b > 0:
                case = pair["observer"].case
                pts.append((case.tag("mass_t"), case.tag("gear"), case.manoeuvre.kind, a / b))
    gears = sorted({p[1] for p in pts})
    cmap = plt.get_cmap("viridis", max(1, len(gears)))
    for kind, marker in (("tip_in", "o"), ("tip_out", "v")):
        for i, g in enumerate(gears):
            sel = [(m, r) for m, gg, k, r in pts if k == kind and gg == g]
            if sel:
                m, ratio = np.array(sel).T
                ax[1].scatter(
                    m, ratio, color=cmap(i), marker=marker, s=34, label=f"{kind} gear {g:.0f}"
                )
    ax[1].axhline(1.0, color="k", lw=1)
    ax[1].axhline(0.4, color="k", lw=1, ls="--", label="-60 % target")
    ax[1].set_xlabel("vehicle mass [t]")
    ax[1].set_ylabel("p-p torque: observer / baseline")
    ax[1].grid(True, alpha=0.3)
    ax[1].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    return _save(fig, path)


def plot_traces(
    runs: Sequence[ClosedLoopRun], path: Path, window: tuple[float, float], title: str
) -> Path:
    """Thesis-style panels, one column per run: speeds, shaft torque, position and size,
    clutch torque, modes."""
    n = len(runs)
    fig, ax = plt.subplots(
        5, n, figsize=(max(11.0, 5.2 * n), 13), sharex=True, sharey="row", squeeze=False
    )
    for j, run in enumerate(runs):
        tr, e = run.trace, run.ecu
        t = tr["t_s"]
        sel = (t >= window[0]) & (t <= window[1])
        te = e["ecu_t_s"]
        se = (te >= window[0]) & (te <= window[1])
        n_fd = run.truck.final_drive.ratio
        n_tot = n_fd * run.truck.gearbox.ratio(int(tr["gear"][0]))
        a = ax[0][j]
        a.plot(t[sel], tr["engine_speed_rad_s"][sel] / n_tot, label="engine / n_tot")
        a.plot(t[sel], tr["output_shaft_speed_rad_s"][sel] / n_fd, label="output shaft / n_fd")
        a.plot(t[sel], tr["wheel_speed_rad_s"][sel], label="wheel")
        a.set_ylabel("speed at wheel [rad/s]")
        a.set_title(f"{run.controller}", fontsize=11)
        a = ax[1][j]
        a.plot(
            t[sel], tr["driveshaft_torque_nm"][sel] / 1e3, color="tab:purple", label="drive shafts"
        )
        a.set_ylabel("shaft torque [kNm]")
        a = ax[2][j]
        half = tr["fd_half_gap_rad"][sel] * 1e3
        a.plot(t[sel], tr["fd_gap_position_rad"][sel] * 1e3, "k", label="true position")
        a.plot(t[sel], half, "k:", label="true ±half-gap")
        a.plot(t[sel], -half, "k:")
        a.step(
            te[se],
            e["ecu_position_rad"][se] * 1e3,
            where="post",
            color="tab:blue",
            label="estimated position",
        )
        a.step(
            te[se],
            e["ecu_half_gap_estimate_rad"][se] * 1e3,
            where="post",
            color="tab:orange",
            label="size observer α̂",
        )
        a.step(
            te[se],
            e["ecu_half_gap_rad"][se] * 1e3,
            where="post",
            color="tab:green",
            ls="--",
            label="half-gap used",
        )
        a.set_ylabel("final-drive gap at pinion [mrad]")
        a = ax[3][j]
        a.plot(t[sel], tr["demand_nm"][sel], label="driver demand")
        a.plot(t[sel], tr["engine_torque_nm"][sel], label="engine torque")
        a.step(te[se], e["ecu_request_nm"][se], where="post", label="clutch request")
        a.plot(t[sel], tr["clutch_torque_nm"][sel], label="clutch torque")
        a.set_ylabel("torque at engine [Nm]")
        a.set_ylim(-400, 4000)
        a = ax[4][j]
        a.step(
            te[se],
            e["ecu_phase"][se],
            where="post",
            label="controller phase (0 contact, 1 cross, 2 hand-back, 3/4 ramps)",
        )
        a.step(
            te[se],
            e["ecu_contact_side"][se] - 0.05,
            where="post",
            label="observer side (±1, 0 gap)",
        )
        a.plot(t[sel], tr["fd_mode"][sel] + 0.05, label="true side (±1, 0 gap)")
        a.set_ylabel("modes")
        a.set_xlabel("time [s]")
        for row in ax:
            row[j].grid(True, alpha=0.3)
            row[j].legend(fontsize=6, loc="best")
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def plot_tradeoff(results: Sequence[RunResult], path: Path, calibrated_rate: float) -> Path:
    """Cut vs t90 ratio, one line per situation through the rates, the target box shaded."""
    fig, ax = plt.subplots(figsize=(8.5, 5.5))
    ax.fill_between(
        [0.0, tradeoff.T90_RATIO_TARGET],
        tradeoff.PP_CUT_TARGET * 100,
        100,
        color="#c8e6c9",
        zorder=0,
        label="target box: cut >= 60 %, t90 <= 1.10x",
    )
    for situation, points in tradeoff.frontier(results).items():
        xs = [r for _, _, r in points]
        ys = [100 * c for _, c, _ in points]
        (line,) = ax.plot(xs, ys, "-o", ms=3, label=situation)
        for rate, c, r in points:
            if rate == calibrated_rate:
                ax.plot([r], [100 * c], "s", ms=8, mfc="none", color=line.get_color())
    ax.set_xlim(0.4, None)
    ax.set_xlabel("t90 observer / baseline")
    ax.set_ylabel("p-p shaft-torque oscillation cut vs baseline [%]")
    ax.set_title("Hand-back rate sweep (squares: calibrated rate; faster lock-up moves left)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    return _save(fig, path)
