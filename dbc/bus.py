"""Opening a CAN bus, in one place for every command; a local broker; send/receive guards.

Three ways to name a bus, in this order:

1. ``-i/--interface``, ``-c/--channel``, ``--bitrate`` on the command line
   (``-i socketcan -c vcan0``, ``-i virtual -c bench``, ``-i remote -c ws://127.0.0.1:54701/``);
2. python-can's own configuration (``~/.canrc``, ``can.ini``, ``CAN_INTERFACE`` /
   ``CAN_CHANNEL`` / ``CAN_BITRATE``): we pass None through to :class:`can.Bus`;
3. the default: SocketCAN ``vcan0`` when it exists and is up, else the local
   python-can-remote broker at ``ws://127.0.0.1:54701/`` (start it with
   ``truck-can broker``, or ``python -m dbc broker``).

Whatever the source, traffic never leaves the host: a ``remote`` channel must point at a
loopback address and ``udp_multicast`` (which leaves the host with its default TTL) is
refused.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any
from urllib.parse import urlparse

import can

from dbc.arguments import bitrate
from dbc.children import guarded, popen_kwargs
from dbc.errors import BrokerError, BusConfigError

DEFAULT_REMOTE_PORT = 54701  # python-can-remote's default port
DEFAULT_BROKER_CHANNEL = "truck"
DEFAULT_BITRATE = 250_000
LOOPBACK_HOST = "127.0.0.1"
_LOOPBACK_NAMES = frozenset({"127.0.0.1", "localhost", "::1"})
_ARPHRD_CAN = 280
_IFF_UP = 0x1


@dataclass(frozen=True, slots=True)
class BusChoice:
    """Which bus to open and why. None fields are left to python-can's configuration."""

    interface: str | None
    channel: str | None
    bitrate: int | None
    reason: str

    def describe(self) -> str:
        where = f"{self.interface or '<config>'}:{self.channel or '<config>'}"
        return f"{where} ({self.reason})"


def remote_url(port: int = DEFAULT_REMOTE_PORT) -> str:
    """The websocket URL of a python-can-remote broker on loopback."""
    return f"ws://{LOOPBACK_HOST}:{port}/"


def socketcan_up(name: str = "vcan0", sys_class_net: Path = Path("/sys/class/net")) -> bool:
    """True if a SocketCAN interface ``name`` exists and is administratively up."""
    base = sys_class_net / name
    try:
        if int((base / "type").read_text().strip()) != _ARPHRD_CAN:
            return False
        return bool(int((base / "flags").read_text().strip(), 16) & _IFF_UP)
    except (OSError, ValueError):
        return False


def default_bus(remote_port: int = DEFAULT_REMOTE_PORT) -> BusChoice:
    """vcan0 when it exists and is up, else the local python-can-remote broker; says which."""
    if socketcan_up("vcan0"):
        return BusChoice("socketcan", "vcan0", None, "vcan0 exists and is up")
    return BusChoice(
        "remote",
        remote_url(remote_port),
        None,
        "no SocketCAN vcan0 here: local python-can-remote broker "
        "(start it with `truck-can broker`)",
    )


def add_bus_arguments(parser: argparse.ArgumentParser, default: str | None = None) -> None:
    """Add python-can's standard bus arguments (-i, -c, --bitrate) to any CLI.

    Unset arguments stay None so python-can configuration files and environment
    variables keep working; see :func:`bus_choice_from_args`. ``default`` says what the
    command does without -i/-c, when that is not :func:`bus_choice_from_args`'s order.
    """
    group = parser.add_argument_group(
        "CAN bus",
        default
        or "Default: python-can config/environment if set, else vcan0 if up, else the local "
        f"broker {remote_url()}.",
    )
    group.add_argument(
        "-i",
        "--interface",
        default=None,
        help="python-can interface, e.g. socketcan, virtual, remote",
    )
    group.add_argument(
        "-c",
        "--channel",
        default=None,
        help="channel, e.g. vcan0, can0, or ws://127.0.0.1:54701/ for -i remote",
    )
    group.add_argument(
        "--bitrate",
        type=bitrate,
        default=None,
        help=f"bitrate in bit/s (the truck bus runs at {DEFAULT_BITRATE})",
    )


