"""Replay: the golden log through the ECU offline, bit for bit; a change is caught."""

from __future__ import annotations

import re
from importlib import resources
from pathlib import Path

import can
import pytest

from ecu.params import load_params
from hil.replay import replay_log, replay_messages, sidecar

GOLDEN = Path(__file__).with_name("golden") / "tip_in_coast_observer.log"
SIM_TICK_ID = 0x0CFFF2F0
REGENERATE = "python -m hil.cli replay tests/hil/golden/tip_in_coast_observer.log --regenerate"


def test_golden_log_replays_bit_exact():
    meta = sidecar(GOLDEN)
    report = replay_log(GOLDEN, controller=meta["controller"])
    assert report.cycles == round(meta["duration_s"] / 0.01) + 1
    assert report.ok, (
        f"{report.summary()}\n\nIf this behaviour change is intended, regenerate the golden "
        f"log with `{REGENERATE}` and commit it with the change."
    )


def test_replay_catches_a_changed_calibration(tmp_path: Path):
    """The bundled calibration with only the high gears' tip-in crossing torque doubled (the
    golden log is a gear 10 tip-in: there the crossing asks for that torque, not the P
    law's, so the crossing gain would change nothing): the diff bites."""
    text = (resources.files("ecu") / "data" / "ecu_default.toml").read_text(encoding="utf-8")
    changed, n = re.subn(
        r"^high_gear_crossing_torque_nm = (.*)$",
        lambda m: f"high_gear_crossing_torque_nm = {float(m.group(1).split('#')[0]) * 2.0}",
        text,
        flags=re.MULTILINE,
    )
    assert n == 1
    toml = tmp_path / "ecu.toml"
    toml.write_text(changed)
    assert load_params(toml).observer_controller.high_gear_crossing_torque_nm == pytest.approx(
        2.0 * load_params().observer_controller.high_gear_crossing_torque_nm
    )
    report = replay_log(GOLDEN, ecu_config=toml, controller="observer")
    assert not report.ok
    assert any(m.message == "ClutchTorqueRequest" for m in report.mismatches)
    assert "ClutchTorqueReq_Nm" in report.summary()


def test_missing_ecu_frames_are_reported():
    messages = list(can.CanutilsLogReader(str(GOLDEN)))
    request_id = 0x0CEF035A
    trimmed = [m for m in messages if (m.arbitration_id & 0x03FFFFFF) != (request_id & 0x03FFFFFF)]
    report = replay_messages(trimmed, controller="observer")
    assert not report.ok


