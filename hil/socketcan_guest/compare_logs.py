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

from dbc.candump import first_difference, logged_frames


def main(argv: list[str]) -> int:
    if len(argv) != 3:
        print(__doc__.strip().splitlines()[2], file=sys.stderr)
        return 2
    kernel, project = logged_frames(Path(argv[1])), logged_frames(Path(argv[2]))
    why = first_difference(kernel, project)
    if why is None:
        print(
            f"logs agree: {len(project)} frames in the same order (kernel log {len(kernel)} frames)"
        )
        return 0
    print(f"logs disagree: {why}")
    return 1


if __name__ == "__main__":
    sys.exit(main(sys.argv))
