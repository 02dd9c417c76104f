"""System-figure plumbing that is not timing: the runtime doc's jitter table is read right."""

from __future__ import annotations

from pathlib import Path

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
