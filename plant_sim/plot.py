"""Trace plots in the style of the thesis figures (matplotlib, no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from plant_sim.errors import OutputError
from plant_sim.outputs import make_parent
from plant_sim.runner import Trace


def plot_trace(trace: Trace, path: Path, title: str | None = None) -> Path:
    """Four panels: speeds referred to the wheel, shaft torques, gap positions, torques in."""
    t = trace["t_s"]
    gear_ratio_total = trace["engine_speed_rad_s"] / trace["wheel_speed_rad_s"].clip(1e-6)
    fd_ratio = trace["pinion_speed_rad_s"] / trace["wheel_speed_rad_s"].clip(1e-6)
    fig, ax = plt.subplots(4, 1, figsize=(10, 11), sharex=True)
    ax[0].plot(t, trace["engine_speed_rad_s"] / gear_ratio_total.mean(), label="engine / n_tot")
    ax[0].plot(t, trace["output_shaft_speed_rad_s"] / fd_ratio.mean(), label="output shaft / n_fd")
    ax[0].plot(t, trace["wheel_speed_rad_s"], label="wheel")
    ax[0].set_ylabel("speed at wheel [rad/s]")
    ax[0].legend(loc="best", fontsize=8)
    ax[1].plot(t, trace["driveshaft_torque_nm"] / 1e3, label="drive shafts")
    ax[1].plot(t, trace["propshaft_torque_nm"] * fd_ratio.mean() / 1e3, label="propshaft x n_fd")
    ax[1].set_ylabel("shaft torque at wheel [kNm]")
    ax[1].legend(loc="best", fontsize=8)
    ax[2].plot(t, trace["fd_gap_position_rad"] / trace["fd_half_gap_rad"], label="final drive")
    ax[2].plot(
        t,
        trace["gb_gap_position_rad"] / trace["gb_half_gap_rad"].clip(1e-12),
        label="gearbox",
        linestyle="--",
    )
    ax[2].set_ylabel("gap position θb/α [-]")
    ax[2].set_ylim(-1.15, 1.15)
    ax[2].legend(loc="best", fontsize=8)
    ax[3].plot(t, trace["demand_nm"], label="driver demand")
    ax[3].plot(t, trace["engine_torque_nm"], label="engine torque")
    ax[3].plot(t, trace["clutch_torque_nm"], label="clutch torque")
    ax[3].plot(t, trace["clutch_capacity_nm"], label="clutch capacity", linestyle=":")
    ax[3].set_ylabel("torque [Nm]")
    ax[3].set_xlabel("time [s]")
    ax[3].legend(loc="best", fontsize=8)
    for a in ax:
        a.grid(True, alpha=0.3)
    fig.suptitle(title or f"{trace.scenario} ({trace.truck}, seed {trace.seed})")
    fig.tight_layout()
    try:
        make_parent(path)
        fig.savefig(path, dpi=110)
    except OSError as err:
        raise OutputError(f"{path}: cannot write: {err.strerror or err}") from None
    finally:
        plt.close(fig)
    return path
