"""Bus opening, loopback rule, default bus choice, broker lifecycle, never-fatal send/recv."""

from __future__ import annotations

import argparse
import errno
import socket
from pathlib import Path

import can
import pytest

import dbc.bus as bus_module
from dbc import (
    Broker,
    BusChoice,
    SafeBus,
    add_bus_arguments,
    bus_choice_from_args,
    check_loopback,
    create_eec1,
    default_bus,
    free_port,
    open_bus,
    socketcan_up,
)
from dbc.errors import BrokerError, BusConfigError, CanInterfaceError


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)
    return parser.parse_args(argv)


def test_command_line_arguments_win() -> None:
    choice = bus_choice_from_args(_parse(["-i", "virtual", "-c", "bench", "--bitrate", "250000"]))
    assert (choice.interface, choice.channel, choice.bitrate) == ("virtual", "bench", 250000)
    assert choice.reason == "command line"


def test_unset_arguments_stay_none_for_python_can_config(monkeypatch: pytest.MonkeyPatch) -> None:
    args = _parse([])
    assert (args.interface, args.channel, args.bitrate) == (None, None, None)
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    choice = bus_choice_from_args(args)
    assert (choice.interface, choice.channel) == (None, None)
    assert "configuration" in choice.reason
    with open_bus(choice) as bus:  # None passed through: python-can reads the environment
        assert "from-env" in bus.channel_info


