"""`ecu bench`: runs, prints the documented JSON keys (timing is not asserted here)."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import pytest

from ecu.cli import build_parser, main


@pytest.mark.slow
def test_bench_json_last_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--scenario", "tip_in_coast", "--repeat", "1", "--json"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert "median" in out[0]
    result = json.loads(out[-1])
    for key in ("steps", "median_us", "p99_us", "max_us", "target_median_us", "target_p99_us"):
        assert key in result
    assert result["steps"] >= 400
    assert result["median_us"] > 0.0


def test_parser_is_extensible_with_subcommands() -> None:
    parser = build_parser()
    args = parser.parse_args(["bench"])
    assert args.command == "bench"
    assert callable(args.func)


@pytest.mark.slow
def test_bench_times_the_ecu_of_a_given_config(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``--ecu-config``: the timed ECU (and the one that records the inputs) is built from
    that file: here with the model bank on, which the bundled calibration leaves off."""
    import ecu.commands.bench as bench_mod

    built: list[bool] = []
    original = bench_mod.measure

    def spy(scenario: str, repeat: int, params: object = None) -> dict[str, object]:
        built.append(params is not None and params.position_observer.model_bank)  # type: ignore[attr-defined]
        return original(scenario, repeat, params)

    monkeypatch.setattr(bench_mod, "measure", spy)
    config = tmp_path / "bank.toml"
    config.write_text("[position_observer]\nmodel_bank = true\n")
    assert (
        main(["bench", "--scenario", "tip_in_coast", "--repeat", "1", "--ecu-config", str(config)])
        == 0
    )
    assert built == [True]


