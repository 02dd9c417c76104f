"""Not-available, error, wrong DLC, bad counter, bad checksum, stale: never a number."""

from __future__ import annotations

import pytest

from dbc.codec import (
    ClutchRequestMode,
    ClutchTorqueRequestRecord,
    Eec1Record,
    InputDecoder,
    SignalStatus,
    WheelSpeedRecord,
    create_clutch_torque_request,
    create_eec1,
    create_wheel_speed_hi_res,
    e2e_checksum,
    ecu_decoder,
    load_database,
    next_counter,
    plant_decoder,
)
from dbc.errors import SubscriptionError

EEC1_ID = load_database().message("EEC1").frame_id
REQ_ID = load_database().message("ClutchTorqueRequest").frame_id


def _eec1_bytes(speed_raw: int, demand_raw: int = 0x80) -> bytes:
    return bytes([0xFF, demand_raw, 0x7D, speed_raw & 0xFF, speed_raw >> 8, 0xFF, 0xFF, 0xFF])


def _request(torque_nm: float, counter: int, mode: int = 1) -> bytes:
    return bytes(create_clutch_torque_request(torque_nm=torque_nm, mode=mode, counter=counter).data)


def _assert_missing(value: object, status: SignalStatus) -> None:
    assert value.value is None  # type: ignore[attr-defined]
    assert value.valid is False  # type: ignore[attr-defined]
    assert value.status is status  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    ("speed_raw", "status"),
    [
        (0xFF00, SignalStatus.NOT_AVAILABLE),
        (0xFFFF, SignalStatus.NOT_AVAILABLE),
        (0xFE00, SignalStatus.ERROR),
        (0xFEFF, SignalStatus.ERROR),
        (0xFB00, SignalStatus.OUT_OF_RANGE),
        (0xFDFF, SignalStatus.OUT_OF_RANGE),
    ],
)
def test_two_byte_indicator_ranges_are_missing(speed_raw: int, status: SignalStatus) -> None:
    decoder = ecu_decoder()
    assert decoder.update(EEC1_ID, _eec1_bytes(speed_raw), 0.0) == "EEC1"
    record = decoder.read(Eec1Record, 0.0)
    _assert_missing(record.engine_speed_rpm, status)
    assert record.driver_demand_torque_pct.value == 0x80 - 125  # the rest of the frame is used


@pytest.mark.parametrize(
    ("raw", "status"),
    [
        (0xFF, SignalStatus.NOT_AVAILABLE),
        (0xFE, SignalStatus.ERROR),
        (0xFB, SignalStatus.OUT_OF_RANGE),
    ],
)
def test_one_byte_indicator_ranges_are_missing(raw: int, status: SignalStatus) -> None:
    decoder = ecu_decoder()
    decoder.update(EEC1_ID, _eec1_bytes(8000, demand_raw=raw), 0.0)
    record = decoder.read(Eec1Record, 0.0)
    _assert_missing(record.driver_demand_torque_pct, status)
    assert record.engine_speed_rpm.value == 1000.0


def test_largest_valid_raw_is_a_number() -> None:
    decoder = ecu_decoder()
    decoder.update(EEC1_ID, _eec1_bytes(0xFAFF, demand_raw=0xFA), 0.0)
    record = decoder.read(Eec1Record, 0.0)
    assert record.engine_speed_rpm.value == 8031.875
    assert record.driver_demand_torque_pct.value == 125


def test_not_available_replaces_the_previous_value() -> None:
    decoder = ecu_decoder()
    decoder.update(EEC1_ID, _eec1_bytes(8000), 0.0)
    decoder.update(EEC1_ID, _eec1_bytes(0xFFFF), 0.01)
    _assert_missing(decoder.read(Eec1Record, 0.01).engine_speed_rpm, SignalStatus.NOT_AVAILABLE)


