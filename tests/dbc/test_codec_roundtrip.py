"""Round trips for every message and signal at both ends of its range."""

from __future__ import annotations

import pytest

from dbc.codec import (
    E2E_DATA_IDS,
    RECORD_TYPES,
    ClutchRequestMode,
    ControllerMode,
    InputDecoder,
    SignalLayout,
    SignalStatus,
    create_backlash_ecu_status,
    create_clutch_torque_request,
    create_cvw,
    create_eec1,
    create_etc1,
    create_etc2,
    create_sim_tick,
    create_sim_truth_backlash,
    create_sim_truth_driveline,
    create_wheel_speed_hi_res,
    e2e_checksum,
    encode_message,
    load_database,
    record_fields,
)
from dbc.errors import EncodeError

DB = load_database()
ALL = tuple(DB.messages)
CASES = [
    (message, sig.name, end)
    for message, layout in DB.messages.items()
    for i, sig in enumerate(layout.signals)
    if i != layout.checksum_index
    for end in ("min", "max")
]


def _baseline(message: str) -> dict[str, float | None]:
    """Valid values for every settable signal of a message (its minimum)."""
    layout = DB.message(message)
    return {s.name: s.minimum for i, s in enumerate(layout.signals) if i != layout.checksum_index}


def _decoder() -> InputDecoder:
    return InputDecoder(ALL, allow_sim_truth=True)


def _end(sig: SignalLayout, end: str) -> float:
    return sig.minimum if end == "min" else sig.maximum


@pytest.mark.parametrize(("message", "signal", "end"), CASES)
def test_signal_round_trips_at_range_end(message: str, signal: str, end: str) -> None:
    sig = DB.message(message).signal(signal)
    values = _baseline(message)
    values[signal] = _end(sig, end)
    frame = encode_message(message, values)
    assert frame.clipped == ()
    decoder = _decoder()
    assert decoder.update(frame.arbitration_id, frame.data, 1.0) == message
    got = decoder.signals(message, 1.0)[signal]
    assert got.valid and got.status is SignalStatus.OK
    assert got.value == pytest.approx(_end(sig, end), abs=sig.scale / 2)
    # cantools reads the same frame the same way
    decoded = DB.cantools_db.get_message_by_frame_id(frame.arbitration_id).decode(
        frame.data, decode_choices=False
    )
    assert decoded[signal] == pytest.approx(_end(sig, end), abs=sig.scale / 2)


@pytest.mark.parametrize(("message", "signal", "end"), CASES)
def test_cantools_encoded_frames_decode_here(message: str, signal: str, end: str) -> None:
    layout = DB.message(message)
    sig = layout.signal(signal)
    values = {s.name: s.minimum for s in layout.signals}
    values[signal] = _end(sig, end)
    cmsg = DB.cantools_db.get_message_by_name(message)
    data = bytearray(cmsg.encode(values, scaling=True))
    if layout.checksum_index is not None:
        data[0] = e2e_checksum(E2E_DATA_IDS[message], bytes(data[1:]))
    decoder = _decoder()
    assert decoder.update(cmsg.frame_id, bytes(data), 0.0) == message
    got = decoder.signals(message, 0.0)[signal]
    assert got.value == pytest.approx(_end(sig, end), abs=sig.scale / 2)


@pytest.mark.parametrize("message", ALL)
def test_out_of_range_values_are_clipped_never_sent(message: str) -> None:
    layout = DB.message(message)
    decoder = _decoder()
    for counter, direction in enumerate((-1, 1)):
        values = _baseline(message)
        physical = [
            s
            for i, s in enumerate(layout.signals)
            if i not in (layout.checksum_index, layout.counter_index) and s.length >= 8
        ]
        for s in physical:
            values[s.name] = (s.minimum - 1e9) if direction < 0 else (s.maximum + 1e9)
        if layout.counter_index is not None:
            values[layout.signals[layout.counter_index].name] = counter
        frame = encode_message(message, values)
        assert set(frame.clipped) == {s.name for s in physical}
        assert decoder.update(frame.arbitration_id, frame.data, 0.01 * counter) == message
        got = decoder.signals(message, 0.01 * counter)
        for s in physical:
            want = s.minimum if direction < 0 else s.maximum
            assert got[s.name].value == pytest.approx(want, abs=s.scale / 2)


def test_none_sends_not_available_and_nan_is_refused() -> None:
    frame = create_eec1(
        driver_demand_torque_pct=None, actual_engine_torque_pct=10, engine_speed_rpm=None
    )
    assert frame.data[1] == 0xFF and frame.data[3:5] == b"\xff\xff"
    with pytest.raises(EncodeError):
        create_eec1(
            driver_demand_torque_pct=float("nan"),
            actual_engine_torque_pct=0,
            engine_speed_rpm=0,
        )
    with pytest.raises(EncodeError):
        encode_message("EEC1", {"EngineSpeed_rpm": 1.0})  # missing signals