def test_bench_with_a_broken_config_is_a_one_line_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = tmp_path / "bad.toml"
    config.write_text("[position_observer]\nmodel_bank = 3\n")
    code = main(["bench", "--ecu-config", str(config)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0
    assert len(err) == 1 and "model_bank must be true or false" in err[0]


@pytest.mark.parametrize("value", ["1.0", "2.0"])
def test_bench_with_a_gate_probability_outside_0_1_is_a_one_line_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], value: str
) -> None:
    config = tmp_path / "gate.toml"
    config.write_text(f"[guards]\ngate_probability = {value}\n")
    code = main(["bench", "--repeat", "1", "--ecu-config", str(config)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert err == [f"ecu: error: {config}: guards.gate_probability must be in (0, 1), got {value}"]


def test_bench_with_a_config_that_is_not_utf8_is_a_one_line_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = tmp_path / "bin.toml"
    config.write_bytes(b"\xff\xfe")
    code = main(["bench", "--repeat", "1", "--ecu-config", str(config)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert err == [
        f"ecu: error: {config}: not a UTF-8 text file (byte 0xff at offset 0); TOML files are UTF-8"
    ]


@pytest.mark.parametrize(
    ("scenario", "needle"),
    [
        ("nope", "--scenario: no bundled scenario named 'nope' and no such file"),
        ("{tmp}", "--scenario: {tmp}: cannot read: Is a directory"),
        (
            "{tmp}/bin.toml",
            "--scenario: {tmp}/bin.toml: not a UTF-8 text file (byte 0xff at offset 0)",
        ),
    ],
)
def test_bench_with_a_bad_scenario_is_a_one_line_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], scenario: str, needle: str
) -> None:
    """The scenario is the plant's: its errors (plant_sim.errors) end as one line too."""
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe")
    code = main(["bench", "--repeat", "1", "--scenario", scenario.format(tmp=tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and err[0].startswith(f"ecu: error: {needle.format(tmp=tmp_path)}")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["--duration-s", "nan"],
            "argument --duration-s: must be a finite number > 0 s, got 'nan'",
        ),
        (
            ["--duration-s", "inf"],
            "argument --duration-s: must be a finite number > 0 s, got 'inf'",
        ),
        (["--duration-s", "-1"], "argument --duration-s: must be a finite number > 0 s, got '-1'"),
        (["--duration-s", "soon"], "argument --duration-s: not a number: 'soon'"),
        (["--period-ms", "0"], "argument --period-ms: must be a finite number within 1-100 ms"),
        (["--period-ms", "1e-9"], "argument --period-ms: must be a finite number within 1-100 ms"),
        (["--period-ms", "1e300"], "argument --period-ms: must be a finite number within 1-100 ms"),
        (
            ["--reference-torque-nm", "0"],
            "argument --reference-torque-nm: must be a finite number within 100-64255 Nm",
        ),
        (["--reference-torque-nm", "-2400"], "argument --reference-torque-nm: must be a finite"),
        (
            ["--idle-exit-s", "-1"],
            "argument --idle-exit-s: must be a finite number > 0 s, got '-1'",
        ),
        (["--idle-exit-s", "0"], "argument --idle-exit-s: must be a finite number > 0 s, got '0'"),
        (
            ["--log-every-s", "-1"],
            "argument --log-every-s: must be a finite number >= 0 s, got '-1'",
        ),
        (
            ["--rt-priority", "-1"],
            "argument --rt-priority: must be a whole number within 0-99, got '-1'",
        ),
        (["--rt-priority", "100"], "argument --rt-priority: must be a whole number within 0-99"),
        (
            ["--reference-torque-nm", "1e12"],
            "argument --reference-torque-nm: must be a finite number within 100-64255 Nm, got "
            "'1e12' (J1939 SPN 544, the engine reference torque, spans 0-64255 Nm at 1 Nm/bit, "
            "and under 100 Nm is no truck engine's)",
        ),
        (
            ["--reference-torque-nm", "1e-6"],
            "argument --reference-torque-nm: must be a finite number within 100-64255 Nm, got "
            "'1e-6' (J1939 SPN 544",
        ),
        (["--reference-torque-nm", "64256"], "argument --reference-torque-nm: must be a finite"),
        (["--reference-torque-nm", "Nm"], "argument --reference-torque-nm: not a number: 'Nm'"),
    ],
)
def test_run_with_a_numeric_option_out_of_range_is_a_usage_error(
    capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    """Rejected by argparse before anything starts: exit 2, the error on one line after the
    usage (nan and inf were tracebacks, -1 s ran one cycle, --period-ms 0 meant 10 ms)."""
    with pytest.raises(SystemExit) as exit_:
        main(["run", "-i", "virtual", "-c", "x", *argv])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"ecu run: error: {message}")


@pytest.mark.parametrize("repeat", ["0", "-1", "two"])
def test_bench_with_a_repeat_below_1_is_a_usage_error(
    capsys: pytest.CaptureFixture[str], repeat: str
) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["bench", "--repeat", repeat])
    assert exit_.value.code == 2
    assert (
        capsys.readouterr()
        .err.strip()
        .splitlines()[-1]
        .startswith("ecu bench: error: argument --repeat: ")
    )


def test_run_with_more_cycles_than_can_be_counted_is_a_one_line_error(
    capsys: pytest.CaptureFixture[str],
) -> None:
    code = main(["run", "-i", "virtual", "-c", "x", "--duration-s", "1e308", "--period-ms", "1"])
    assert code == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        "ecu: error: --duration-s 1e+308 is more cycles than can be counted at 1 ms"
    ]


def test_run_log_every_0_means_never_and_a_short_duration_runs_one_cycle(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    summary = tmp_path / "summary.json"
    argv = ["run", "-i", "virtual", "-c", "x", "--duration-s", "0.001", "--log-every-s", "0"]
    assert main([*argv, "--summary", str(summary)]) == 0
    assert "stopped (end) after 1 cycles" in capsys.readouterr().err
    assert json.loads(summary.read_text())["cycles"] == 1


def _run_with_adaptation(path: Path, *more: str) -> list[str]:
    return [
        "run",
        "-i",
        "virtual",
        "-c",
        "x",
        "--duration-s",
        "0.02",
        "--adaptation",
        str(path),
        *more,
    ]


def _adaptation_lines(err: str) -> list[str]:
    return [line for line in err.splitlines() if "adaptation" in line]


def test_run_with_a_directory_as_adaptation_file_is_an_error_and_moves_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "adaptation"
    (folder / "inside.toml").parent.mkdir()
    (folder / "inside.toml").write_text("# kept\n")
    assert main(_run_with_adaptation(folder)) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        f"ecu: error: --adaptation {folder}: is a directory, not an adaptation file"
    ]
    assert (folder / "inside.toml").read_text() == "# kept\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adaptation"]


def test_run_with_an_adaptation_file_that_cannot_be_created_is_an_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "f").write_text("")
    path = tmp_path / "f" / "sub" / "adaptation.toml"
    assert main(_run_with_adaptation(path)) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        f"ecu: error: --adaptation {path}: cannot be created: {tmp_path / 'f'} is not a directory"
    ]


