"""Child processes for the tools that start a bus and its nodes (broker, ECU, plant).

A terminal's Ctrl-C sends SIGINT to its whole foreground process group. A child left in
its parent's group dies with the parent's SIGINT, in no order: the broker first, most
likely, so the ECU's final "no request" frame goes into a closed socket and the recording
misses the end of the run. So the children run in process groups of their own
(:func:`popen_kwargs`): a Ctrl-C reaches only the command the operator started, which
stops its children itself, in order (plant, ECU, recorder, broker).

A child outside its parent's group would outlive a parent killed outright (SIGKILL, an
OOM kill), still holding its port or its bus. :func:`guarded` makes it die with the
parent: a few lines of Python ahead of the command ask Linux to send the child SIGTERM
when its parent goes (``prctl(PR_SET_PDEATHSIG)``; the setting survives ``execv``), check
that the parent is still there, then become the command. Linux only: elsewhere both
functions change nothing and children share the parent's group, as before.

The death signal comes when the *thread* that started the child ends, not only the
process: start a child from a thread that outlives it (the main thread, as the tools do).
"""

from __future__ import annotations

import contextlib
import os
import sys
from typing import Any, Final, TextIO

#: whether children get their own process group and the parent-death signal
SUPPORTED: Final = sys.platform.startswith("linux")

#: run as ``python -I -S -c _GUARD <parent pid> <command...>`` (stdlib only, so -I -S:
#: no site, no environment, a quick start); exit 127 with one line when it cannot exec
_GUARD: Final = """\
import ctypes, os, signal, sys
parent, cmd = int(sys.argv[1]), sys.argv[2:]
if ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM, 0, 0, 0) != 0:
    sys.exit(f"child guard: prctl(PR_SET_PDEATHSIG) failed: {os.strerror(ctypes.get_errno())}")
if os.getppid() != parent:
    sys.exit(0)  # the parent died before the guard was in place: nobody wants the child
try:
    os.execv(cmd[0], cmd)
except OSError as err:
    sys.stderr.write(f"child guard: cannot run {cmd[0]}: {err.strerror}\\n")
    sys.exit(127)
"""


def guarded(cmd: list[str]) -> list[str]:
    """``cmd`` wrapped so that the child gets SIGTERM when this process (thread) ends.

    ``cmd[0]`` must be a path (it is exec'd as it is, without a PATH search)."""
    if not SUPPORTED:
        return list(cmd)
    return [sys.executable, "-I", "-S", "-c", _GUARD, str(os.getpid()), *cmd]


def popen_kwargs() -> dict[str, Any]:
    """``subprocess.Popen`` keywords that put the child in a process group of its own."""
    return {"process_group": 0} if SUPPORTED else {}


def print_to_parent(line: str, stream: TextIO | None = None) -> bool:
    """Print ``line`` (a node's final summary) on stdout, which a parent may read through a
    pipe; False, and no exception, when that pipe has no reader left (the parent is gone,
    e.g. killed outright). stdout then goes to /dev/null, so that nothing printed later and
    no flush at exit raises again."""
    out = sys.stdout if stream is None else stream
    try:
        print(line, file=out, flush=True)
    except BrokenPipeError:
        # a stream without a file descriptor (a test's StringIO): nothing flushes it at exit
        with contextlib.suppress(OSError, ValueError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), out.fileno())
        return False
    return True