def _python_can_config() -> dict[str, Any] | None:
    try:
        config = can.util.load_config()
    except can.CanInterfaceNotImplementedError:
        return None
    return dict(config) if config.get("interface") else None


def bus_choice_from_args(args: argparse.Namespace) -> BusChoice:
    """Resolve parsed :func:`add_bus_arguments` arguments into a :class:`BusChoice`."""
    interface = getattr(args, "interface", None)
    channel = getattr(args, "channel", None)
    bitrate = getattr(args, "bitrate", None)
    if interface or channel:
        return BusChoice(interface, channel, bitrate, "command line")
    if _python_can_config() is not None:
        return BusChoice(None, None, bitrate, "python-can configuration or environment")
    choice = default_bus()
    return BusChoice(choice.interface, choice.channel, bitrate, choice.reason)


def check_loopback(interface: str | None, channel: str | None) -> None:
    """Refuse any bus that would carry frames off this host (BusConfigError)."""
    config: dict[str, Any] = {}
    if interface is None or channel is None:
        config = _python_can_config() or {}
    interface = interface or config.get("interface")
    channel = channel if channel is not None else config.get("channel")
    if interface == "udp_multicast":
        raise BusConfigError("udp_multicast leaves the host (default TTL); use remote or vcan")
    if interface == "remote":
        url = urlparse(str(channel)) if channel else None
        if url is None or url.hostname not in _LOOPBACK_NAMES:
            raise BusConfigError(f"remote channel {channel!r} is not a loopback address")
        try:
            port = url.port
        except ValueError:  # not a number, or beyond 65535
            port = 0
        if port is not None and not 1 <= port <= 65535:
            # python-can-remote hands the URL to http.client, whose InvalidURL is no
            # can.CanError (a traceback); 99999 read as a broker that is not running
            raise BusConfigError(
                f"remote channel {channel!r}: the port must be a number within 1-65535 "
                "(ws://127.0.0.1:PORT/)"
            )