def test_create_functions_round_trip_typical_values() -> None:
    decoder = _decoder()
    frames = [
        create_eec1(
            driver_demand_torque_pct=55, actual_engine_torque_pct=-12, engine_speed_rpm=1234.5
        ),
        create_etc1(
            output_shaft_speed_rpm=270.125, percent_clutch_slip=2.4, input_shaft_speed_rpm=1234.5
        ),
        create_etc2(actual_gear_ratio=4.57, current_gear=-2),
        create_wheel_speed_hi_res(left_radps=-3.2101, right_radps=17.0003, counter=14),
        create_clutch_torque_request(
            torque_nm=4999.75, mode=ClutchRequestMode.CONTROLLED, counter=3
        ),
        create_backlash_ecu_status(
            controller_mode=ControllerMode.CROSSING,
            contact_side=-1,
            backlash_position_rad=-0.00321,
            backlash_half_gap_rad=0.0065,
            position_estimate_valid=True,
            size_estimate_valid=False,
            input_fault=False,
            observer_fault=True,
            overrun_count=7,
            lag_ms=1.3,
        ),
        create_sim_truth_backlash(
            final_drive_position_rad=0.0065,
            final_drive_half_gap_rad=0.0065,
            gearbox_position_rad=-0.01,
            gearbox_half_gap_rad=0.01,
        ),
        create_sim_truth_driveline(
            drive_shaft_torque_nm=-123456.7, clutch_slip_radps=12.3456, clutch_slipping=True
        ),
        create_sim_tick(cycle=123456789, running=True, end_of_run=False, reset=True),
        create_cvw(gross_combination_weight_kg=15230.0),
    ]
    for frame in frames:
        assert frame.is_extended_id
        assert decoder.update_message(frame, 5.0) is not None, frame
    r = {t.MESSAGE: decoder.read(t, 5.0) for t in RECORD_TYPES}
    assert r["EEC1"].engine_speed_rpm.value == 1234.5
    assert r["EEC1"].actual_engine_torque_pct.value == -12
    assert r["ETC1"].percent_clutch_slip.value == pytest.approx(2.4)
    assert r["ETC2"].current_gear.value == -2
    assert r["WheelSpeedHiRes"].wheel_speed_left_radps.value == pytest.approx(-3.2101, abs=5e-5)
    assert r["WheelSpeedHiRes"].wheel_speed_right_radps.value == pytest.approx(17.0003, abs=5e-5)
    assert r["ClutchTorqueRequest"].clutch_torque_req_nm.value == 4999.75
    assert r["ClutchTorqueRequest"].mode is ClutchRequestMode.CONTROLLED
    status = r["BacklashEcuStatus"]
    assert status.controller_mode.value == ControllerMode.CROSSING
    assert status.contact_side.value == -1
    assert status.backlash_position_rad.value == pytest.approx(-0.00321, abs=5e-6)
    assert (status.position_estimate_valid.value, status.observer_fault.value) == (1, 1)
    assert status.size_estimate_valid.value == 0
    assert status.lag_ms.value == pytest.approx(1.3)
    truth = r["SimTruthDriveline"]
    assert truth.true_drive_shaft_torque_nm.value == pytest.approx(-123456.7, abs=0.05)
    assert r["SimTick"].sim_tick_cycle.value == 123456789
    assert r["SimTick"].sim_tick_reset.value == 1
    assert r["CVW"].gross_combination_vehicle_weight_kg.value == 15230.0
    assert r["CVW"].powered_vehicle_weight_kg.value is None  # sent as not available
    assert all(rec.health.fresh for rec in r.values())


def test_records_cover_every_signal_but_counters_and_checksums() -> None:
    assert {t.MESSAGE for t in RECORD_TYPES} == set(DB.messages)
    for record_type in RECORD_TYPES:
        layout = DB.message(record_type.MESSAGE)
        wanted = {
            s.field_name
            for i, s in enumerate(layout.signals)
            if i not in (layout.checksum_index, layout.counter_index)
        }
        assert set(record_fields(record_type)) == wanted, record_type


def test_encoders_refuse_bad_counters_modes_and_cycles() -> None:
    with pytest.raises(EncodeError):
        create_clutch_torque_request(torque_nm=1.0, mode=1, counter=15)
    with pytest.raises(EncodeError):
        create_clutch_torque_request(torque_nm=1.0, mode=2, counter=0)
    with pytest.raises(EncodeError):
        create_clutch_torque_request(torque_nm=None, mode=ClutchRequestMode.CONTROLLED, counter=0)
    with pytest.raises(EncodeError):
        create_wheel_speed_hi_res(left_radps=0, right_radps=0, counter=-1)
    with pytest.raises(EncodeError):
        create_sim_tick(cycle=-1)
    status = dict(
        controller_mode=1,
        backlash_position_rad=0,
        backlash_half_gap_rad=0,
        position_estimate_valid=True,
        size_estimate_valid=True,
        input_fault=False,
        observer_fault=False,
        overrun_count=0,
        lag_ms=0,
    )
    with pytest.raises(EncodeError, match="controller mode 9"):
        create_backlash_ecu_status(**{**status, "controller_mode": 9})
    for side in (2, -2, True):
        with pytest.raises(EncodeError, match="contact side"):
            create_backlash_ecu_status(**status, contact_side=side)


def test_pass_through_request_may_carry_no_torque() -> None:
    frame = create_clutch_torque_request(
        torque_nm=None, mode=ClutchRequestMode.PASS_THROUGH, counter=0
    )
    decoder = _decoder()
    assert decoder.update_message(frame, 0.0) == "ClutchTorqueRequest"
    record = decoder.read(RECORD_TYPES[4], 0.0)
    assert record.mode is ClutchRequestMode.PASS_THROUGH
    assert record.clutch_torque_req_nm.value is None
    assert record.clutch_torque_req_nm.status is SignalStatus.NOT_AVAILABLE
