"""`ecu run`'s ``max_rss_mib`` (and bench/memory.py's): the process's own peak."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from ecu.run_command import peak_rss_mib

REPO = Path(__file__).resolve().parents[2]

#: a parent that holds 400 MiB, then starts a child that reports its own peak
_PARENT = """\
import subprocess, sys
held = bytearray(400 * 2**20)
held[:: 4096] = b"x" * len(held[:: 4096])  # every page touched: resident
child = "from ecu.run_command import peak_rss_mib; print(peak_rss_mib())"
print(subprocess.run([sys.executable, "-c", child], capture_output=True, text=True,
                     check=True).stdout.strip())
"""


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="no /proc (not Linux)")
def test_a_child_of_a_big_parent_reports_its_own_peak_not_the_parents() -> None:
    """getrusage's ru_maxrss survives execve on Linux: the results page's memory figure,
    run by `hil bench` (then about 252 MiB), read 252 MiB against 219 MiB from a shell;
    this child read 400+ MiB, its parent's."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run(
        [sys.executable, "-c", _PARENT], capture_output=True, text=True, env=env, timeout=120
    )
    assert done.returncode == 0, done.stderr
    child_peak = float(done.stdout)
    assert 10.0 < child_peak < 200.0, child_peak  # ecu.run_command's imports: ~33 MiB


def test_the_peak_is_at_least_what_is_resident_now() -> None:
    with open("/proc/self/statm") as f:
        resident_mib = int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    assert peak_rss_mib() >= resident_mib - 1.0