@pytest.mark.parametrize(
    ("content", "reason"),
    [
        (b"[size_observer]\ninitial_compliance_scale = 'x'\n", "must be a number, got 'x'"),
        (b"\xff\xfe", "not a UTF-8 text file (byte 0xff at offset 0); TOML files are UTF-8"),
        (
            b"[size_observer]\ninitial_compliance_scale = 1.1\n"
            b"stiffness_uncertainty_fraction = 1e30\n",
            "size_observer.stiffness_uncertainty_fraction must be within (0, 1]",
        ),
        (
            b"[engine_inertia]\ninitial_scale = 1.9\n",
            "engine_inertia.initial_scale must be within 0.7-1.4 x nominal",
        ),
    ],
)
def test_run_moves_each_broken_adaptation_file_aside_without_overwriting_one(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: bytes, reason: str
) -> None:
    """Two drives on a broken file: .bad, then .bad.1 (the first is kept), and the lines
    of a drive agree with each other: moved, started nominal, nothing written."""
    path = tmp_path / "adaptation.toml"
    for n, bad in enumerate(["adaptation.toml.bad", "adaptation.toml.bad.1"]):
        path.write_bytes(content + b"#" * n)
        assert main(_run_with_adaptation(path)) == 0
        lines = _adaptation_lines(capsys.readouterr().err)
        assert len(lines) == 2
        assert lines[0].startswith(f"ecu: adaptation: {path}: ") and reason in lines[0]
        assert lines[0].endswith(f"; moved to {bad}, starting from the nominal shafts and engine")
        assert lines[1].endswith(f"not learned this drive: nothing written to {path}")
        assert not path.exists()
    assert (tmp_path / "adaptation.toml.bad").read_bytes() == content
    assert (tmp_path / "adaptation.toml.bad.1").read_bytes() == content + b"#"


def test_run_with_a_failed_adaptation_store_names_the_values_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from ecu.core import Ecu

    monkeypatch.setattr(Ecu, "learned_compliance", lambda self: (1.1093, 0.003))
    monkeypatch.setattr(Ecu, "learned_engine_inertia", lambda self: (0.906, 0.004))
    path = tmp_path / "adaptation.toml"
    (tmp_path / "adaptation.toml.tmp").mkdir()  # the write goes there first
    assert main(_run_with_adaptation(path)) == 2
    lines = _adaptation_lines(capsys.readouterr().err)
    assert lines[-1] == (
        f"ecu: error: adaptation: cannot write {path}: Is a directory; not stored: "
        "compliance 1.1093 (std 0.010), engine inertia x 0.9060 (std 0.010)"
    )
    assert not path.exists()


@pytest.mark.parametrize(
    ("where", "message"),
    [
        ("dir", "{p}: is a directory, not a summary file"),
        ("under_a_file", "{p}: cannot be created: {f} is not a directory"),
        ("empty", ".: is a directory, not a summary file"),  # Path("") is "."
    ],
)
def test_run_with_a_summary_path_that_cannot_be_written_is_refused_at_start(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], where: str, message: str
) -> None:
    """Before the bus is opened (it was found only after the whole drive, and a parent
    that is a file said 'cannot write: File exists')."""
    f = tmp_path / "f"
    f.write_text("")
    path = {"dir": str(tmp_path), "under_a_file": str(f / "x.json"), "empty": ""}[where]
    argv = ["run", "-i", "virtual", "-c", "x", "--duration-s", "0.02", "--summary", path]
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert out == ""  # no ready line: nothing ran
    assert err.strip().splitlines() == ["ecu: error: --summary " + message.format(p=path, f=f)]


def test_run_with_a_summary_folder_that_is_not_writable_is_refused_at_start(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import os

    monkeypatch.setattr(os, "access", lambda path, mode: False)  # as root, all is writable
    path = tmp_path / "out" / "summary.json"
    argv = ["run", "-i", "virtual", "-c", "x", "--duration-s", "0.02", "--summary", str(path)]
    assert main(argv) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        f"ecu: error: --summary {path}: cannot be written: {tmp_path} is not writable"
    ]


def test_run_with_the_summary_on_the_adaptation_file_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "adaptation.toml"
    assert main(_run_with_adaptation(path, "--summary", str(path))) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        f"ecu: error: --summary {path}: is the --adaptation file; the summary would replace "
        "what the drive learned"
    ]