def test_default_is_the_broker_without_vcan0(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(bus_module, "_python_can_config", lambda: None)
    monkeypatch.setattr(bus_module, "socketcan_up", lambda name="vcan0": False)
    choice = bus_choice_from_args(_parse([]))
    assert (choice.interface, choice.channel) == ("remote", "ws://127.0.0.1:54701/")
    assert "vcan0" in choice.reason
    monkeypatch.setattr(bus_module, "socketcan_up", lambda name="vcan0": True)
    assert default_bus() == BusChoice("socketcan", "vcan0", None, "vcan0 exists and is up")


def test_socketcan_up_reads_sysfs(tmp_path: Path) -> None:
    (tmp_path / "vcan0").mkdir()
    (tmp_path / "vcan0" / "type").write_text("280\n")
    (tmp_path / "vcan0" / "flags").write_text("0x40c1\n")
    assert socketcan_up("vcan0", tmp_path)
    (tmp_path / "vcan0" / "flags").write_text("0x40c0\n")  # down
    assert not socketcan_up("vcan0", tmp_path)
    (tmp_path / "vcan0" / "type").write_text("1\n")  # ethernet, not CAN
    assert not socketcan_up("vcan0", tmp_path)
    assert not socketcan_up("vcan9", tmp_path)


@pytest.mark.parametrize(
    ("interface", "channel"),
    [
        ("remote", "ws://192.168.1.20:54701/"),
        ("remote", "ws://example.com:54701/"),
        ("remote", None),
        ("udp_multicast", "239.74.163.2"),
    ],
)
def test_frames_never_leave_the_host(interface: str, channel: str | None) -> None:
    with pytest.raises(BusConfigError):
        check_loopback(interface, channel)
    with pytest.raises(CanInterfaceError), open_bus(BusChoice(interface, channel, None, "t")):
        pass


@pytest.mark.parametrize("port", ["abc", "99999", "-1", "1.5"])
def test_a_remote_port_that_is_no_port_is_one_line(port: str) -> None:
    """python-can-remote hands the URL to http.client, whose InvalidURL ('nonnumeric port')
    is no can.CanError: ecu run, plant-sim node, hil rehearse and the flood tool ended in
    a traceback; a port beyond 65535 read as a broker that is not running."""
    channel = f"ws://127.0.0.1:{port}/"
    message = (
        f"remote channel '{channel}': the port must be a number within 1-65535 "
        "(ws://127.0.0.1:PORT/)"
    )
    with pytest.raises(BusConfigError) as err:
        check_loopback("remote", channel)
    assert str(err.value) == message
    with pytest.raises(BusConfigError) as err, open_bus(BusChoice("remote", channel, None, "t")):
        pass
    assert str(err.value) == message


def test_loopback_remote_and_local_interfaces_pass() -> None:
    for interface, channel in [
        ("remote", "ws://127.0.0.1:54701/"),
        ("remote", "ws://localhost:1/"),
        ("socketcan", "vcan0"),
        ("virtual", "x"),
    ]:
        check_loopback(interface, channel)


def test_open_bus_is_a_context_manager_and_shuts_down() -> None:
    with open_bus(BusChoice("virtual", "ctx-test", None, "test")) as bus:
        assert isinstance(bus, can.BusABC)
    with pytest.raises(can.CanOperationError):
        bus.send(
            create_eec1(driver_demand_torque_pct=0, actual_engine_torque_pct=0, engine_speed_rpm=0)
        )


def test_no_broker_is_one_clear_error() -> None:
    port = free_port()
    choice = BusChoice("remote", f"ws://127.0.0.1:{port}/", None, "test")
    with pytest.raises(BusConfigError, match="start one with `truck-can broker`"), open_bus(choice):
        pass


def test_broker_starts_on_loopback_serves_and_stops() -> None:
    with Broker(channel="broker-test") as broker:
        assert broker.running
        assert broker.url == f"ws://127.0.0.1:{broker.port}/"
        with open_bus(broker.choice) as a, open_bus(broker.choice) as b:
            msg = create_eec1(
                driver_demand_torque_pct=1, actual_engine_torque_pct=2, engine_speed_rpm=3
            )
            assert SafeBus(a).send(msg)
            got = b.recv(timeout=5.0)
            assert got is not None and got.arbitration_id == msg.arbitration_id
            assert bytes(got.data) == bytes(msg.data)
        with pytest.raises(BrokerError, match="already in use"):
            Broker(port=broker.port).start()
    assert not broker.running
    with socket.socket() as probe:
        assert probe.connect_ex(("127.0.0.1", broker.port)) != 0


class _FailingBus(can.BusABC):
    def __init__(self, exc: Exception) -> None:
        self._exc = exc
        super().__init__(channel="failing")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise self._exc

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        raise self._exc


def _raised_while_handling(cause: OSError) -> can.CanOperationError:
    """A driver's CanError raised inside its ``except OSError`` (implicit chaining)."""
    try:
        raise cause
    except OSError:
        try:
            raise can.CanOperationError("Failed to transmit")
        except can.CanOperationError as exc:
            return exc


@pytest.mark.parametrize(
    ("exc", "counter"),
    [
        (
            can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS),
            "buffer_full",
        ),
        (can.CanOperationError("Transmit buffer full"), "buffer_full"),
        (can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN), "bus_off"),
        (can.CanOperationError("controller is bus-off"), "bus_off"),
        (can.CanOperationError("virtual bus: queue full"), "buffer_full"),
        (can.CanOperationError("controller went bus off"), "bus_off"),
        (_raised_while_handling(OSError(errno.ENOBUFS, "No buffer space")), "buffer_full"),
        (can.CanOperationError("something else"), None),
        (ConnectionResetError("broker went away"), None),
    ],
)
def test_send_failures_are_counted_never_raised(exc: Exception, counter: str | None) -> None:
    bus = _FailingBus(exc)
    safe = SafeBus(bus)
    msg = create_eec1(driver_demand_torque_pct=0, actual_engine_torque_pct=0, engine_speed_rpm=0)
    assert safe.send(msg) is False
    assert safe.send(msg) is False
    assert safe.counters.send_failed == 2
    if counter is not None:
        assert getattr(safe.counters, counter) == 2
    assert safe.recv(0.0) is None
    assert safe.counters.receive_failed == 1
    assert "send_failed=2" in safe.report() and safe.counters.last_error
    bus.shutdown()


def test_error_frames_are_counted_and_passed_on() -> None:
    with (
        open_bus(BusChoice("virtual", "err-test", None, "t")) as tx,
        open_bus(BusChoice("virtual", "err-test", None, "t")) as rx,
    ):
        tx.send(can.Message(is_error_frame=True, arbitration_id=0x20000004, data=bytes(8)))
        safe = SafeBus(rx)
        got = safe.recv(1.0)
        assert got is not None and got.is_error_frame
        assert safe.counters.error_frames == 1


