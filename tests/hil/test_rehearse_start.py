"""`hil rehearse`'s start-up allowance: a node that never prints its ready line."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from hil.rehearse import Node

REPO = Path(__file__).resolve().parents[2]


def test_a_node_that_never_gets_ready_fails_with_the_allowance_named() -> None:
    node = Node("ecu", [sys.executable, "-c", "import time; time.sleep(60)"])
    started = time.monotonic()
    try:
        with pytest.raises(RuntimeError, match=r"ecu not ready within 0\.5 s \(exit code None\)"):
            node.wait_ready(0.5)
        assert time.monotonic() - started < 30.0  # it waited its allowance, not the child
    finally:
        node.kill()


def test_a_node_that_prints_ready_is_ready() -> None:
    node = Node("plant", [sys.executable, "-c", "print('plant: ready on test', flush=True)"])
    try:
        assert node.wait_ready(60.0) == "plant: ready on test"
    finally:
        node.stop()


@pytest.mark.parametrize("value", ["0", "-3", "nan", "inf", "soon"])
def test_the_ready_timeout_must_be_a_positive_number_of_seconds(value: str) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "hil.cli", "rehearse", "--ready-timeout-s", value],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 2
    assert (
        proc.stderr.strip()
        .splitlines()[-1]
        .startswith("hil rehearse: error: argument --ready-timeout-s:")
    )
    assert repr(value) in proc.stderr
