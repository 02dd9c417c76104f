"""`hil rehearse` end to end: output folder, metrics schema, cantools-decodable log."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from dbc.bus import socketcan_up
from hil.rehearse import RehearsalConfig, rehearse

REPO = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.slow

#: The documented metrics.json schema (docs/runtime.md): top-level and section keys.
SCHEMA = {
    "schema_version": None,
    "scenario": None,
    "controller": None,
    "timing": None,
    "bus": None,
    "control": {
        "time_to_contact_s",
        "impact_speed_rad_s",
        "post_contact_pp_torque_nm",
        "post_contact_pp_wheel_speed_rad_s",
        "t90_s",
        "max_jerk_m_s3",
    },
    "observer": {
        "position_rms_fraction_of_gap",
        "contact_delay_cycles",
        "size_error_fraction_after_contacts",
        "position_valid_fraction",
    },
    "loop_timing": {"timing_mode", "period_ms", "cycles", "overruns", "lag", "interval_jitter"},
    "plant": {"cycles", "replies", "reply_timeouts", "fallback_cycles", "controlled_cycles"},
    "frames": None,
    "ecu_cycles_logged": None,
}


def _run_cli(*args: str, cwd: Path = REPO) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH")) if p)
    return subprocess.run(
        [sys.executable, "-m", "hil.cli", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


def test_rehearse_writes_the_documented_folder(tmp_path: Path):
    out = tmp_path / "r"
    proc = _run_cli("rehearse", "--duration-s", "2", "--out", "r", cwd=tmp_path)  # relative
    assert proc.returncode == 0, proc.stderr
    assert "bus: " in proc.stdout  # it says which bus it picked
    for name in (
        "candump.log",
        "plant_trace.npz",
        "ecu_outputs.csv",
        "metrics.json",
        "plots.png",
        "ecu_summary.json",
        "plant_summary.json",
        "candump.json",
    ):
        assert (out / name).stat().st_size > 0, name
    metrics = json.loads((out / "metrics.json").read_text())
    for key, sub in SCHEMA.items():
        assert key in metrics, key
        if sub is not None:
            assert sub <= set(metrics[key]), (key, sub - set(metrics[key]))
    assert metrics["frames"]["SimTick"] == 201
    assert metrics["ecu_cycles_logged"] == 201
    assert metrics["control"]["time_to_contact_s"] > 0
    # the log decodes with cantools against the DBC
    with (out / "candump.log").open() as fh:
        dec = subprocess.run(
            [sys.executable, "-m", "cantools", "decode", str(REPO / "dbc" / "truck.dbc")],
            stdin=fh,
            capture_output=True,
            text=True,
            timeout=120,
            check=True,
        )
    for name in ("EEC1(", "ClutchTorqueRequest(", "BacklashEcuStatus(", "SimTick("):
        assert name in dec.stdout
    assert "Unknown frame id" not in dec.stdout


def test_oracle_rehearsal_reads_truth_only_on_the_bench(tmp_path: Path):
    result = rehearse(
        RehearsalConfig(out=tmp_path, controller="oracle", duration_s=1.5, plots=False),
        say=lambda _s: None,
    )
    assert result.ecu_summary is not None
    assert result.ecu_summary["decoder_counters"]["not_subscribed"] > 0  # SimTruthDriveline
    assert result.metrics["controller"] == "oracle"
    assert result.metrics["control"]["time_to_contact_s"] is not None


def test_compare_prints_observer_against_baseline(tmp_path: Path):
    proc = _run_cli("demo", "--duration-s", "1.6", "--no-plots", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    assert "observer" in proc.stdout and "baseline" in proc.stdout
    assert "impact speed" in proc.stdout
    assert (tmp_path / "comparison.json").exists()


@pytest.mark.vcan
@pytest.mark.skipif(
    not socketcan_up("vcan0"),
    reason="no SocketCAN vcan0 on this host: `modprobe vcan; ip link add dev vcan0 type vcan; "
    "ip link set up vcan0` (deploy/vcan0-setup.sh)",
)
def test_rehearse_on_vcan0(tmp_path: Path):
    """Lockstep on SocketCAN vcan0. Kept short: in the QEMU guest (software CPU) this test
    took 290 s at 1.5 s simulated, mostly process start-up."""
    result = rehearse(
        RehearsalConfig(
            out=tmp_path, interface="socketcan", channel="vcan0", duration_s=0.5, plots=False
        ),
        say=lambda _s: None,
    )
    assert result.metrics["ecu_cycles_logged"] == 51
    assert result.metrics["bus"].startswith("socketcan:vcan0")