@pytest.mark.parametrize("option", ["--summary", "--adaptation"])
def test_run_with_an_output_on_the_calibration_file_is_refused(
    option: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """--summary overwrote the calibration at the stop; --adaptation moved it aside to
    .bad at the start (no adaptation file) and wrote the learned values in its place."""
    calibration = tmp_path / "truck.toml"
    calibration.write_text("[driveline]\nvehicle_mass_kg = 18000.0\n")
    argv = ["run", "-i", "virtual", "-c", "x", "--duration-s", "0.01"]
    assert main([*argv, "--ecu-config", str(calibration), option, str(calibration)]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        f"ecu: error: {option} {calibration}: is the --ecu-config file; the run would "
        "replace the calibration"
    ]
    assert calibration.read_text() == "[driveline]\nvehicle_mass_kg = 18000.0\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["truck.toml"]


def test_a_summary_that_fails_at_the_end_is_still_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The end-of-run fallback (the path checked out at start, then failed)."""
    path = tmp_path / "summary.json"

    def refuse(self: Path, *args: object, **kwargs: object) -> int:
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(Path, "write_text", refuse)
    argv = ["run", "-i", "virtual", "-c", "x", "--duration-s", "0.02", "--summary", str(path)]
    assert main(argv) == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert errors == [f"ecu: error: --summary {path}: cannot write: Permission denied"]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["--timing", "lockstep", "--duration-s", "0.5"],
            "--duration-s is for --timing realtime: lockstep ends on the plant's EndOfRun "
            "(its scenario's duration; --idle-exit-s S stops it after S s without a SimTick)",
        ),
        (
            ["--idle-exit-s", "5"],
            "--idle-exit-s is for --timing lockstep (a real-time ECU has no SimTick to wait "
            "for; --duration-s stops it)",
        ),
        (
            ["--timing", "realtime", "--keep-running", "--duration-s", "0.02"],
            "--keep-running is for --timing lockstep (a real-time ECU has no SimTick to wait "
            "for; --duration-s stops it)",
        ),
    ],
)
def test_run_with_an_option_of_the_other_timing_is_refused(
    capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    """Each was ignored without a word (lockstep with --duration-s 0.5 ran on to EndOfRun)."""
    assert main(["run", "-i", "virtual", "-c", "x", *argv]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.strip().splitlines() == [f"ecu: error: {message}"]


@pytest.mark.parametrize("torque_nm", [100.0, 2400.0, 64255.0])
def test_run_takes_a_reference_torque_within_spn_544(
    torque_nm: float, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["run", "-i", "virtual", "-c", "x", "--duration-s", "0.01"]
    assert main([*argv, "--reference-torque-nm", f"{torque_nm:g}"]) == 0


@pytest.mark.parametrize("torque_nm", [1e-6, 99.0, 1e12, math.nan])
def test_a_shell_with_a_reference_torque_outside_spn_544_is_a_config_error(
    torque_nm: float,
) -> None:
    """Not only the command line: a programmatic shell is refused the same way."""
    from ecu.errors import ConfigError
    from ecu.run_command import build_shell

    with pytest.raises(ConfigError, match=r"^reference torque must be within 100-64255 Nm "):
        build_shell(None, "observer", reference_torque_nm=torque_nm)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "[baseline]\nslow_start_nm = 1e6\n",
            "baseline.slow_start_nm must not exceed driveline.max_clutch_torque_nm (3600, the "
            "fully engaged clutch), got 1e+06",
        ),
        (
            "[driveline]\nclutch_dead_time_s = 100.0\n",
            "driveline.clutch_dead_time_s must be within 0-1 s (a clutch actuator answers in "
            "tens of ms; a second is many whole crossings), got 100.0",
        ),
    ],
)
def test_run_with_a_calibration_value_without_meaning_is_one_line_before_the_bus(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, message: str
) -> None:
    config = tmp_path / "ecu.toml"
    config.write_text(text)
    argv = ["run", "-i", "virtual", "-c", "x", "--duration-s", "0.02"]
    assert main([*argv, "--ecu-config", str(config)]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.strip().splitlines() == [f"ecu: error: {config}: {message}"]


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("1_0", "must be a 64-bit NAME in hex"),
        (" 5", "must be a 64-bit NAME in hex"),
        ("+0x5a", "must be a 64-bit NAME in hex"),
        ("0x", "must be a 64-bit NAME in hex"),
        ("0x" + "1" * 17, "must be a 64-bit NAME in hex"),
        ("0x1000000000000", "bit 48 is reserved"),
        ("0x8000000000000000", "bit 63 (arbitrary address capable) must be 0"),
    ],
)
def test_a_j1939_name_is_hex_digits_of_a_name_this_ecu_can_claim(
    value: str, message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as stop:
        main(["run", "-i", "virtual", "-c", "x", "--j1939-name", value])
    assert stop.value.code == 2
    assert message in capsys.readouterr().err.strip().splitlines()[-1]


def test_a_j1939_name_in_hex_is_taken() -> None:
    from ecu.run_command import j1939_name

    assert j1939_name("0x1000FF000000005A").value == 0x1000FF000000005A
    assert j1939_name("5a").identity_number == 0x5A


def test_run_names_the_keys_a_calibration_file_leaves_at_the_bundled_truck(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A vehicle's calibration that omits a key runs on the bundled 40 t truck's value for
    it: the ECU says so at start, once, and a complete copy starts without the line."""
    from importlib import resources

    bundled = (resources.files("ecu") / "data" / "ecu_default.toml").read_text()
    full = tmp_path / "full.toml"
    full.write_text(bundled.replace("vehicle_mass_kg = 40000.0", "vehicle_mass_kg = 18000.0"))
    partial = tmp_path / "partial.toml"
    partial.write_text("[driveline]\nvehicle_mass_kg = 18000.0\n")
    argv = ["run", "-i", "virtual", "-c", "x", "--duration-s", "0.01", "--ecu-config"]

    assert main([*argv, str(full)]) == 0
    assert "calibration" not in capsys.readouterr().err
    assert main([*argv, str(partial)]) == 0
    lines = [x for x in capsys.readouterr().err.splitlines() if "calibration" in x]
    assert len(lines) == 1
    assert lines[0].startswith(f"ecu: calibration: {partial} leaves ")
    assert "keys at the bundled 40 t truck's values: baseline." in lines[0]
    assert lines[0].endswith(" more") and "vehicle_mass_kg" not in lines[0]


def test_complete_calibration_refuses_a_file_that_leaves_keys_at_the_bundled_truck(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The vehicle unit's --complete-calibration: a file that leaves a key out stops the ECU
    at start with one line naming the keys, before the bus is opened and before the
    adaptation file is looked at; a complete copy runs; the flag without --ecu-config (the
    bundled bench truck) is refused too."""
    from importlib import resources

    import can

    bundled = (resources.files("ecu") / "data" / "ecu_default.toml").read_text()
    partial = tmp_path / "partial.toml"
    partial.write_text(bundled.replace("final_drive_ratio = 3.08\n", ""))
    full = tmp_path / "full.toml"
    full.write_text(bundled)
    adaptation = tmp_path / "adaptation.toml"
    adaptation.write_text("not toml")  # a broken one is moved aside at a start
    channel = f"ecu-cli-complete-{os.getpid()}"
    argv = ["run", "-i", "virtual", "-c", channel, "--duration-s", "0.01"]
    argv += ["--complete-calibration", "--adaptation", str(adaptation)]

    with can.Bus(interface="virtual", channel=channel) as listener:
        assert main([*argv, "--ecu-config", str(partial)]) == 2
        assert listener.recv(0.2) is None  # not even an address claim
    assert capsys.readouterr().err == (
        f"ecu: error: {partial}: leaves 1 keys at the bundled 40 t truck's values "
        "(driveline.final_drive_ratio); --complete-calibration takes only a calibration "
        "that sets every key (start from a copy of ecu/data/ecu_default.toml)\n"
    )
    assert adaptation.read_text() == "not toml"
    assert main([*argv, "--ecu-config", str(full)]) == 0
    err = capsys.readouterr().err
    assert "ecu: calibration:" not in err and "error" not in err
    assert main(argv) == 2
    assert capsys.readouterr().err == (
        "ecu: error: --complete-calibration needs --ecu-config: the bundled calibration is "
        "the 40 t bench truck's, not a vehicle's\n"
    )


def test_the_keys_left_out_are_every_bundled_key_the_file_does_not_set(tmp_path: Path) -> None:
    from importlib import resources

    from ecu.params import load_calibration

    bundled = (resources.files("ecu") / "data" / "ecu_default.toml").read_text()
    path = tmp_path / "c.toml"
    path.write_text(bundled.replace("final_drive_ratio = 3.08\n", ""))
    assert load_calibration(path)[1] == ("driveline.final_drive_ratio",)
    path.write_text('[ecu]\ncontroller = "baseline"\n')
    left = load_calibration(path)[1]
    assert "ecu.controller" not in left and {"ecu.period_s", "driveline.gear_ratios"} <= set(left)


def test_the_run_summary_gives_the_process_peak_resident_set(tmp_path: Path) -> None:
    """A gateway PC's operator reads the ECU's memory from its summary: the peak resident
    set in MiB, at least what the process holds now (numpy alone is tens of MiB)."""
    summary = tmp_path / "summary.json"
    argv = ["run", "-i", "virtual", "-c", "x", "--duration-s", "0.02", "--summary", str(summary)]
    assert main(argv) == 0
    with open("/proc/self/statm") as f:
        now_mib = int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    peak = json.loads(summary.read_text())["max_rss_mib"]
    assert isinstance(peak, float) and now_mib - 1.0 <= peak < 4096


def test_a_lockstep_run_whose_plant_dies_ends_in_an_error_and_keeps_its_files(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Ticks, then silence with no EndOfRun (the plant killed mid-run), and --idle-exit-s
    stops the ECU: one error line naming the cycle and exit 2, the summary written with
    stopped_by "plant silent". It said "stopped (end)" and exited 0, as after a whole run."""
    import threading
    import time

    import can

    from dbc.codec import create_sim_tick

    channel = f"ecu-cli-dead-plant-{os.getpid()}"
    summary = tmp_path / "ecu.json"
    done = threading.Event()

    def plant() -> None:  # a plant that ticks until answered twice, then dies
        with can.Bus(interface="virtual", channel=channel) as bus:
            cycle, answers, deadline = 0, 0, time.monotonic() + 60.0
            while answers < 4 and time.monotonic() < deadline and not done.is_set():
                bus.send(create_sim_tick(cycle=cycle))
                while bus.recv(0.05) is not None:
                    answers += 1  # the request and the status frame
                    if answers % 2 == 0:
                        cycle += 1

    sender = threading.Thread(target=plant, daemon=True)
    sender.start()
    argv = ["run", "--timing", "lockstep", "-i", "virtual", "-c", channel]
    argv += ["--idle-exit-s", "0.5", "--no-address-claim", "--summary", str(summary)]
    try:
        code = main(argv)
    finally:
        done.set()
        sender.join(10.0)
    err = capsys.readouterr().err.splitlines()
    assert code == 2
    assert err[-1].startswith("ecu: error: the plant stopped ticking after cycle ")
    assert err[-1].endswith(" without its EndOfRun (no SimTick for 0.5 s): the run did not finish")
    assert json.loads(summary.read_text())["stopped_by"] == "plant silent"


def test_a_calibration_from_a_pipe_is_read_once(capsys: pytest.CaptureFixture[str]) -> None:
    """``--ecu-config <(...)``: the shell hands over a pipe, /dev/fd/N. It was read again
    for the keys the file leaves, found empty, and every bundled key was named as left."""
    from importlib import resources

    bundled = (resources.files("ecu") / "data" / "ecu_default.toml").read_text()
    read, write = os.pipe()
    try:
        os.write(write, bundled.replace("final_drive_ratio = 3.08\n", "").encode())
        os.close(write)
        argv = ["run", "-i", "virtual", "-c", "x", "--duration-s", "0.01"]
        assert main([*argv, "--ecu-config", f"/dev/fd/{read}"]) == 0
    finally:
        os.close(read)
    lines = [x for x in capsys.readouterr().err.splitlines() if "calibration" in x]
    assert lines == [
        f"ecu: calibration: /dev/fd/{read} leaves 1 keys at the bundled 40 t truck's values: "
        "driveline.final_drive_ratio"
    ]


def test_a_device_as_a_calibration_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    """/dev/zero was read until memory ran out: a MemoryError traceback."""
    argv = ["run", "-i", "virtual", "-c", "x", "--duration-s", "0.01"]
    assert main([*argv, "--ecu-config", "/dev/zero"]) == 2
    assert capsys.readouterr().err == (
        "ecu: error: /dev/zero: more than 1 MiB: not a TOML file (a device, a log?)\n"
    )
