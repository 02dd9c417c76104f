"""J1939-81 address claiming: the NAME's layout, the claimer's answers, the claiming bus."""

from __future__ import annotations

import can
import pytest

from dbc.j1939 import (
    CLAIM_WAIT_S,
    NULL_ADDRESS,
    PGN_ADDRESS_CLAIMED,
    AddressClaimer,
    ClaimingBus,
    J1939Name,
    address_claimed_frame,
    is_network_management,
    request_frame,
)

OURS = J1939Name(identity_number=0x5A, manufacturer_code=0)


def test_the_name_packs_its_fields_where_j1939_81_puts_them() -> None:
    name = J1939Name(
        identity_number=0x1ABCDE,
        manufacturer_code=0x7FE,
        ecu_instance=5,
        function_instance=0x13,
        function=0x81,
        vehicle_system=0x55,
        vehicle_system_instance=0xA,
        industry_group=3,
        arbitrary_address_capable=1,
    )
    v = name.value
    assert v & 0x1FFFFF == 0x1ABCDE  # bits 0-20
    assert v >> 21 & 0x7FF == 0x7FE  # 21-31
    assert v >> 32 & 0x7 == 5 and v >> 35 & 0x1F == 0x13  # 32-34, 35-39
    assert v >> 40 & 0xFF == 0x81 and v >> 48 & 1 == 0  # 40-47, reserved 48
    assert v >> 49 & 0x7F == 0x55 and v >> 56 & 0xF == 0xA  # 49-55, 56-59
    assert v >> 60 & 0x7 == 3 and v >> 63 == 1  # 60-62, 63
    assert J1939Name.from_value(v) == name
    assert name.to_bytes() == v.to_bytes(8, "little")
    # the ECU's default: on-highway, function not specified, identity 0x5A
    assert OURS.to_bytes().hex().upper() == "5A00000000FF0010"


@pytest.mark.parametrize(
    "kwargs", [{"identity_number": 1 << 21}, {"manufacturer_code": -1}, {"function": 256}]
)
def test_a_name_field_out_of_its_bits_is_refused(kwargs: dict[str, int]) -> None:
    with pytest.raises(ValueError, match="J1939 NAME"):
        J1939Name(**{"identity_number": 0, "manufacturer_code": 0, **kwargs})


def test_the_reserved_bit_must_be_clear() -> None:
    with pytest.raises(ValueError, match="bit 48 is reserved"):
        J1939Name.from_value(1 << 48)


def test_frames_are_pdu1_at_priority_6() -> None:
    claim = address_claimed_frame(OURS, 0x5A)
    assert claim.arbitration_id == 0x18EEFF5A and claim.is_extended_id
    assert request_frame(PGN_ADDRESS_CLAIMED, 0xFF, 0xF9).arbitration_id == 0x18EAFFF9
    assert request_frame(PGN_ADDRESS_CLAIMED, 0xFF, 0xF9).data == b"\x00\xee\x00"
    assert is_network_management(claim)
    assert not is_network_management(can.Message(arbitration_id=0x0CF00400, data=b"\0" * 8))
    assert not is_network_management(
        can.Message(arbitration_id=0x0EE, data=b"\0" * 8, is_extended_id=False)
    )


def test_a_request_for_address_claimed_is_answered_once_claiming() -> None:
    claimer = AddressClaimer(OURS, 0x5A)
    global_request = request_frame(PGN_ADDRESS_CLAIMED, 0xFF, 0xF9)
    assert claimer.on_frame(global_request) == []  # not claiming yet: silent
    claimer.claim(0.0)
    (answer,) = claimer.on_frame(global_request)
    assert answer.arbitration_id == 0x18EEFF5A and bytes(answer.data) == OURS.to_bytes()
    assert len(claimer.on_frame(request_frame(PGN_ADDRESS_CLAIMED, 0x5A, 0xF9))) == 1
    assert claimer.on_frame(request_frame(PGN_ADDRESS_CLAIMED, 0x03, 0xF9)) == []  # not ours
    assert claimer.on_frame(request_frame(0xFEE5, 0xFF, 0xF9)) == []  # another PGN
    assert claimer.requests_answered == 2


