"""Property-based fuzz of the decoder: random IDs (ours included), lengths and payloads."""

from __future__ import annotations

import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dbc.codec import E2E_DATA_IDS, J1939_ID_MASK, InputDecoder, SignalStatus, load_database

DB = load_database()
ALL = tuple(DB.messages)
OUR_IDS = [layout.frame_id for layout in DB.messages.values()]


def _crc8_j1850_bitwise(data: bytes) -> int:
    """Independent reference: bit-at-a-time CRC-8 SAE J1850 (0x1D, init/xorout 0xFF)."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def _structurally_valid(arbitration_id: int, data: bytes, extended: bool) -> bool:
    layout = DB.lookup(arbitration_id)
    if not extended or layout is None or len(data) != layout.length:
        return False
    if layout.checksum_index is not None:
        data_id = E2E_DATA_IDS[layout.name]
        if data[0] != _crc8_j1850_bitwise(bytes((data_id & 0xFF, data_id >> 8)) + data[1:]):
            return False
    word = int.from_bytes(data, "little")
    if layout.counter_index is not None:
        sig = layout.signals[layout.counter_index]
        if (word >> sig.start) & sig.mask > sig.raw_max:
            return False
    return True


@st.composite
def frame_lists(draw: st.DrawFn) -> list[tuple[int, bytes, bool]]:
    out = []
    for _ in range(draw(st.integers(1, 4))):
        base = draw(st.sampled_from(OUR_IDS))
        arbitration_id = draw(
            st.one_of(
                st.just(base),
                st.integers(0, 7).map(lambda p, b=base: (b & J1939_ID_MASK) | (p << 26)),
                st.integers(0, 255).map(lambda sa, b=base: (b & ~0xFF) | sa),
                st.integers(0, (1 << 29) - 1),
            )
        )
        length = draw(st.one_of(st.just(DB.lookup(base).length), st.integers(0, 12)))
        data = draw(st.binary(min_size=length, max_size=length))
        layout = DB.lookup(arbitration_id)
        if (
            layout is not None
            and layout.checksum_index is not None
            and length >= 1
            and draw(st.booleans())
        ):
            data_id = E2E_DATA_IDS[layout.name]
            crc = _crc8_j1850_bitwise(bytes((data_id & 0xFF, data_id >> 8)) + data[1:])
            data = bytes((crc,)) + data[1:]
        extended = draw(st.sampled_from((True, True, True, False)))
        out.append((arbitration_id, data, extended))
    return out


@settings(max_examples=10_000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(frame_lists())
def test_no_exception_and_nothing_invalid_reported_valid(
    frame_list: list[tuple[int, bytes, bool]],
) -> None:
    decoder = InputDecoder(ALL, allow_sim_truth=True)
    for k, (arbitration_id, data, extended) in enumerate(frame_list):
        decoder.update(arbitration_id, data, 0.01 * k, is_extended_id=extended)
    c = decoder.counters
    outcomes = (
        c.accepted
        + c.unknown_id
        + c.not_subscribed
        + c.error_frames
        + c.wrong_length
        + c.checksum_errors
        + c.counter_rejected
        + c.invalid_content
    )
    assert c.frames == len(frame_list) == outcomes
    now = 0.01 * (len(frame_list) - 1)
    for name, layout in DB.messages.items():
        candidates = [
            int.from_bytes(d, "little")
            for i, d, ext in frame_list
            if _structurally_valid(i, d, ext) and DB.lookup(i) is layout
        ]
        decoded = decoder.signals(name, now)
        for sig in layout.signals:
            got = decoded[sig.name]
            assert got.valid == (got.value is not None) == (got.status is SignalStatus.OK)
            if not got.valid:
                continue
            assert math.isfinite(got.value)
            assert sig.minimum - 1e-9 <= got.value <= sig.maximum + 1e-9
            # the value came from a structurally valid frame, with this field in range
            raws = {(w >> sig.start) & sig.mask for w in candidates}
            assert any(
                r <= sig.raw_max and abs(r * sig.scale + sig.offset - got.value) < 1e-9
                for r in raws
            )