def test_replay_refuses_a_real_time_log(tmp_path: Path, capsys):
    from hil.cli import main

    log = tmp_path / "candump.log"
    log.write_bytes(GOLDEN.read_bytes())
    log.with_suffix(".json").write_text('{"timing": "realtime", "controller": "observer"}')
    assert main(["replay", str(log)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hil: error: ") and "only lockstep" in err and err.count("\n") == 1


def test_logs_from_before_the_lockstep_bit_read_as_lockstep() -> None:
    from ecu.shell import parse_sim_tick

    ticks = [parse_sim_tick(m) for m in can.CanutilsLogReader(str(GOLDEN))]
    ticks = [t for t in ticks if t is not None]
    assert ticks and all(t.lockstep for t in ticks)  # the bit was sent as 1, unused


def test_replay_refuses_a_real_time_log_by_its_ticks_without_a_sidecar(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from hil.cli import main

    log = tmp_path / "realtime.log"  # no sidecar: the ticks alone tell
    lines = []
    for line in GOLDEN.read_text().splitlines():
        stamp, iface, frame, *direction = line.split()
        ident, data = frame.split("#")
        if int(ident, 16) == SIM_TICK_ID:
            raw = bytearray.fromhex(data)
            raw[4] &= ~0x08  # SimTickLockstep (bit 35) = 0: a real-time plant's tick
            data = raw.hex().upper()
        lines.append(" ".join([stamp, iface, f"{ident}#{data}", *direction]))
    log.write_text("\n".join(lines) + "\n")
    assert main(["replay", str(log)]) == 2
    assert capsys.readouterr().err == (
        f"hil: error: {log}: recorded in real-time timing (its SimTicks say so): only "
        "lockstep logs tie every ECU frame to a SimTick (record with --timing lockstep; "
        "`hil rerun` re-runs any log)\n"
    )


@pytest.mark.slow
def test_fresh_rehearsal_replays_without_difference(tmp_path: Path):
    from hil.rehearse import RehearsalConfig, rehearse

    rehearse(
        RehearsalConfig(out=tmp_path, controller="baseline", duration_s=1.5, plots=False),
        say=lambda _s: None,
    )
    assert sidecar(tmp_path / "candump.log")["controller"] == "baseline"
    report = replay_log(tmp_path / "candump.log", controller="baseline")
    assert report.ok, report.summary()


@pytest.mark.parametrize("keep_fraction", [0.5, 0.0])
def test_a_truncated_log_is_a_difference_and_exits_1(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], keep_fraction: float
) -> None:
    """The golden log cut off right after a SimTick (0.5), and cut before the first one
    (0.0): the replayed ECU's frames for that tick are not in the log, or nothing
    replays at all. Neither shows the ECU behaved the same: exit 1, and the last line
    says why."""
    from hil.cli import main

    lines = GOLDEN.read_text().splitlines(keepends=True)
    ticks = [i for i, line in enumerate(lines) if f" {SIM_TICK_ID:08X}#" in line]
    cut = ticks[int(keep_fraction * len(ticks))] + 1 if keep_fraction else ticks[0]
    log = tmp_path / "candump.log"
    log.write_text("".join(lines[:cut]))
    log.with_suffix(".json").write_text(GOLDEN.with_suffix(".json").read_text())
    assert main(["replay", str(log)]) == 1
    verdict = capsys.readouterr().out.splitlines()[-1]
    assert verdict.startswith("differences: ")
    assert ("2 frames the replayed ECU sent are missing in the log" in verdict) == (
        keep_fraction > 0
    )
    assert ("no cycle replayed" in verdict) == (keep_fraction == 0)


def test_the_golden_log_says_no_differences_and_exits_0(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from hil.cli import main

    assert main(["replay", str(GOLDEN)]) == 0
    assert capsys.readouterr().out.splitlines()[-1].startswith("no differences")


@pytest.mark.parametrize(
    ("log_text", "sidecar_text", "message"),
    [
        ("GOLDEN+garbage", None, r"bad\.log line \d+: not a candump -L frame line"),
        ("GOLDEN", "{not json", r"bad\.json: the log's sidecar is not readable JSON"),
        ("GOLDEN", "[1, 2]", r"bad\.json: the log's sidecar must be a JSON object"),
        # a calibration the sidecar names: the line named the file alone, which the
        # command line never mentioned
        (
            "GOLDEN",
            '{"ecu_config": "gone/ecu.toml"}',
            r"bad\.json: ecu_config 'gone/ecu\.toml': gone/ecu\.toml: cannot read: No such file",
        ),
    ],
)
def test_a_malformed_log_or_sidecar_is_one_error_line(
    tmp_path: Path, capsys, log_text: str, sidecar_text: str | None, message: str
):
    from hil.cli import main

    log = tmp_path / "bad.log"
    text = GOLDEN.read_text()
    log.write_text(text + "garbage\n" if log_text == "GOLDEN+garbage" else text)
    if sidecar_text is not None:
        (tmp_path / "bad.json").write_text(sidecar_text)
    assert main(["replay", str(log)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("hil: error: "), err
    assert re.search(message, err), err


@pytest.mark.slow
def test_regenerate_records_the_run_its_sidecar_describes(tmp_path: Path):
    """A rehearsal with its own ECU calibration and truck: regenerated from its sidecar,
    the log is the same run again (byte for byte here: lockstep), and it replays clean."""
    from hil.cli import main
    from hil.rehearse import RehearsalConfig, rehearse

    toml = tmp_path / "ecu_3000.toml"
    default = resources.files("ecu") / "data" / "ecu_default.toml"
    text = default.read_text()
    assert "max_clutch_torque_nm = 3600.0" in text
    toml.write_text(text.replace("max_clutch_torque_nm = 3600.0", "max_clutch_torque_nm = 3000.0"))
    out = tmp_path / "run"
    rehearse(
        RehearsalConfig(out=out, ecu_config=toml, truck="light_15t", duration_s=1.5, plots=False),
        say=lambda _s: None,
    )
    log = out / "candump.log"
    meta = sidecar(log)
    assert meta["truck"] == "light_15t" and meta["ecu_config"] == str(toml)
    recorded = [(m.arbitration_id, bytes(m.data)) for m in can.CanutilsLogReader(str(log))]
    assert main(["replay", str(log), "--regenerate"]) == 0
    again = [(m.arbitration_id, bytes(m.data)) for m in can.CanutilsLogReader(str(log))]
    assert again == recorded


@pytest.mark.parametrize(
    ("sidecar_text", "argv", "message"),
    [
        ('{"timing": "realtime"}', [], "timing realtime: only a lockstep log can be regenerated"),
        ('{"scenario": 5}', [], "scenario must be a scenario name or TOML path, got 5"),
        ('{"seed": -1}', [], "seed must be a whole number >= 0 or null, got -1"),
        ('{"ecu_config": 5}', [], "ecu_config must be an ECU TOML path or null, got 5"),
        ("{}", ["--controller", "baseline"], "--regenerate re-records the run the log's"),
    ],
)
def test_regenerate_refuses_before_it_touches_the_log(
    tmp_path: Path, capsys, sidecar_text: str, argv: list[str], message: str
):
    from hil.cli import main

    log = tmp_path / "a.log"
    log.write_bytes(GOLDEN.read_bytes())
    (tmp_path / "a.json").write_text(sidecar_text)
    assert main(["replay", str(log), "--regenerate", *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err
    assert log.read_bytes() == GOLDEN.read_bytes()


def test_a_sidecar_with_an_unknown_key_or_empty_is_refused(tmp_path: Path, capsys):
    from hil.cli import main

    log = tmp_path / "a.log"
    log.write_bytes(GOLDEN.read_bytes())
    (tmp_path / "a.json").write_text('{"scenario": "tip_in_coast", "controler": "baseline"}')
    assert main(["replay", str(log), "--regenerate"]) == 2
    assert "unknown key 'controler'" in capsys.readouterr().err
    (tmp_path / "a.json").write_text("{}")
    assert main(["replay", str(log), "--regenerate"]) == 2
    assert "a.json: empty, it describes no run to regenerate" in capsys.readouterr().err
    assert log.read_bytes() == GOLDEN.read_bytes()


@pytest.mark.slow
def test_regenerating_a_rehearsals_own_log_replaces_the_whole_run(tmp_path: Path):
    """OUT/candump.log beside its metrics and trace: regenerate re-runs the rehearsal into
    OUT, so metrics.json and the trace are the new run's too, not the old one's."""
    import json as json_

    from hil.cli import main
    from hil.rehearse import RehearsalConfig, rehearse

    out = tmp_path / "run"
    rehearse(RehearsalConfig(out=out, duration_s=1.0, plots=False), say=lambda _s: None)
    side = json_.loads((out / "candump.json").read_text())
    (out / "candump.json").write_text(json_.dumps({**side, "duration_s": 0.5}))
    assert main(["replay", str(out / "candump.log"), "--regenerate"]) == 0
    metrics = json_.loads((out / "metrics.json").read_text())
    assert metrics["ecu_cycles_logged"] == 51  # 0.5 s: cycles 0-50, not the 1 s run's 101
    assert not (out / "incomplete").exists()


def test_regenerating_a_rehearsals_own_log_keeps_its_plots(tmp_path: Path):
    """A rehearsal with plots.png, regenerated in place: the new run's plots replace the
    old ones (the old run's were removed with its other files, and none were drawn)."""
    from hil.cli import main
    from hil.rehearse import RehearsalConfig, rehearse

    out = tmp_path / "run"
    rehearse(RehearsalConfig(out=out, duration_s=0.5), say=lambda _s: None)
    (out / "plots.png").write_bytes(b"the old run's")
    assert main(["replay", str(out / "candump.log"), "--regenerate"]) == 0
    assert (out / "plots.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