@contextlib.contextmanager
def open_bus(choice: BusChoice, **kwargs: Any) -> Iterator[can.BusABC]:
    """Open the chosen bus as a context manager; it is shut down on exit.

    Extra keyword arguments go to :class:`can.Bus` (e.g. ``receive_own_messages``).
    Failures to open end as one BusConfigError line.
    """
    check_loopback(choice.interface, choice.channel)
    if choice.bitrate is not None:
        kwargs.setdefault("bitrate", choice.bitrate)
    try:
        bus = can.Bus(interface=choice.interface, channel=choice.channel, **kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        hint = ""
        if choice.interface == "remote":
            hint = "; is a broker running? start one with `truck-can broker`"
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise BusConfigError(f"cannot open {choice.describe()}: {first}{hint}") from exc
    try:
        yield bus
    finally:
        try:
            bus.shutdown()
        except Exception as exc:
            if not isinstance(exc, (can.CanError, OSError)) and not connection_closed(exc):
                raise
            # a connection the broker already closed cannot be closed cleanly: the bus is
            # gone either way, so mark it shut down (no "not properly shut down" warning)
            can.BusABC.shutdown(bus)


def connection_closed(exc: BaseException) -> bool:
    """Whether ``exc`` is python-can-remote's closed connection (the broker went away).

    Its ``WebsocketClosed`` is a plain Exception, not a can.CanError, and nothing sent or
    received on that connection can recover. Looked up in ``sys.modules``: when
    python-can-remote was never imported, no bus of it can have raised."""
    module = sys.modules.get("can_remote.websocket")
    closed = getattr(module, "WebsocketClosed", None)
    return isinstance(closed, type) and isinstance(exc, closed)


def open_bus_from_args(
    args: argparse.Namespace, **kwargs: Any
) -> contextlib.AbstractContextManager[can.BusABC]:
    """``with open_bus_from_args(args) as bus:`` for a CLI that called add_bus_arguments."""
    return open_bus(bus_choice_from_args(args), **kwargs)


# ---------------------------------------------------------------------------------------
# Local broker


def free_port(host: str = LOOPBACK_HOST) -> int:
    """A TCP port that was free on ``host`` a moment ago (bind port 0 and ask)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def _accepts(host: str, port: int, timeout_s: float) -> bool:
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False


class Broker:
    """A python-can-remote broker serving one ``virtual`` channel on 127.0.0.1 only.

    Runs ``python -m can_remote -i virtual -c <channel> -H 127.0.0.1 -p <port>`` as a
    subprocess. ``port=0`` picks a free port. Use as a context manager::

        with Broker() as broker:
            with open_bus(BusChoice("remote", broker.url, None, "test")) as bus: ...
    """

    def __init__(
        self,
        *,
        channel: str = DEFAULT_BROKER_CHANNEL,
        port: int = 0,
        startup_timeout_s: float = 15.0,
    ) -> None:
        self.channel = channel
        self.port = port or free_port()
        self.startup_timeout_s = startup_timeout_s
        self._proc: subprocess.Popen[bytes] | None = None
        self._log: IO[bytes] | None = None

    @property
    def url(self) -> str:
        return remote_url(self.port)

    @property
    def choice(self) -> BusChoice:
        return BusChoice("remote", self.url, None, f"local broker on port {self.port}")

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def start(self) -> Broker:
        """Start the broker and wait until it accepts connections (BrokerError if not)."""
        if self.running:
            return self
        if _accepts(LOOPBACK_HOST, self.port, 0.2):
            raise BrokerError(f"port {self.port} on {LOOPBACK_HOST} is already in use")
        self._log = tempfile.TemporaryFile()  # noqa: SIM115 - lives as long as the broker
        cmd = [
            sys.executable,
            "-m",
            "can_remote",
            "-i",
            "virtual",
            "-c",
            self.channel,
            "-H",
            LOOPBACK_HOST,
            "-p",
            str(self.port),
        ]
        # its own process group, ended with this process: a terminal's Ctrl-C reaches the
        # command that started it, which stops its nodes before the broker (dbc.children)
        self._proc = subprocess.Popen(
            guarded(cmd), stdout=self._log, stderr=subprocess.STDOUT, **popen_kwargs()
        )
        deadline = time.monotonic() + self.startup_timeout_s
        while time.monotonic() < deadline:
            if self._proc.poll() is not None:
                detail = self._log_tail()
                self.stop()
                raise BrokerError(f"broker exited at start-up: {detail}")
            if _accepts(LOOPBACK_HOST, self.port, 0.2):
                return self
            time.sleep(0.05)
        self.stop()
        raise BrokerError(f"broker did not accept connections within {self.startup_timeout_s} s")

    def _log_tail(self) -> str:
        if self._log is None:
            return ""
        self._log.seek(0)
        lines = self._log.read().decode(errors="replace").strip().splitlines()
        return lines[-1] if lines else "no output"

    def stop(self, timeout_s: float = 5.0) -> None:
        """Terminate the broker (SIGTERM, then SIGKILL after ``timeout_s``)."""
        proc, self._proc = self._proc, None
        if proc is not None and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=timeout_s)
        if self._log is not None:
            self._log.close()
            self._log = None

    def __enter__(self) -> Broker:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


# ---------------------------------------------------------------------------------------
# Never-fatal send / receive


@dataclass(slots=True)
class BusCounters:
    """Send and receive outcomes; ``last_error`` is the latest failure as one line."""

    sent: int = 0
    send_failed: int = 0
    buffer_full: int = 0
    bus_off: int = 0
    received: int = 0
    error_frames: int = 0
    receive_failed: int = 0
    last_error: str = ""


_BUFFER_FULL_ERRNOS = frozenset({errno.ENOBUFS, errno.EAGAIN})
_BUS_OFF_ERRNOS = frozenset({errno.ENETDOWN, errno.ENETUNREACH, errno.ENXIO})


def _errno_of(exc: BaseException) -> int | None:
    code = getattr(exc, "error_code", None)
    if isinstance(code, int):
        return code
    cause = exc.__cause__ or exc.__context__
    if isinstance(cause, OSError):
        return cause.errno
    return exc.errno if isinstance(exc, OSError) else None


class SafeBus:
    """Wraps a bus so send/recv failures are counted and reported, never raised.

    ``send`` returns False on failure (buffer full, bus-off, any can.CanError or OSError);
    ``recv`` returns None on failure and counts error frames (they are still returned, so
    a decoder can count them too).

    A connection the broker closed (:func:`connection_closed`) is different: it never
    comes back. ``lost`` then names it in one line, and from then on ``send`` returns
    False and ``recv`` None at once, so a node's loop can stop on ``lost`` and still write
    what it has.
    """

    def __init__(self, bus: can.BusABC, *, send_timeout_s: float | None = 0.0) -> None:
        self.bus = bus
        self.send_timeout_s = send_timeout_s
        self.counters = BusCounters()
        #: why the bus is gone for good ("the broker closed the connection (...)"), or None
        self.lost: str | None = None

    def _lose(self, exc: Exception) -> None:
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        self.lost = f"the broker closed the connection ({detail})"
        self.counters.last_error = f"lost: {type(exc).__name__}: {detail[:160]}"

    def send(self, msg: can.Message) -> bool:
        counters = self.counters
        if self.lost is not None:
            counters.send_failed += 1
            return False
        try:
            self.bus.send(msg, timeout=self.send_timeout_s)
        except Exception as exc:
            if not isinstance(exc, (can.CanError, OSError)):
                if not connection_closed(exc):
                    raise
                counters.send_failed += 1
                self._lose(exc)
                return False
            counters.send_failed += 1
            code = _errno_of(exc)
            text = str(exc).lower()
            if code in _BUFFER_FULL_ERRNOS or "buffer" in text or "queue full" in text:
                counters.buffer_full += 1
            elif code in _BUS_OFF_ERRNOS or "bus-off" in text or "bus off" in text:
                counters.bus_off += 1
            counters.last_error = f"send: {type(exc).__name__}: {str(exc).strip()[:160]}"
            return False
        counters.sent += 1
        return True

    def recv(self, timeout_s: float | None = 0.0) -> can.Message | None:
        if self.lost is not None:
            return None
        try:
            msg = self.bus.recv(timeout=timeout_s)
        except Exception as exc:
            if not isinstance(exc, (can.CanError, OSError)):
                if not connection_closed(exc):
                    raise
                self.counters.receive_failed += 1
                self._lose(exc)
                return None
            self.counters.receive_failed += 1
            self.counters.last_error = f"recv: {type(exc).__name__}: {str(exc).strip()[:160]}"
            return None
        if msg is not None:
            self.counters.received += 1
            if msg.is_error_frame:
                self.counters.error_frames += 1
        return msg

    def report(self) -> str:
        """One line for logs: counters and the last error."""
        c = self.counters
        line = (
            f"sent={c.sent} send_failed={c.send_failed} (buffer_full={c.buffer_full} "
            f"bus_off={c.bus_off}) received={c.received} error_frames={c.error_frames} "
            f"receive_failed={c.receive_failed}"
        )
        line = f"{line} last_error={c.last_error!r}" if c.last_error else line
        return f"{line} lost={self.lost!r}" if self.lost is not None else line
