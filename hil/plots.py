"""Rehearsal plots: speeds, shaft torque, true vs estimated backlash, clutch request, modes."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt


def plot_rehearsal(
    trace_path: Path, ecu: dict[str, np.ndarray], path: Path, title: str = ""
) -> Path:
    """Five panels from the plant trace (1 kHz) and the ECU's decoded frames (per cycle).

    Backlash angles are shown at the wheel side, as the status and truth frames carry them.
    """
    tr = np.load(trace_path)
    t = tr["t_s"]
    n_fd = np.nanmedian(tr["pinion_speed_rad_s"] / np.clip(tr["wheel_speed_rad_s"], 1e-6, None))
    te = ecu["t_s"]
    fig, ax = plt.subplots(5, 1, figsize=(10, 13), sharex=True)
    ratio = np.nanmedian(tr["engine_speed_rad_s"] / np.clip(tr["wheel_speed_rad_s"], 1e-6, None))
    ax[0].plot(t, tr["engine_speed_rad_s"] / ratio, label="engine / n_tot")
    ax[0].plot(t, tr["output_shaft_speed_rad_s"] / n_fd, label="output shaft / n_fd")
    ax[0].plot(t, tr["wheel_speed_rad_s"], label="wheel")
    ax[0].set_ylabel("speed at wheel [rad/s]")
    ax[1].plot(t, tr["driveshaft_torque_nm"] / 1e3, label="drive shafts (true)")
    ax[1].set_ylabel("shaft torque [kNm]")
    ax[2].plot(t, tr["fd_gap_position_rad"] / n_fd * 1e3, label="true position")
    ax[2].plot(t, tr["fd_half_gap_rad"] / n_fd * 1e3, "k:", label="true ±half gap")
    ax[2].plot(t, -tr["fd_half_gap_rad"] / n_fd * 1e3, "k:")
    ax[2].step(te, ecu["position_rad"] * 1e3, where="post", label="estimated position")
    ax[2].step(te, ecu["half_gap_rad"] * 1e3, where="post", label="estimated half gap")
    ax[2].set_ylabel("final-drive backlash\nat wheel [mrad]")
    ax[3].plot(t, tr["demand_nm"], label="driver demand")
    ax[3].plot(t, tr["engine_torque_nm"], label="engine torque")
    ax[3].step(te, ecu["request_nm"], where="post", label="ECU clutch request")
    ax[3].plot(t, tr["applied_request_nm"], ":", label="applied by actuator")
    ax[3].plot(t, tr["clutch_capacity_nm"], "--", label="clutch capacity")
    ax[3].set_ylabel("torque [Nm]")
    ax[3].set_ylim(-500, 4000)
    ax[4].step(te, ecu["controller_mode"], where="post", label="ECU mode (0 pt,1 ct,2 cr,3 fb)")
    ax[4].step(te, ecu["request_mode"] + 0.05, where="post", label="request mode (1 = controlled)")
    ax[4].plot(t, tr["fd_mode"], label="true final-drive mode (0 = gap)")
    ax[4].plot(t, tr["actuator_fallback"] * 0.9, label="actuator fallback")
    ax[4].set_ylabel("modes")
    ax[4].set_xlabel("time [s]")
    for a in ax:
        a.grid(True, alpha=0.3)
        a.legend(loc="best", fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