def test_the_lower_name_keeps_the_address_and_the_higher_goes_quiet() -> None:
    claimer = AddressClaimer(OURS, 0x5A)
    claimer.claim(0.0)
    assert not claimer.may_send(CLAIM_WAIT_S - 0.01) and claimer.may_send(CLAIM_WAIT_S)
    weaker = J1939Name(identity_number=0x5B, manufacturer_code=0)
    (again,) = claimer.on_frame(address_claimed_frame(weaker, 0x5A))
    assert again.arbitration_id == 0x18EEFF5A and claimer.lost is None  # ours: claimed again
    echo = address_claimed_frame(OURS, 0x5A)
    echo.is_rx = False  # an interface handing our own frame back
    assert claimer.on_frame(echo) == [] and claimer.lost is None
    assert claimer.on_frame(address_claimed_frame(J1939Name(0, 0), 0x5B)) == []  # other SA
    stronger = J1939Name(identity_number=0x01, manufacturer_code=0)
    (cannot,) = claimer.on_frame(address_claimed_frame(stronger, 0x5A))
    assert cannot.arbitration_id == 0x18EEFF00 | NULL_ADDRESS  # Cannot Claim, our NAME
    assert bytes(cannot.data) == OURS.to_bytes()
    assert claimer.lost is not None and "0x5a" in claimer.lost
    assert not claimer.may_send(10.0)
    (still,) = claimer.on_frame(request_frame(PGN_ADDRESS_CLAIMED, 0xFF, 0xF9))
    assert still.arbitration_id == 0x18EEFFFE  # asked again: still cannot claim


class _FakeBus:
    def __init__(self, inbox: list[can.Message]) -> None:
        self.inbox = inbox
        self.sent: list[can.Message] = []
        self.lost: str | None = None
        self.counters = None

    def recv(self, timeout_s: float | None = 0.0) -> can.Message | None:
        return self.inbox.pop(0) if self.inbox else None

    def send(self, msg: can.Message) -> bool:
        self.sent.append(msg)
        return True


def test_the_claiming_bus_answers_for_the_loop_and_sends_nothing_once_lost() -> None:
    data = can.Message(arbitration_id=0x0CF00400, data=b"\0" * 8)
    inner = _FakeBus([request_frame(PGN_ADDRESS_CLAIMED, 0xFF, 0xF9), data])
    clock = iter([0.0, 0.0, 0.1, 0.3, 0.3]).__next__
    bus = ClaimingBus(inner, AddressClaimer(OURS, 0x5A), clock)
    assert bus.claim()  # the claim, then 250 ms with no contender
    assert [m.arbitration_id for m in inner.sent] == [0x18EEFF5A, 0x18EEFF5A]  # + the answer
    assert bus.recv(0.0) is data  # the frame that came in the wait is the loop's first
    inner.inbox = [request_frame(PGN_ADDRESS_CLAIMED, 0xFF, 0xF9), data]
    bus.clock = lambda: 1.0
    assert bus.recv(0.01) is data  # the request answered on the way, the data handed on
    inner.inbox = [address_claimed_frame(J1939Name(1, 0), 0x5A)]
    assert bus.recv(0.0) is None
    assert bus.lost is not None and inner.sent[-1].arbitration_id == 0x18EEFFFE
    assert bus.send(data) is False and bus.suppressed == 1
    assert inner.sent[-1].arbitration_id == 0x18EEFFFE  # nothing after the Cannot Claim


def test_another_node_with_our_own_name_is_a_conflict_not_an_echo() -> None:
    """SocketCAN and python-can do not hand a socket its own frames: a received claim of
    0x5A with our NAME is a second unit left at the same NAME. Neither can win, so this
    one goes quiet (the default NAME is the same for every unit)."""
    claimer = AddressClaimer(OURS, 0x5A)
    claimer.claim(0.0)
    (cannot,) = claimer.on_frame(address_claimed_frame(OURS, 0x5A))
    assert cannot.arbitration_id == 0x18EEFFFE
    assert claimer.lost is not None and "own NAME" in claimer.lost


def test_a_contender_during_the_claim_wait_ends_the_claim() -> None:
    inner = _FakeBus([address_claimed_frame(J1939Name(1, 0), 0x5A)])
    times = iter([0.0, 0.05, 0.05, 0.05])
    bus = ClaimingBus(inner, AddressClaimer(OURS, 0x5A), lambda: next(times))
    assert bus.claim() is False and bus.lost is not None


