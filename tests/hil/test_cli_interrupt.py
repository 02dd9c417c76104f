"""Ctrl-C to a `hil` command (hil.cli.main)."""

from __future__ import annotations

import os
import signal
from pathlib import Path
from typing import Any

import pytest

from hil import cli, rehearse


def test_ctrl_c_says_where_the_run_so_far_is_and_guards_the_clean_up(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Ctrl-C mid-rehearsal ended `hil` with exit 130 and nothing on stderr, though the
    rehearsal had noted where its partial run is (as SIGTERM's line says); and a second
    Ctrl-C during the clean-up could cut the stopping of the nodes and the broker."""
    seen: dict[str, Any] = {}
    work = tmp_path / "out" / "incomplete"

    def interrupted(_args: Any) -> int:
        try:
            try:
                os.kill(os.getpid(), signal.SIGINT)  # what Ctrl-C sends
            finally:
                seen["during clean-up"] = signal.getsignal(signal.SIGINT)
        except KeyboardInterrupt as stop:
            stop.add_note(f"the run so far is in {work}")
            raise
        return 0

    monkeypatch.setattr(rehearse, "_rehearse_cmd", interrupted)
    before = signal.getsignal(signal.SIGINT)
    assert cli.main(["rehearse", "--out", str(tmp_path / "out")]) == 130
    assert seen["during clean-up"] == signal.SIG_IGN
    assert signal.getsignal(signal.SIGINT) == before
    assert capsys.readouterr().err.splitlines() == [
        f"hil: stopped by SIGINT: its nodes and broker were stopped; the run so far is in {work}"
    ]
