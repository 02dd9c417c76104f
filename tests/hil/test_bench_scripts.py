"""Every experiment script in bench/ takes --help (README: every command does)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SCRIPTS = sorted((REPO / "bench").glob("*.py"))


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_help_prints_the_usage_and_runs_nothing(script: Path) -> None:
    """--help answers with the usage in seconds; a script that ignored it ran its
    experiment instead (bench/pp_definitions.py did: 30 s of closed-loop runs)."""
    result = subprocess.run(
        [sys.executable, str(script), "--help"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith(f"usage: {script.name} ")
