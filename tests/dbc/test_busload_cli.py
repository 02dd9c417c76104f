"""Bus load arithmetic and the `python -m dbc` commands (busload, bench, errors)."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from dbc import bus_load, frame_bits
from dbc.__main__ import main

REPO = Path(__file__).resolve().parents[2]


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "dbc", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def test_frame_bits_match_the_worst_case_formula() -> None:
    assert frame_bits(8) == 160
    assert frame_bits(8, worst_case_stuffing=False) == 131
    assert frame_bits(8, extended=False) == 135
    assert frame_bits(0) == 80
    with pytest.raises(ValueError):
        frame_bits(9)


def test_vehicle_bus_load_meets_the_target() -> None:
    report = bus_load()
    assert report.vehicle_load <= 0.30
    assert report.vehicle_load == pytest.approx(
        sum(r.bits / (r.cycle_time_ms / 1000) for r in report.messages if not r.simulation_only)
        / 250_000
    )
    assert {r.name for r in report.messages if r.simulation_only} == {
        "SimTruthBacklash",
        "SimTruthDriveline",
        "SimTick",
    }


def test_busload_command_prints_table_and_json() -> None:
    result = _run("busload", "--json")
    assert result.returncode == 0, result.stderr
    assert "vehicle bus (without 0xF0): 29.85 %" in result.stdout
    data = json.loads(result.stdout.strip().splitlines()[-1])
    assert data["bitrate"] == 250_000 and data["vehicle_load"] <= 0.30


def test_bench_command_reports_ns_per_frame_as_json() -> None:
    result = _run("bench", "--cycles", "20", "--runs", "3", "--json")
    assert result.returncode == 0, result.stderr
    data = json.loads(result.stdout.strip().splitlines()[-1])
    assert data["decoder_ns_per_frame"] > 0 and data["runs"] == 3
    assert "ns/frame" in result.stdout


def test_errors_end_as_one_line() -> None:
    result = _run("busload", "--dbc", "/nonexistent/truck.dbc")
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0
    assert result.stderr.startswith("python -m dbc: error: cannot load")


def test_the_installed_script_says_its_own_name(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """`truck-can broker --help` (the README's name), not `python -m dbc broker`."""
    monkeypatch.setattr(sys, "argv", ["/opt/venv/bin/truck-can"])
    with pytest.raises(SystemExit) as done:
        main(["broker", "--help"])
    assert done.value.code == 0
    assert capsys.readouterr().out.startswith("usage: truck-can broker ")


def test_a_port_in_use_is_one_prefixed_error_line(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(sys, "argv", ["/opt/venv/bin/truck-can"])
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))  # loopback only
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["broker", "-p", str(port)]) == 2
    err = capsys.readouterr().err
    assert err == f"truck-can: error: port {port} on 127.0.0.1 is already in use\n"


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ("busload", "--bitrate", "0"),
            "argument --bitrate: must be a bitrate in bit/s from 10000 (ISO 11898's lowest "
            "common rate) to 1000000 (classic CAN's maximum), got '0'",
        ),
        (("busload", "--bitrate", "1"), "from 10000 (ISO 11898's lowest common rate)"),
        (("busload", "--bitrate", "9999"), "from 10000 (ISO 11898's lowest common rate)"),
        (("busload", "--bitrate", "-250000"), "argument --bitrate: must be a bitrate in bit/s"),
        (("busload", "--bitrate", "2000000"), "to 1000000 (classic CAN's maximum)"),
        (("bench", "--cycles", "0"), "argument --cycles: must be a whole number >= 1, got '0'"),
        (("bench", "--cycles", "-5"), "argument --cycles: must be a whole number >= 1"),
        (("bench", "--runs", "0"), "argument --runs: must be a whole number >= 1, got '0'"),
        (("bench", "--runs", "-1"), "argument --runs: must be a whole number >= 1"),
    ],
)
def test_bad_numbers_are_one_argparse_line(args: tuple[str, ...], message: str) -> None:
    result = _run(*args)
    assert result.returncode == 2
    assert message in result.stderr.strip().splitlines()[-1]
    assert "Traceback" not in result.stderr


def test_the_lowest_bitrate_keeps_the_table_in_columns() -> None:
    result = _run("busload", "--bitrate", "10000")
    assert result.returncode == 1  # the vehicle bus exceeds the 30 % target, as it should
    header, *rows = result.stdout.splitlines()[1:11]
    assert header.split() == ["message", "DLC", "cycle", "ms", "bits", "kbit/s", "load", "%"]
    end = header.index("load %") + len("load %")
    for row in rows:  # every load right-aligned under its header, none run together
        assert row[end - 1] != " " and (len(row) == end or row[end] == " "), row
        assert len(row[:end].split()) == 6, row


def test_a_dbc_path_that_is_not_a_database_is_one_line(tmp_path: Path) -> None:
    path = tmp_path / "some.toml"
    path.write_text("[x]\n")
    result = _run("busload", "--dbc", str(path))
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0
    assert result.stderr.startswith(
        f"python -m dbc: error: cannot load {path}: expected database format"
    )


def test_a_dbc_that_breaks_a_layout_rule_is_one_line_naming_the_file(tmp_path: Path) -> None:
    """The rule's line named the message alone ("Foo: J1939 messages must use 29-bit
    IDs"), not the --dbc file it is in."""
    path = tmp_path / "eleven_bit.dbc"
    path.write_text(
        'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: A\n\nBO_ 100 Foo: 8 A\n'
        ' SG_ Bar : 0|8@1+ (1,0) [0|255] "" A\n'
    )
    result = _run("busload", "--dbc", str(path))
    assert result.returncode == 2
    assert result.stderr == (
        f"python -m dbc: error: {path}: Foo: J1939 messages must use 29-bit IDs\n"
    )


def test_the_library_refuses_a_zero_bitrate_and_empty_benches() -> None:
    from dbc.bench import run_bench

    with pytest.raises(ValueError, match="bitrate must be > 0"):
        bus_load(bitrate=0)
    with pytest.raises(ValueError, match="cycles and runs must be >= 1"):
        run_bench(cycles=1, runs=0)
