"""System-figure plumbing that is not timing: the runtime doc's jitter table is read right,
and the ECU step cost is aggregated over its processes."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from hil.bench.system import jitter_table, realtime_jitter

DOC = """# Runtime

| Run | cycles | lag p50 | lag p99 | lag max | interval jitter p99 | overruns |
|---|---|---|---|---|---|---|
| FIFO, 600 s | RT600_CYCLES | RT600_LAG_P50 | RT600_LAG_P99 | x | RT600_JIT_P99 | RT600_OVERRUNS |
| OTHER, 248 s | 24 534 | 0.15 ms | 6.85 ms | 210.9 ms | 9.15 ms | 175 |
| FIFO 2, 600 s | 60 417 | 0.10 ms | 0.25 ms | 64.2 ms | 0.60 ms | 19 (53 deadlines skipped) |

text after
"""


def test_jitter_table_reads_numbers_and_leaves_placeholders_out() -> None:
    rows = jitter_table(DOC)
    assert [r["run"] for r in rows] == ["FIFO, 600 s", "OTHER, 248 s", "FIFO 2, 600 s"]
    assert rows[2]["overruns"] == 19.0 and rows[2]["cycles"] == 60417.0
    assert rows[1]["cycles"] == 24534.0
    assert rows[1]["interval jitter p99"] == 9.15
    assert rows[1]["overruns"] == 175.0
    assert rows[0]["overruns"] is None


def test_realtime_figure_quotes_measured_rows_and_names_the_missing(tmp_path: Path) -> None:
    doc = tmp_path / "runtime.md"
    doc.write_text(DOC, encoding="utf-8")
    fig = realtime_jitter(doc)
    assert fig.meets is False
    assert fig.values == {
        "OTHER, 248 s": "jitter p99 9.15 ms, lag p99 6.85 ms, overruns 175",
        "FIFO 2, 600 s": "jitter p99 0.6 ms, lag p99 0.25 ms, overruns 19",
    }
    assert fig.notes == ["not yet measured in docs/runtime.md: FIFO, 600 s"]
    good = DOC.replace("| 9.15 ms | 175 |", "| 1.2 ms | 0 |")
    doc.write_text(good, encoding="utf-8")
    assert realtime_jitter(doc).meets is True
    assert realtime_jitter(tmp_path / "absent.md").meets is None


def test_ecu_step_cost_is_the_median_over_fresh_processes(monkeypatch: pytest.MonkeyPatch) -> None:
    """One process is one draw of a bimodal figure on these VMs: the page quotes the
    median of the processes' medians (and p99s), and lists every median."""
    from hil.bench import system

    draws = iter(
        [
            {"median_us": 150.0, "p99_us": 320.0, "max_us": 900.0, "steps": 4800},
            {"median_us": 91.0, "p99_us": 180.0, "max_us": 500.0, "steps": 4800},
            {"median_us": 95.0, "p99_us": 200.0, "max_us": 2000.0, "steps": 4800},
        ]
    )
    monkeypatch.setattr(
        system, "_ecu_bench_once", lambda: {**next(draws), "scenario": "load_reversals"}
    )
    f = system.ecu_step_cost(3)
    assert f.values["median_us"] == 95.0
    assert f.values["p99_us"] == 200.0
    assert f.values["max_us"] == 2000.0
    assert f.values["steps"] == 3 * 4800
    assert f.values["process_medians_us"] == "91, 95, 150"
    assert f.meets is True


def test_plant_speed_is_the_median_over_fresh_processes(monkeypatch: pytest.MonkeyPatch) -> None:
    from hil.bench import system

    draws = iter([39.0, 61.0, 56.0])
    monkeypatch.setattr(
        system,
        "_plant_bench_once",
        lambda: {"realtime_factor_median": (f := next(draws)), "us_per_step_median": 1000 / f},
    )
    f = system.plant_speed(3)
    assert f.values["realtime_factor_median"] == 56.0
    assert f.values["process_factors"] == "39.0, 56.0, 61.0"
    assert f.meets is True


def test_a_slow_step_cost_page_says_how_many_plant_steps_the_step_costs() -> None:
    """On a machine five times slower than usual both figures slow down together: the
    reading gives their ratio, which tells a slow machine from a slow ECU step."""
    from hil.bench.readings import ecu_step
    from hil.bench.system import Figure

    ecu = Figure("ECU step cost", {"median_us": 450.0, "p99_us": 1000.0}, "", False, "")
    plant = Figure(
        "plant speed (open loop, 1 ms steps)", {"us_per_step_median": 84.0}, "", True, ""
    )
    text = ecu_step([ecu, plant])
    assert "350 % over the 100 µs target" in text
    assert "took 84.0 µs: the ECU step costs 5.36 plant steps" in text
    assert "plant steps" not in ecu_step([ecu])  # no plant figure: no ratio


def test_the_memory_figure_reads_the_bench_scripts_json_line(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import json
    import subprocess

    from hil.bench import system

    line = {
        "minutes": 30,
        "warm_up_min": 10.0,
        "blocks_per_hour": 2500.0,
        "objects_per_hour": 0.0,
        "rss_mib_per_hour": 0.0,
        "max_rss_mib": 218.7,
        "target_blocks_per_hour": 2000,
        "target_rss_mib_per_hour": 1.0,
        "ok": False,
    }
    seen: list[list[str]] = []

    def fake_run(argv: list[str], **kw: Any) -> subprocess.CompletedProcess[str]:
        seen.append(argv)
        assert kw["env"]["OPENBLAS_NUM_THREADS"] == "1"  # as ecu run runs
        return subprocess.CompletedProcess(argv, 0, "table\n" + json.dumps(line) + "\n", "")

    monkeypatch.setattr(system.subprocess, "run", fake_run)
    f = system.ecu_memory(30)
    assert seen[0][1:] == [
        str(system.REPO_ROOT / "bench" / "memory.py"),
        "--minutes",
        "30",
        "--json",
    ]
    assert f.meets is False  # the script's verdict, not recomputed
    assert f.values["blocks_per_hour"] == 2500.0 and f.values["peak_rss_mib"] == 218.7
    assert f.target.startswith("growth <= 2000 allocator blocks and <= 1 MiB resident per hour")
    assert "from minute 10" in f.source
