"""Compare two candump -L logs frame for frame (IDs, flags and payloads in order; times aside).

Usage: python compare_logs.py KERNEL_LOG PROJECT_LOG
Exit 0 when the project's log holds the same frames in the same order as the kernel's
(can-utils candump) log, 1 with the first difference otherwise. Frames in the kernel log
before the project's first frame or after its last one are ignored (the two recorders
start and stop at slightly different instants); everything in between must match.
"""

from __future__ import annotations

import sys
from pathlib import Path


def frames(path: Path) -> list[str]:
    """The ``ID#DATA`` field of every frame line (candump -L: ``(time) iface ID#DATA``)."""
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        parts = line.split()
        if len(parts) >= 3 and parts[0].startswith("("):
            out.append(parts[2].upper())
    return out


def compare(kernel: list[str], project: list[str]) -> str | None:
    """None when ``project`` appears in ``kernel`` as one contiguous run, else why not."""
    if not project:
        return "the project's log is empty"
    first = [i for i, f in enumerate(kernel) if f == project[0]]
    for start in first:
        if kernel[start : start + len(project)] == project:
            return None
    start = first[0] if first else 0
    for i, (a, b) in enumerate(zip(kernel[start:], project, strict=False)):
        if a != b:
            return f"project frame {i} is {b}, kernel frame {start + i} is {a}"
    return f"the kernel log ends after {len(kernel) - start} of the project's {len(project)} frames"


def main(argv: list[str]) -> int:
    if len(argv) != 3:
        print(__doc__.strip().splitlines()[2], file=sys.stderr)
        return 2
    kernel, project = frames(Path(argv[1])), frames(Path(argv[2]))
    why = compare(kernel, project)
    if why is None:
        print(
            f"logs agree: {len(project)} frames in the same order (kernel log {len(kernel)} frames)"
        )
        return 0
    print(f"logs disagree: {why}")
    return 1


if __name__ == "__main__":
    sys.exit(main(sys.argv))