def test_a_closed_broker_connection_is_lost_for_good_in_one_line() -> None:
    """python-can-remote's WebsocketClosed is no CanError: SafeBus names the loss once and
    from then on neither waits nor raises, so a node can stop and still write its files."""
    from can_remote.websocket import WebsocketClosed

    bus = _FailingBus(WebsocketClosed(1006, "Socket closed unexpectedly"))
    safe = SafeBus(bus)
    assert safe.lost is None
    assert safe.recv(0.5) is None
    assert safe.lost == (
        "the broker closed the connection (Status: 1006, reason: Socket closed unexpectedly)"
    )
    msg = create_eec1(driver_demand_torque_pct=0, actual_engine_torque_pct=0, engine_speed_rpm=0)
    assert safe.send(msg) is False and safe.recv(5.0) is None  # at once: no 5 s wait
    assert safe.counters.send_failed == 1 and safe.counters.receive_failed == 1
    assert "lost='the broker closed the connection" in safe.report()
    bus.shutdown()


def test_frames_sent_and_received_are_counted() -> None:
    with (
        open_bus(BusChoice("virtual", "count-test", None, "t")) as tx,
        open_bus(BusChoice("virtual", "count-test", None, "t")) as rx,
    ):
        sender, receiver = SafeBus(tx), SafeBus(rx)
        msg = create_eec1(
            driver_demand_torque_pct=0, actual_engine_torque_pct=0, engine_speed_rpm=0
        )
        assert sender.send(msg) and sender.send(msg)
        assert receiver.recv(1.0) is not None and receiver.recv(1.0) is not None
        assert receiver.recv(0.0) is None  # nothing more: not counted
        assert sender.counters.sent == 2 and sender.counters.send_failed == 0
        assert receiver.counters.received == 2
        assert "sent=2" in sender.report() and "received=2" in receiver.report()


def test_a_connection_closed_under_a_send_is_lost_for_good_too() -> None:
    from can_remote.websocket import WebsocketClosed

    bus = _FailingBus(WebsocketClosed(1006, "Socket closed unexpectedly"))
    safe = SafeBus(bus)
    msg = create_eec1(driver_demand_torque_pct=0, actual_engine_torque_pct=0, engine_speed_rpm=0)
    assert safe.send(msg) is False
    assert safe.lost is not None and "1006" in safe.lost
    assert safe.recv(5.0) is None and safe.counters.receive_failed == 0  # not even asked
    bus.shutdown()


def test_an_unknown_failure_of_the_bus_driver_is_not_swallowed() -> None:
    bus = _FailingBus(TypeError("a bug, not a bus failure"))
    safe = SafeBus(bus)
    with pytest.raises(TypeError, match="a bug"):
        safe.recv(0.0)
    assert safe.lost is None
    bus.shutdown()


@pytest.mark.parametrize("value", ["-5", "0", "1", "9999", "2000000", "250k"])
def test_a_nonsense_bitrate_is_an_argument_error(
    value: str, capsys: pytest.CaptureFixture[str]
) -> None:
    parser = argparse.ArgumentParser(prog="node")
    add_bus_arguments(parser)
    with pytest.raises(SystemExit) as stop:
        parser.parse_args(["--bitrate", value])
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("node: error: argument --bitrate: must be") and repr(value) in err
    assert parser.parse_args(["--bitrate", "500000"]).bitrate == 500_000
    assert parser.parse_args(["--bitrate", "10000"]).bitrate == 10_000  # the lowest


@pytest.mark.parametrize("value", ["0", "-1", "70000", "http"])
def test_the_broker_port_must_be_a_tcp_port(value: str, capsys: pytest.CaptureFixture[str]) -> None:
    from dbc.__main__ import main

    with pytest.raises(SystemExit) as stop:
        main(["broker", "-p", value])
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "broker: error: argument -p/--port: " in err and repr(value) in err


def test_an_output_folder_is_tried_not_judged_by_its_mode_bits(tmp_path: Path) -> None:
    from dbc.files import file_refuses_writes, folder_refuses_files

    assert folder_refuses_files(tmp_path) is None
    assert list(tmp_path.iterdir()) == []  # the probe file is gone
    existing = tmp_path / "kept.txt"
    existing.write_text("data")
    assert file_refuses_writes(existing) is None
    assert existing.read_text() == "data"  # opened, nothing written
    if Path("/proc/self").is_dir():  # Linux: no file can be made in /proc, even as root
        assert folder_refuses_files(Path("/proc")) == (
            "/proc does not take new files (No such file or directory)"
        )