@pytest.mark.parametrize("length", [0, 1, 7, 9, 64])
def test_wrong_length_is_rejected_whole(length: int) -> None:
    decoder = ecu_decoder()
    data = (_eec1_bytes(8000) * 8)[:length]
    assert decoder.update(EEC1_ID, data, 0.0) is None
    assert decoder.counters.wrong_length == 1
    record = decoder.read(Eec1Record, 0.0)
    _assert_missing(record.engine_speed_rpm, SignalStatus.NEVER_RECEIVED)


def test_wrong_length_keeps_the_last_valid_value() -> None:
    decoder = ecu_decoder()
    decoder.update(EEC1_ID, _eec1_bytes(8000), 0.0)
    decoder.update(EEC1_ID, _eec1_bytes(16000)[:7], 0.01)
    record = decoder.read(Eec1Record, 0.01)
    assert record.engine_speed_rpm.value == 1000.0
    assert record.engine_speed_rpm.age_s == pytest.approx(0.01)
    assert record.health.rejected == 1


def test_bad_checksum_rejects_the_request_and_keeps_the_last_valid_one() -> None:
    decoder = plant_decoder()
    _assert_missing(
        decoder.read(ClutchTorqueRequestRecord, 0.0).clutch_torque_req_nm,
        SignalStatus.NEVER_RECEIVED,
    )
    bad = bytearray(_request(1000.0, 0))
    bad[0] ^= 0x01
    assert decoder.update(REQ_ID, bytes(bad), 0.0) is None
    _assert_missing(
        decoder.read(ClutchTorqueRequestRecord, 0.0).clutch_torque_req_nm,
        SignalStatus.NEVER_RECEIVED,
    )
    assert decoder.update(REQ_ID, _request(1000.0, 1), 0.01) == "ClutchTorqueRequest"
    corrupted = bytearray(_request(3000.0, 2))
    corrupted[2] ^= 0x10  # payload bit flip, CRC left as sent
    assert decoder.update(REQ_ID, bytes(corrupted), 0.02) is None
    record = decoder.read(ClutchTorqueRequestRecord, 0.02)
    assert record.clutch_torque_req_nm.value == 1000.0
    assert decoder.counters.checksum_errors == 2


def test_checksum_covers_the_data_id() -> None:
    data = _request(1000.0, 0)
    assert data[0] == e2e_checksum(0x5A03, data[1:])
    assert data[0] != e2e_checksum(0x5A04, data[1:])


def test_invalid_counter_value_and_repeated_counter_are_rejected() -> None:
    decoder = plant_decoder()
    frame = bytearray(_request(500.0, 14))
    frame[1] = (frame[1] & 0xF0) | 0x0F  # counter 15 is invalid
    frame[0] = e2e_checksum(0x5A03, bytes(frame[1:]))
    assert decoder.update(REQ_ID, bytes(frame), 0.0) is None
    _assert_missing(
        decoder.read(ClutchTorqueRequestRecord, 0.0).clutch_torque_req_nm,
        SignalStatus.NEVER_RECEIVED,
    )
    assert decoder.update(REQ_ID, _request(500.0, 4), 0.01) is not None
    assert decoder.update(REQ_ID, _request(900.0, 4), 0.02) is None  # frozen counter
    assert decoder.read(ClutchTorqueRequestRecord, 0.02).clutch_torque_req_nm.value == 500.0
    assert decoder.counters.counter_rejected == 2


def test_counter_faults_debounce_over_five_frames_then_invalidate() -> None:
    decoder = plant_decoder()
    t = 0.0
    decoder.update(REQ_ID, _request(700.0, 0), t)
    counter = 0
    for _ in range(4):  # four jumps: data still used, score 4
        counter = (counter + 2) % 15
        t += 0.01
        assert decoder.update(REQ_ID, _request(700.0, counter), t) is not None
        assert decoder.read(ClutchTorqueRequestRecord, t).clutch_torque_req_nm.valid
    counter = (counter + 2) % 15
    t += 0.01
    decoder.update(REQ_ID, _request(701.0, counter), t)  # fifth fault: invalid
    record = decoder.read(ClutchTorqueRequestRecord, t)
    _assert_missing(record.clutch_torque_req_nm, SignalStatus.COUNTER_FAULT)
    assert record.mode is None
    assert not record.health.fresh
    counter = next_counter(counter)
    t += 0.01
    decoder.update(REQ_ID, _request(702.0, counter), t)  # one good frame: score 4 again
    assert decoder.read(ClutchTorqueRequestRecord, t).clutch_torque_req_nm.value == 702.0
    counter = (counter + 2) % 15
    t += 0.01
    decoder.update(REQ_ID, _request(703.0, counter), t)  # one jump more: 5, invalid again
    record = decoder.read(ClutchTorqueRequestRecord, t)
    _assert_missing(record.clutch_torque_req_nm, SignalStatus.COUNTER_FAULT)


