"""The in-guest log comparison: candump's kernel log vs the project's own recording."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[2] / "hil" / "socketcan_guest" / "compare_logs.py"
_spec = importlib.util.spec_from_file_location("compare_logs", _PATH)
assert _spec is not None and _spec.loader is not None
compare_logs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(compare_logs)

KERNEL = """\
(1.000000) vcan0 0CF00400#FF77776C1FFFFFFF
(1.000100) vcan0 0CF00203#FFA10F00FF6B1FFF
(1.000200) vcan0 0CEF035A#1A2B3C4D
(1.000300) vcan0 18FF105A#00112233445566
"""
PROJECT = """\
(5.000100) vcan0 0CF00203#FFA10F00FF6B1FFF R
(5.000200) vcan0 0CEF035A#1A2B3C4D R
"""


def _write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_same_frames_in_the_same_order_agree_whatever_the_timestamps(tmp_path: Path) -> None:
    k = _write(tmp_path, "k.log", KERNEL)
    p = _write(tmp_path, "p.log", PROJECT)
    assert compare_logs.main(["x", str(k), str(p)]) == 0


@pytest.mark.parametrize(
    "project",
    [
        PROJECT.replace("0CEF035A#", "0CEF035B#"),  # a broken frame ID
        PROJECT.replace("1A2B3C4D", "1A2B3C4E"),  # a changed payload byte
        "".join(reversed(PROJECT.splitlines(keepends=True))),  # swapped order
        PROJECT + "(5.0003) vcan0 18FF105A#00112233445566 R\n(5.0004) vcan0 123#00 R\n",
        "",
    ],
)
def test_any_difference_fails(tmp_path: Path, project: str) -> None:
    k = _write(tmp_path, "k.log", KERNEL)
    p = _write(tmp_path, "p.log", project)
    assert compare_logs.main(["x", str(k), str(p)]) == 1
