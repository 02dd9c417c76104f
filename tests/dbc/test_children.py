"""Child processes that a terminal's Ctrl-C does not reach and that die with their parent
(dbc.children), and a node's summary when its parent's pipe has gone."""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dbc import children

pytestmark = pytest.mark.skipif(
    not children.SUPPORTED, reason="process groups and PR_SET_PDEATHSIG are Linux only"
)

REPO = Path(__file__).resolve().parents[2]


def _alive(pid: int) -> bool:
    """Running (a zombie nobody has reaped yet counts as gone)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _gone_within(pid: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not _alive(pid):
            return True
        time.sleep(0.05)
    return not _alive(pid)


def test_a_child_runs_in_a_process_group_of_its_own() -> None:
    """A terminal's Ctrl-C goes to the foreground group: a child in its parent's group
    died with it, before the parent could stop it in order."""
    proc = subprocess.Popen(
        children.guarded([sys.executable, "-c", "import os; print(os.getpgid(0), os.getpid())"]),
        stdout=subprocess.PIPE,
        text=True,
        **children.popen_kwargs(),
    )
    out, _ = proc.communicate(timeout=30)
    pgid, pid = (int(v) for v in out.split())
    assert proc.returncode == 0
    assert pid == proc.pid  # the guard became the command (exec, no extra process)
    assert pgid == pid != os.getpgid(0)


def test_a_child_dies_with_a_parent_killed_outright() -> None:
    """Outside its parent's group, a child would outlive a SIGKILLed parent (holding its
    port or bus); the parent-death signal ends it."""
    parent_code = (
        "import subprocess, sys, time\n"
        "from dbc import children\n"
        "p = subprocess.Popen(children.guarded([sys.executable, '-c', "
        "'import time; time.sleep(60)']), **children.popen_kwargs())\n"
        "print(p.pid, flush=True)\n"
        "time.sleep(60)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    parent = subprocess.Popen(
        [sys.executable, "-c", parent_code], stdout=subprocess.PIPE, text=True, env=env
    )
    try:
        assert parent.stdout is not None
        child = int(parent.stdout.readline())
        assert _alive(child)
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=10)
        assert _gone_within(child, 10.0), f"child {child} outlived its SIGKILLed parent"
    finally:
        parent.kill()
        parent.wait(timeout=10)


def test_the_guard_does_not_start_the_command_when_its_parent_has_already_gone() -> None:
    """The parent can die between the fork and the guard's prctl: then the signal would
    never come, so the guard checks its parent and starts nothing."""
    cmd = children.guarded([sys.executable, "-c", "print('started')"])
    cmd[cmd.index(str(os.getpid()))] = str(os.getpid() + 1_000_000)  # not our parent
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=30)
    assert (done.returncode, done.stdout, done.stderr) == (0, "", "")


def test_a_command_that_cannot_run_is_one_line_and_exit_127(tmp_path: Path) -> None:
    done = subprocess.run(
        children.guarded([str(tmp_path / "no-such-program")]),
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert done.returncode == 127
    assert done.stderr.splitlines() == [
        f"child guard: cannot run {tmp_path / 'no-such-program'}: No such file or directory"
    ]


def test_a_summary_for_a_parent_that_has_gone_is_false_not_a_traceback() -> None:
    """A node whose parent was killed printed its final summary into a pipe with no reader
    and ended in a BrokenPipeError traceback, before writing its --summary file."""
    read_end, write_end = os.pipe()
    os.close(read_end)
    handler = signal.signal(signal.SIGPIPE, signal.SIG_IGN)  # as Python runs programs
    try:
        with os.fdopen(write_end, "w") as stream:
            assert children.print_to_parent('{"node": "ecu"}', stream) is False
            print("later output", file=stream, flush=True)  # now /dev/null: no error
    finally:
        signal.signal(signal.SIGPIPE, handler)


def test_a_summary_with_a_reader_is_printed() -> None:
    stream = io.StringIO()
    assert children.print_to_parent('{"node": "plant"}', stream) is True
    assert stream.getvalue() == '{"node": "plant"}\n'
