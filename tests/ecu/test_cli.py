"""`ecu bench`: runs, prints the documented JSON keys (timing is not asserted here)."""

from __future__ import annotations

import json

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
