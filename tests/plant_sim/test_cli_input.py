"""Bad `plant-sim` input ends in one clear line and exit status 2, before any work is lost.

Argument errors are argparse's (``plant-sim <command>: error: argument --x: ...``), file
and path errors ours (``plant-sim: error: ...``); output paths are checked before the
run, and a write that still fails keeps the printed summary.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from plant_sim.cli import main

NODE = ["node", "-i", "virtual", "-c", "plant-sim-cli-input", "--timing", "realtime"]


def _error(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """Run the CLI, expect exit status 2, return its one error line."""
    try:
        status = main(argv)
    except SystemExit as exc:  # argparse
        status = int(exc.code or 0)
    assert status == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err, "no error line"
    assert "Traceback" not in "\n".join(err)
    return err[-1]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["run", "--seed", "-1"], "argument --seed: must be a whole number >= 0 (numpy seeds"),
        (["bench", "--runs", "0"], "argument --runs: must be a whole number >= 1, got '0'"),
        (["bench", "--runs", "-3"], "argument --runs: must be a whole number >= 1, got '-3'"),
        ([*NODE, "--seed", "-1"], "argument --seed: must be a whole number >= 0"),
        ([*NODE, "--duration-s", "-1"], "argument --duration-s: must be a finite number of"),
        ([*NODE, "--duration-s", "nan"], "argument --duration-s: must be a finite number of"),
        ([*NODE, "--duration-s", "inf"], "argument --duration-s: must be a finite number of"),
        ([*NODE, "--duration-s", "1e9"], "argument --duration-s: must be <= 3600 s (the trace"),
        (
            [*NODE, "--duration-s", "0.001"],
            "argument --duration-s: must be >= 0.01 s (one 10 ms ECU cycle; a shorter run",
        ),
        ([*NODE, "--drop", "1.5"], "argument --drop: must be a probability in [0, 1], got '1.5'"),
        ([*NODE, "--drop", "-0.5"], "argument --drop: must be a probability in [0, 1]"),
        ([*NODE, "--corrupt", "nan"], "argument --corrupt: must be a probability in [0, 1]"),
        (
            [*NODE, "--delay", "0.5", "--delay-cycles", "-3"],
            "argument --delay-cycles: must be a whole number >= 1, got '-3'",
        ),
        (
            [*NODE, "--fault-start-s", "5", "--fault-end-s", "1", "--drop", "0.5"],
            "plant-sim: error: --fault-end-s 1 must be after --fault-start-s 5",
        ),
        ([*NODE, "--fault-start-s", "-1"], "argument --fault-start-s: must be a time in seconds"),
        ([*NODE, "--start-timeout-s", "-1"], "argument --start-timeout-s: must be a finite"),
        ([*NODE, "--start-timeout-s", "nan"], "argument --start-timeout-s: must be a finite"),
        ([*NODE, "--reply-timeout-s", "0"], "argument --reply-timeout-s: must be a finite"),
        ([*NODE, "--rt-priority", "100"], "argument --rt-priority: must be a whole number within"),
        ([*NODE, "--rt-priority", "-100"], "argument --rt-priority: must be a whole number within"),
        ([*NODE, "--rt-priority", "x"], "argument --rt-priority: not a whole number: 'x'"),
        ([*NODE, "--fault-seed", "-1"], "argument --fault-seed: must be a whole number >= 0"),
        ([*NODE, "--trace", "tr.txt"], "argument --trace: must end in .npz or .csv (the suffix"),
        ([*NODE, "--trace", "tr"], "argument --trace: must end in .npz or .csv"),
    ],
)
def test_bad_arguments_are_one_line(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert message in _error(argv, capsys)


@pytest.mark.parametrize("command", ["run", "bench"])
@pytest.mark.parametrize("option", ["--truck", "--scenario"])
def test_a_file_that_is_not_utf8_is_one_line(
    command: str, option: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "bin.toml"
    path.write_bytes(b"\xff\xfe")
    extra = ["--no-plot", "--out", str(tmp_path / "o")] if command == "run" else []
    line = _error([command, option, str(path), *extra], capsys)
    assert line == f"plant-sim: error: {path}: not a UTF-8 text file (byte 0xff at offset 0); " + (
        "TOML files are UTF-8"
    )


def test_a_negative_seed_in_a_scenario_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "s.toml"
    path.write_text("duration_s = 0.1\nseed = -1\ndemand_nm = [[0.0, 100.0]]\n")
    for argv in (["run", "--no-plot", "--out", str(tmp_path / "o")], ["bench", "--runs", "1"]):
        line = _error([*argv, "--scenario", str(path)], capsys)
        assert line.startswith(f"plant-sim: error: {path}: seed must be >= 0")


@pytest.mark.parametrize(
    "argv", [["run", "--no-plot", "--out", "OUT"], ["bench", "--runs", "1"], [*NODE]]
)
def test_a_scenario_shorter_than_one_ecu_cycle_is_one_line(
    argv: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "F.toml"
    path.write_text(
        "duration_s = 1e-9\ngear = 10\ninitial_speed_kmh = 30.0\ndemand_nm = [[0.0, -150.0]]\n"
    )
    argv = [str(tmp_path / "o") if a == "OUT" else a for a in argv]
    line = _error([*argv, "--scenario", str(path)], capsys)
    assert line == (
        f"plant-sim: error: {path}: duration_s must be >= 0.01 s (one 10 ms ECU cycle; a "
        "shorter run has nothing to control or measure), got 1e-09"
    )
    assert not (tmp_path / "o" / "trace.npz").exists()


def test_a_huge_initial_speed_names_the_file_and_key_not_the_clutch(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "fast.toml"
    path.write_text("duration_s = 1.0\ninitial_speed_kmh = 1e6\ndemand_nm = [[0.0, -150.0]]\n")
    line = _error(["run", "--no-plot", "--no-trace", "--scenario", str(path)], capsys)
    assert line == (
        f"plant-sim: error: {path}: initial_speed_kmh must be <= 200 (heavy trucks are "
        "governed to 90 km/h), got 1e+06"
    )


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "[propshaft]\nstiffness_nm_per_rad = 3e150\n",
            "propshaft.stiffness_nm_per_rad must be within [0.3, 3e+11] (1e-6 to 1e6 times the "
            "built-in truck's 300000; beyond it the plant's arithmetic overflows), got 3e+150",
        ),
        (
            "[gearbox]\noutput_inertia_kgm2 = 6e-100\n",
            "gearbox.output_inertia_kgm2 must be within [6e-07, 600000] (1e-6 to 1e6 times the "
            "built-in truck's 0.6; beyond it the plant's arithmetic overflows), got 6e-100",
        ),
        # these passed every check and failed mid-run: a traceback from the sensors (NaN)
        (
            "[engine]\ninertia_kgm2 = 1e308\n",
            "engine.inertia_kgm2 must be within [3.8e-06, 3.8e+06] (1e-6 to 1e6 times the "
            "built-in truck's 3.8; beyond it the plant's arithmetic overflows), got 1e+308",
        ),
        (
            "[driveshafts]\nstiffness_nm_per_rad = 1e-308\n",
            "driveshafts.stiffness_nm_per_rad must be within [0.182, 1.82e+11] (1e-6 to 1e6 "
            "times the built-in truck's 182000; beyond it the plant's arithmetic overflows), "
            "got 1e-308",
        ),
        # an OverflowError building the plant, and one in the truck's own check
        (
            "[final_drive]\nratio = 1e308\n",
            "final_drive.ratio must be within [3.08e-06, 3.08e+06] (1e-6 to 1e6 times the "
            "built-in truck's 3.08; beyond it the plant's arithmetic overflows), got 1e+308",
        ),
        (
            "[clutch]\nactuator_dead_time_s = 1e308\n",
            "clutch.actuator_dead_time_s must be within [1e-08, 10000] (1e-6 to 1e6 times the "
            "built-in truck's 0.01; beyond it the plant's arithmetic overflows), got 1e+308",
        ),
        # a 7 TiB allocation for the pulse-timing window
        (
            "[sensors]\nsample_period_s = 1e9\n",
            "sensors.sample_period_s must be within [1e-08, 10000] (1e-6 to 1e6 times the "
            "built-in truck's 0.01; beyond it the plant's arithmetic overflows), got 1000000000.0",
        ),
        (
            "[gearbox]\nratios = [16.41, 1e300]\n",
            "gearbox.ratios values must be within [8.1e-07, 1.641e+07] (1e-6 to 1e6 times the "
            "built-in truck's; beyond it the plant's arithmetic overflows), got 1e+300",
        ),
    ],
)
@pytest.mark.parametrize("argv", [["run", "--no-plot", "--no-trace"], [*NODE]])
def test_a_truck_number_far_outside_a_trucks_range_is_one_line_before_the_run(
    text: str, message: str, argv: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "absurd.toml"
    path.write_text(text)
    assert main([*argv, "--truck", str(path)]) == 2
    out, err = capsys.readouterr()
    assert err == f"plant-sim: error: {path}: {message}\n"
    assert out == ""  # refused when the truck is loaded: no run, no "plant: ready"


@pytest.mark.parametrize(
    "change",
    [
        {"propshaft": {"stiffness_nm_per_rad": 3e150, "damping_nms_per_rad": 300.0}},
        {"gearbox": {"output_inertia_kgm2": 6e-100}},
    ],
)
def test_a_truck_built_in_code_whose_flow_overflows_is_one_line_when_built(
    change: dict[str, dict[str, float]],
) -> None:
    """A truck made in code (a Monte Carlo draw, a test) skips the file's span: the flow
    check still refuses it when the plant is built, before a NaN step."""
    from dataclasses import replace

    from plant_sim.errors import ConfigError
    from plant_sim.params import TruckParams
    from plant_sim.scenario import load_scenario

    base = TruckParams()
    ((section, fields),) = change.items()
    truck = replace(base, name="absurd", **{section: replace(getattr(base, section), **fields)})
    with pytest.raises(ConfigError) as info:
        load_scenario("tip_in_coast").build_plant(truck)
    assert str(info.value) == (
        "truck 'absurd' in gear 10: the driveline's flow over dt_s = 0.001 s overflows (not "
        "finite): a stiffness, damping or inertia many orders of magnitude outside a truck's "
        "range"
    )


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "[simulation]\ndt_s = 0.004\n[clutch]\nactuator_dead_time_s = 0.008\n"
            "[sensors]\nsample_period_s = 0.008\n",
            "simulation.dt_s = 0.004 s must divide the node's 0.01 s cycle into whole plant steps",
        ),
        (
            "[sensors]\nsample_period_s = 0.02\n",
            "sensors.sample_period_s = 0.02 s must be the node's 0.01 s cycle: the node samples "
            "its pulse-timing sensors once a cycle",
        ),
    ],
)
def test_a_truck_the_node_cannot_clock_is_one_line_before_the_bus(
    text: str, message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "other_hw.toml"
    path.write_text(text)
    assert main([*NODE, "--truck", str(path)]) == 2
    out, err = capsys.readouterr()
    assert err == f"plant-sim: error: truck 'other_hw': {message}\n"
    assert out == ""


def test_a_truck_with_instantaneous_sensors_may_sample_at_another_period(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "inst.toml"
    path.write_text("[sensors]\npulse_timing = false\nsample_period_s = 0.02\n")
    assert main([*NODE, "--truck", str(path), "--duration-s", "0.02"]) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["cycles"] == 2


@pytest.fixture
def afile(tmp_path: Path) -> Path:
    path = tmp_path / "AFILE"
    path.write_text("not a folder\n")
    return path


@pytest.mark.parametrize(
    ("out", "extra", "message"),
    [
        (
            "AFILE/sub",
            ["--no-plot"],
            "--out {d}/AFILE/sub: cannot create it: {d}/AFILE is not a folder",
        ),
        ("AFILE", ["--no-plot"], "--out {d}/AFILE: is not a folder"),
        ("D", [], "--out {d}/D/trace.png: is a folder, not a file"),
    ],
)
def test_run_checks_its_outputs_before_the_run(
    out: str,
    extra: list[str],
    message: str,
    tmp_path: Path,
    afile: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    (tmp_path / "D" / "trace.png").mkdir(parents=True)
    line = _error(["run", "--scenario", "tip_out", "--out", str(tmp_path / out), *extra], capsys)
    assert line == "plant-sim: error: " + message.format(d=tmp_path)
    assert not (tmp_path / "D" / "trace.npz").exists()  # refused before anything ran


def test_run_out_dev_full_is_not_a_folder(capsys: pytest.CaptureFixture[str]) -> None:
    line = _error(["run", "--no-plot", "--out", "/dev/full"], capsys)
    assert line == "plant-sim: error: --out /dev/full: is not a folder"


def test_a_failing_write_keeps_the_summary_and_the_other_files(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "trace.png").symlink_to("/dev/full")  # passes the checks, fails the write
    try:
        status = main(["run", "--scenario", "tip_out", "--out", str(tmp_path)])
    except SystemExit as exc:  # pragma: no cover - would be a regression
        status = int(exc.code or 0)
    out, err = capsys.readouterr()
    assert status == 2
    assert "crossings" in out and str(tmp_path / "trace.npz") in out
    assert (tmp_path / "trace.npz").stat().st_size > 0
    assert err.strip() == (
        f"plant-sim: error: {tmp_path / 'trace.png'}: cannot write: No space left on device"
    )


@pytest.mark.parametrize(
    ("option", "name", "message"),
    [
        ("--trace", "AFILE/tr.npz", "--trace {d}/AFILE/tr.npz: {d}/AFILE is not a folder"),
        ("--summary", "AFILE/s.json", "--summary {d}/AFILE/s.json: {d}/AFILE is not a folder"),
        ("--summary", ".", "--summary {d}: is a folder, not a file"),
    ],
)
def test_node_checks_its_outputs_before_the_run(
    option: str,
    name: str,
    message: str,
    tmp_path: Path,
    afile: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    path = tmp_path / name if name != "." else tmp_path
    line = _error([*NODE, "--duration-s", "0.1", option, str(path)], capsys)
    assert line == "plant-sim: error: " + message.format(d=tmp_path)
    assert "plant: ready" not in capsys.readouterr().out  # the bus was never opened


def test_node_refuses_an_output_on_another_outputs_or_an_inputs_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The summary is written after the trace: on one file it replaced the whole trace,
    exit 0; on the truck file it replaced the truck."""
    same = tmp_path / "run.csv"
    line = _error([*NODE, "--trace", str(same), "--summary", str(same)], capsys)
    assert line == (
        f"plant-sim: error: --summary {same}: is the --trace file; one would replace the other"
    )
    truck = tmp_path / "mine.toml"
    truck.write_text("[vehicle]\nmass_kg = 30000.0\n")
    line = _error([*NODE, "--truck", str(truck), "--summary", str(truck)], capsys)
    assert line == (
        f"plant-sim: error: --summary {truck}: is the --truck file; the run would replace it"
    )
    assert truck.read_text() == "[vehicle]\nmass_kg = 30000.0\n"
    assert "plant: ready" not in capsys.readouterr().out  # refused before the bus


def test_node_write_failure_keeps_the_summary_on_stdout(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    trace = tmp_path / "tr.npz"
    trace.symlink_to("/dev/full")
    summary = tmp_path / "s.json"
    status = main([*NODE, "--duration-s", "0.05", "--trace", str(trace), "--summary", str(summary)])
    out, err = capsys.readouterr()
    assert status == 2
    printed = json.loads(out.strip().splitlines()[-1])
    assert printed["cycles"] == 5 and "trace" not in printed
    assert json.loads(summary.read_text())["cycles"] == 5  # the summary file still written
    assert err.strip().splitlines()[-1] == (
        f"plant-sim: error: {trace}: cannot write: No space left on device"
    )
