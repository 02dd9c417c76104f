"""Whether an output path can really be written: tried, not guessed from permission bits.

``os.access`` answers from the mode bits, and for root it says yes to nearly
everything, so a run could pass its up-front check and then lose minutes of results to
a write that fails at the end (``/proc``, ``/sys``, an immutable file, a root-squashed
NFS share). These probes ask the kernel: a temporary file made and removed in the
folder, or the existing file opened for appending (nothing written). Used by the
output checks of the plant and hil (``plant_sim.outputs``) and of the ECU
(``ecu.run_command``), which must not import each other; so is :func:`same_file`, their
check that an output does not land on another output or an input.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def folder_refuses_files(folder: Path) -> str | None:
    """Why no new file can be made in the existing folder ``folder``, or None if one can."""
    if not os.access(folder, os.W_OK | os.X_OK):  # the common case, without a probe file
        return f"{folder} is not writable"
    try:
        handle, name = tempfile.mkstemp(prefix=".write-probe-", dir=folder)
    except OSError as err:
        return f"{folder} does not take new files ({err.strerror or err})"
    os.close(handle)
    os.unlink(name)
    return None


def file_refuses_writes(path: Path) -> str | None:
    """Why the existing file ``path`` cannot be written, or None if it can. A regular file
    is opened for appending and closed, nothing written; anything else (a device, a FIFO,
    which an open could block on) is judged by its mode bits."""
    if not path.is_file():
        return None if os.access(path, os.W_OK) else "is not writable"
    try:
        handle = os.open(path, os.O_WRONLY | os.O_APPEND)
    except OSError as err:
        return f"is not writable ({err.strerror or err})"
    os.close(handle)
    return None


def same_file(a: Path, b: Path) -> bool:
    """Whether two paths name one file (one existing file, or the same absolute path)."""
    if a.exists() and b.exists():
        return os.path.samefile(a, b)
    return a.resolve() == b.resolve()