def test_a_malformed_claim_or_request_is_ignored_not_taken_for_a_contender() -> None:
    """A short Address Claimed frame would read as a tiny NAME that beats ours: the claimer
    must not give its address up to a frame that carries no NAME."""
    claimer = AddressClaimer(OURS, 0x5A)
    claimer.claim(0.0)
    short_claim = can.Message(arbitration_id=0x18EEFF5A, data=b"\x01\x00\x00", is_extended_id=True)
    assert claimer.on_frame(short_claim) == [] and claimer.lost is None
    short_request = can.Message(arbitration_id=0x18EAFFF9, data=b"\x00\xee", is_extended_id=True)
    assert claimer.on_frame(short_request) == [] and claimer.requests_answered == 0


@pytest.mark.parametrize(
    "frame",
    [
        can.Message(arbitration_id=0x19EEFF01, data=bytes(8)),  # data page 1: another PGN
        can.Message(arbitration_id=0x1AEEFF01, data=bytes(8)),  # extended data page set
        can.Message(arbitration_id=0x18EEFF01, is_remote_frame=True, dlc=8),
        can.Message(arbitration_id=0x18EEFF01, is_error_frame=True, data=bytes(8)),
    ],
    ids=["data_page_1", "extended_data_page", "remote", "error"],
)
def test_only_data_page_0_data_frames_are_network_management(frame: can.Message) -> None:
    assert not is_network_management(frame)
    claimer = AddressClaimer(OURS, 0x01)
    claimer.claim(0.0)
    assert claimer.on_frame(frame) == [] and claimer.lost is None


def test_each_contender_beaten_is_counted_for_the_summary() -> None:
    claimer = AddressClaimer(OURS, 0x5A)
    claimer.claim(0.0)
    for identity in (0x5B, 0x5C):
        claimer.on_frame(address_claimed_frame(J1939Name(identity, 0), 0x5A))
    assert claimer.contentions == 2 and claimer.lost is None


def test_frames_from_the_claim_wait_reach_the_loop_in_arrival_order() -> None:
    first = can.Message(arbitration_id=0x0CF00400, data=b"\1" * 8)
    second = can.Message(arbitration_id=0x18F00500, data=b"\2" * 8)
    inner = _FakeBus([first, second])
    ticks = iter(range(100))
    bus = ClaimingBus(inner, AddressClaimer(OURS, 0x5A), lambda: 0.05 * next(ticks))
    assert bus.claim()
    assert bus.recv(0.0) is first and bus.recv(0.0) is second


def test_the_claiming_bus_reports_the_lost_bus_too() -> None:
    inner = _FakeBus([])
    bus = ClaimingBus(inner, AddressClaimer(OURS, 0x5A), lambda: 0.0)
    assert bus.lost is None
    inner.lost = "the broker closed the connection (gone)"
    assert bus.lost == "the broker closed the connection (gone)"


def test_answering_network_management_does_not_stretch_the_loops_wait() -> None:
    """The loop waits in recv until its deadline: a request answered on the way uses up
    part of that wait, so the next inner recv waits only for what is left."""
    data = can.Message(arbitration_id=0x0CF00400, data=b"\0" * 8)
    inner = _FakeBus([request_frame(PGN_ADDRESS_CLAIMED, 0xFF, 0xF9), data])
    asked: list[float | None] = []
    original = inner.recv

    def recv(timeout_s: float | None = 0.0) -> can.Message | None:
        asked.append(timeout_s)
        return original(timeout_s)

    inner.recv = recv  # type: ignore[method-assign]
    now = [10.0]
    claimer = AddressClaimer(OURS, 0x5A)
    claimer.claim(0.0)
    bus = ClaimingBus(inner, claimer, lambda: now[0])
    inner_send = inner.send

    def send(msg: can.Message) -> bool:
        now[0] += 0.004  # answering took 4 ms
        return inner_send(msg)

    inner.send = send  # type: ignore[method-assign]
    assert bus.recv(0.01) is data
    assert asked[0] == 0.01 and asked[1] == pytest.approx(0.006)
