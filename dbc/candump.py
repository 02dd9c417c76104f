"""Recording what a node sees to a ``candump -L`` log, line for line as can-utils writes it.

The log decodes with ``python -m cantools decode dbc/truck.dbc < node.log`` and replays
with ``canplayer -I node.log`` on SocketCAN. Any received or sent :class:`can.Message`
can be recorded; a frame without a timestamp, or one older than the last written, gets
the last written one, so the log's times never go back.

The lines are ``(time) iface ID#DATA``, exactly ``candump -L``'s. python-can's
``CanutilsLogWriter`` (used until the twenty-eighth session) appends a direction flag,
`` R`` or `` T``, which can-utils' candump never writes (its maintainers declined it,
linux-can/can-utils#211) and which strict readers refuse (Wireshark's import,
python-can#1487; cantools plot before cantools#630). Every reader here takes both:
:func:`read_log`, python-can's ``CanutilsLogReader``, cantools and can-utils.
"""

from __future__ import annotations

import contextlib
import re
import stat
from pathlib import Path
from types import TracebackType

import can

from dbc.errors import CandumpError

#: ``(time) iface ID#DATA [R|T]``: ID 3 hex digits (11 bit) or 8 (29 bit, with the error
#: flag 0x20000000 for an error frame), DATA up to 8 bytes; ``ID#R`` a remote frame
_LINE = re.compile(
    r"^\((?P<t>[0-9]+(?:\.[0-9]+)?)\) +(?P<iface>\S+) +(?P<id>[0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})"
    r"#(?P<data>R|[0-9A-Fa-f]*)(?: +[RT])?$"
)
_CAN_ERR_FLAG = 0x20000000
_CAN_ERR_BUSERROR = 0x00000080


class CandumpLog(can.Listener):
    """A ``candump -L`` log file; also a :class:`can.Listener` for a :class:`can.Notifier`.

    ``channel`` is written for frames that carry none (candump needs a name there).
    """

    def __init__(self, path: str | Path, *, channel: str = "vcan0", append: bool = False) -> None:
        self.path = Path(path)
        self.channel = channel
        self._file = self.path.open("a" if append else "w", encoding="utf-8")
        self._last_time: float | None = None
        self.frames = 0

    def record(self, msg: can.Message) -> None:
        """Append one frame."""
        self._file.write(candump_line(msg, self._time_of(msg), self.channel))
        self.frames += 1

    def _time_of(self, msg: can.Message) -> float:
        last = self._last_time
        stamp = msg.timestamp
        if last is not None and (not stamp or stamp < last):
            stamp = last
        self._last_time = stamp = float(stamp or 0.0)
        return stamp

    # can.Listener protocol, so the log can sit on a Notifier
    def on_message_received(self, msg: can.Message) -> None:
        self.record(msg)

    def on_error(self, exc: Exception) -> None:  # pragma: no cover - Notifier callback
        pass

    def stop(self) -> None:
        self.close()

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> CandumpLog:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def candump_line(msg: can.Message, time_s: float, channel: str = "vcan0") -> str:
    """One ``candump -L`` line, newline included: ``(time) iface ID#DATA``.

    ID: 8 hex digits for a 29-bit frame, 3 for an 11-bit one; an error frame is
    ``20000080#`` and its data (CAN_ERR_FLAG | CAN_ERR_BUSERROR, as python-can writes it);
    a remote frame's DATA is ``R``. ``channel`` stands in for a frame that names none (an
    int or digits become ``canN``, as in python-can)."""
    iface = msg.channel if msg.channel is not None else channel
    if isinstance(iface, int) or (isinstance(iface, str) and iface.isdigit()):
        iface = f"can{iface}"
    if msg.is_error_frame:
        ident = f"{_CAN_ERR_FLAG | _CAN_ERR_BUSERROR:08X}"
    elif msg.is_extended_id:
        ident = f"{msg.arbitration_id:08X}"
    else:
        ident = f"{msg.arbitration_id:03X}"
    data = "R" if msg.is_remote_frame and not msg.is_error_frame else msg.data.hex().upper()
    return f"({time_s:f}) {iface} {ident}#{data}\n"


def read_log(path: str | Path) -> list[can.Message]:
    """Every frame of a ``candump -L`` log, checked line by line (classic CAN only).

    A CandumpError names the file and the first bad line (``LOG line 12: payload 'ZZ' is
    not hex: ...``); a missing, unreadable or non-text file is one line too. Empty lines
    are skipped; a last line without its end of line (a log cut mid-write) is an error.
    python-can's own reader fails on such lines with a bare unpack error,
    and takes a 10-byte payload or an odd number of hex digits without complaint."""
    path = Path(path)
    with contextlib.suppress(OSError):  # a path that cannot be statted: the read names it
        if stat.S_ISCHR(path.stat().st_mode) or stat.S_ISBLK(path.stat().st_mode):
            # /dev/zero was read until memory ran out (a MemoryError traceback)
            raise CandumpError(f"{path} is a device, not a candump log")
    try:
        text = path.read_text(encoding="utf-8")
    except IsADirectoryError:
        raise CandumpError(f"{path} is a folder, not a candump log") from None
    except FileNotFoundError:
        raise CandumpError(f"{path}: no such candump log") from None
    except UnicodeDecodeError:
        raise CandumpError(f"{path} is not a text candump -L log") from None
    except OSError as exc:
        raise CandumpError(f"{path}: cannot read: {exc.strerror or exc}") from None
    out = []
    lines = text.splitlines()
    for n, line in enumerate(lines, start=1):
        line = line.strip()
        if not line:
            continue
        if n == len(lines) and not text.endswith(("\n", "\r")):
            # candump ends every line; a last one without its end was cut mid-write (a
            # recorder killed), and '1CFFF0F0#777A89' may be the first 3 bytes of 5
            raise CandumpError(
                f"{path} line {n}: the last line has no end of line, a log cut mid-write: "
                f"{line[:60]!r}; delete that line to read the frames before it"
            )
        out.append(_frame(line, f"{path} line {n}"))
    return out


def _frame(line: str, where: str) -> can.Message:
    m = _LINE.match(line)
    if m is None:
        raise CandumpError(
            f"{where}: not a candump -L frame line '(time) iface ID#DATA': {line[:60]!r}"
        )
    ident = int(m["id"], 16)
    extended = len(m["id"]) == 8
    error = extended and bool(ident & _CAN_ERR_FLAG)
    if extended and not error and ident > 0x1FFFFFFF:
        raise CandumpError(f"{where}: CAN ID {m['id']} is wider than 29 bits: {line[:60]!r}")
    data = m["data"]
    remote = data == "R"
    if not remote and len(data) % 2:
        raise CandumpError(f"{where}: payload {data!r} has an odd number of hex digits")
    payload = b"" if remote else bytes.fromhex(data)
    if len(payload) > 8:
        raise CandumpError(f"{where}: payload of {len(payload)} bytes: classic CAN has 8")
    return can.Message(
        timestamp=float(m["t"]),
        arbitration_id=ident & (0x1FFFFFFF if extended else 0x7FF),
        is_extended_id=extended,
        is_error_frame=error,
        is_remote_frame=remote,
        data=payload,
        channel=m["iface"],
    )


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