def test_wheel_speed_counter_is_checked_too() -> None:
    decoder = ecu_decoder()
    a = create_wheel_speed_hi_res(left_radps=1.0, right_radps=1.0, counter=3)
    b = create_wheel_speed_hi_res(left_radps=2.0, right_radps=2.0, counter=3)
    assert decoder.update_message(a, 0.0) == "WheelSpeedHiRes"
    assert decoder.update_message(b, 0.01) is None
    assert decoder.read(WheelSpeedRecord, 0.01).wheel_speed_left_radps.value == 1.0


@pytest.mark.parametrize("mode", range(2, 16))
def test_reserved_modes_reject_the_request(mode: int) -> None:
    frame = bytearray(_request(100.0, 0))
    frame[1] = (frame[1] & 0x0F) | (mode << 4)
    frame[0] = e2e_checksum(0x5A03, bytes(frame[1:]))
    decoder = plant_decoder()
    assert decoder.update(REQ_ID, bytes(frame), 0.0) is None
    assert decoder.counters.invalid_content == 1


def test_controlled_request_without_torque_is_rejected() -> None:
    frame = bytearray(_request(100.0, 0))
    frame[2:4] = b"\xff\xff"
    frame[0] = e2e_checksum(0x5A03, bytes(frame[1:]))
    decoder = plant_decoder()
    assert decoder.update(REQ_ID, bytes(frame), 0.0) is None


def test_stale_after_ten_periods_by_default_and_configurable() -> None:
    decoder = ecu_decoder()
    decoder.update(EEC1_ID, _eec1_bytes(8000), 1.0)
    assert decoder.read(Eec1Record, 1.1).engine_speed_rpm.value == 1000.0
    stale = decoder.read(Eec1Record, 1.1001)
    _assert_missing(stale.engine_speed_rpm, SignalStatus.STALE)
    assert stale.engine_speed_rpm.age_s == pytest.approx(0.1001)
    assert not stale.health.fresh
    quick = InputDecoder(["EEC1"], timeout_periods=3)
    quick.update(EEC1_ID, _eec1_bytes(8000), 0.0)
    assert quick.read(Eec1Record, 0.03).engine_speed_rpm.valid
    _assert_missing(quick.read(Eec1Record, 0.031).engine_speed_rpm, SignalStatus.STALE)


def test_stale_request_restarts_counter_tracking() -> None:
    decoder = plant_decoder()
    decoder.update(REQ_ID, _request(100.0, 5), 0.0)
    assert decoder.update(REQ_ID, _request(200.0, 5), 1.0) is not None  # after a timeout
    assert decoder.counters.counter_rejected == 0


def test_unknown_foreign_and_unsubscribed_ids_are_counted_and_ignored() -> None:
    decoder = ecu_decoder()
    assert decoder.update(0x18FEF100, bytes(8), 0.0) is None  # CCVS: not in our DBC
    assert decoder.update(EEC1_ID ^ 0x01, _eec1_bytes(8000), 0.0) is None  # EEC1 from 0x01
    assert decoder.update(EEC1_ID & 0x7FF, _eec1_bytes(8000), 0.0, is_extended_id=False) is None
    assert decoder.update(REQ_ID, _request(1.0, 0), 0.0) is None  # ECU does not read it
    assert decoder.update(EEC1_ID, b"", 0.0, is_error_frame=True) is None
    c = decoder.counters
    assert (c.unknown_id, c.not_subscribed, c.error_frames, c.accepted) == (3, 1, 1, 0)
    assert decoder.update((EEC1_ID & 0x03FFFFFF) | (7 << 26), _eec1_bytes(8000), 0.0) == "EEC1"


