"""Recording what a node sees to a ``candump -L`` log with python-can's writer.

The log decodes with ``python -m cantools decode dbc/truck.dbc < node.log`` and replays
with ``canplayer -I node.log`` on SocketCAN. Any received or sent :class:`can.Message`
can be recorded; a frame without a timestamp gets the previous one (python-can rule).
"""

from __future__ import annotations

from pathlib import Path
from types import TracebackType

import can


class CandumpLog(can.Listener):
    """A ``candump -L`` log file; also a :class:`can.Listener` for a :class:`can.Notifier`.

    ``channel`` is written for frames that carry none (candump needs a name there).
    """

    def __init__(self, path: str | Path, *, channel: str = "vcan0", append: bool = False) -> None:
        self.path = Path(path)
        self._writer = can.CanutilsLogWriter(self.path, channel=channel, append=append)
        self.frames = 0

    def record(self, msg: can.Message) -> None:
        """Append one frame."""
        self._writer.on_message_received(msg)
        self.frames += 1

    # can.Listener protocol, so the log can sit on a Notifier
    def on_message_received(self, msg: can.Message) -> None:
        self.record(msg)

    def on_error(self, exc: Exception) -> None:  # pragma: no cover - Notifier callback
        pass

    def stop(self) -> None:
        self.close()

    def close(self) -> None:
        self._writer.stop()

    def __enter__(self) -> CandumpLog:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def logged_frames(path: str | Path) -> list[str]:
    """The ``ID#DATA`` field of every frame line of a ``candump -L`` log, upper case.

    Lines are ``(time) iface ID#DATA [R|T]``; times, interfaces and the direction flag
    are left out, so two recorders of one bus compare by frames alone.
    """
    out = []
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        parts = line.split()
        if len(parts) >= 3 and parts[0].startswith("("):
            out.append(parts[2].upper())
    return out


def first_difference(kernel: list[str], project: list[str]) -> str | None:
    """None when ``project`` appears in ``kernel`` as one contiguous run, else why not.

    For the kernel's view (can-utils ``candump -L``) against the project's recording of
    the same bus: the two recorders start and stop at different instants, so kernel
    frames before the project's first or after its last are ignored; everything in
    between must match in order, ID and payload.
    """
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
