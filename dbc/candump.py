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