def test_sim_truth_subscription_needs_explicit_permission() -> None:
    with pytest.raises(SubscriptionError, match="simulation truth"):
        InputDecoder(["EEC1", "SimTruthBacklash"])
    InputDecoder(["SimTruthBacklash"], allow_sim_truth=True)
    with pytest.raises(SubscriptionError):
        InputDecoder(["NoSuchMessage"])
    with pytest.raises(SubscriptionError):
        ecu_decoder().read(ClutchTorqueRequestRecord, 0.0)


def test_pass_through_mode_decodes_and_record_reports_mode() -> None:
    decoder = plant_decoder()
    frame = create_clutch_torque_request(
        torque_nm=0.0, mode=ClutchRequestMode.PASS_THROUGH, counter=0
    )
    decoder.update_message(frame, 0.0)
    assert decoder.read(ClutchTorqueRequestRecord, 0.0).mode is ClutchRequestMode.PASS_THROUGH
    assert decoder.read(ClutchTorqueRequestRecord, 0.5).mode is None  # stale: fall back


def test_eec1_create_then_stale_then_back() -> None:
    decoder = ecu_decoder()
    m = create_eec1(driver_demand_torque_pct=1, actual_engine_torque_pct=2, engine_speed_rpm=3)
    decoder.update_message(m, 0.0)
    assert not decoder.read(Eec1Record, 1.0).engine_speed_rpm.valid
    decoder.update_message(m, 1.0)
    assert decoder.read(Eec1Record, 1.0).engine_speed_rpm.value == 3.0


def test_a_short_fields_indicator_codes() -> None:
    """4-bit fields: all ones (0xF) is not available, the rest beyond the range out of
    range; 2-bit states: 3 not available, 2 error."""
    db = load_database()
    hi_res = db.message("EEC1").signal("ActualEngineTorqueHiRes_pct")
    assert hi_res.length == 4 and hi_res.raw_max == 7
    assert hi_res.invalid_status(0xF) is SignalStatus.NOT_AVAILABLE
    assert hi_res.invalid_status(0xE) is SignalStatus.OUT_OF_RANGE
    state = db.message("SimTruthDriveline").signal("TrueClutchSlipping")
    assert state.length == 2 and state.raw_max == 1
    assert state.invalid_status(3) is SignalStatus.NOT_AVAILABLE
    assert state.invalid_status(2) is SignalStatus.ERROR
    # as the decoder sees it: EEC1's first byte 0xFF carries the hi-res torque's 0xF
    decoder = ecu_decoder()
    decoder.update(EEC1_ID, _eec1_bytes(0x2000), 0.0)
    _assert_missing(
        decoder.read(Eec1Record, 0.0).actual_engine_torque_hi_res_pct, SignalStatus.NOT_AVAILABLE
    )


def test_a_time_that_is_not_a_number_reads_stale_not_fresh() -> None:
    decoder = ecu_decoder()
    decoder.update(EEC1_ID, _eec1_bytes(0x2000), 0.0)
    assert decoder.health("EEC1", 0.0).fresh
    health = decoder.health("EEC1", float("nan"))
    assert health.status is SignalStatus.STALE and not health.fresh
    _assert_missing(decoder.read(Eec1Record, float("nan")).engine_speed_rpm, SignalStatus.STALE)


def test_as_sent_clips_to_the_signals_range_like_the_encoder() -> None:
    sig = load_database().message("EEC1").signal("EngineSpeed_rpm")
    top = sig.raw_max * sig.scale + sig.offset
    assert sig.as_sent(1e9) == top
    assert sig.as_sent(-50.0) == sig.raw_min * sig.scale + sig.offset
    assert sig.as_sent(1000.06) == pytest.approx(1000.0, abs=sig.scale / 2)
