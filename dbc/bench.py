"""Decoder cost per frame: median over several runs of a realistic frame mix.

The mix is one second of what the ECU receives (EEC1, ETC1, WheelSpeedHiRes every 10 ms,
ETC2 every 100 ms) plus what the clutch actuator receives (ClutchTorqueRequest with its
CRC and counter). Timing uses ``time.perf_counter_ns``; nothing here is asserted in tests.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import asdict, dataclass

from dbc.codec import (
    ClutchRequestMode,
    InputDecoder,
    create_clutch_torque_request,
    create_eec1,
    create_etc1,
    create_etc2,
    create_wheel_speed_hi_res,
    load_database,
    next_counter,
)

_Frame = tuple[int, bytes, float]


def frame_mix(cycles: int = 100) -> list[_Frame]:
    """``cycles`` x 10 ms of input traffic as (arbitration_id, data, time_s)."""
    frames: list[_Frame] = []
    wheel_counter = 0
    request_counter = 0
    for k in range(cycles):
        t = 0.01 * k
        msgs = [
            create_eec1(
                driver_demand_torque_pct=40.0 + k % 7,
                actual_engine_torque_pct=38.0,
                engine_speed_rpm=1200.0 + k,
            ),
            create_etc1(
                output_shaft_speed_rpm=300.0 + k * 0.125,
                percent_clutch_slip=0.0,
                input_shaft_speed_rpm=1200.0 + k,
            ),
            create_wheel_speed_hi_res(
                left_radps=10.0 + 1e-4 * k, right_radps=10.0 - 1e-4 * k, counter=wheel_counter
            ),
            create_clutch_torque_request(
                torque_nm=2000.0 + k, mode=ClutchRequestMode.CONTROLLED, counter=request_counter
            ),
        ]
        if k % 10 == 0:
            msgs.append(create_etc2(actual_gear_ratio=4.57, current_gear=6))
        wheel_counter = next_counter(wheel_counter)
        request_counter = next_counter(request_counter)
        frames.extend((m.arbitration_id, bytes(m.data), t) for m in msgs)
    return frames


@dataclass(frozen=True, slots=True)
class BenchResult:
    frames_per_run: int
    runs: int
    decoder_ns_per_frame: float  # median over runs, InputDecoder.update
    cantools_ns_per_frame: float  # median over runs, cantools lookup + decode (reference)
    read_ns_per_record: float  # median over runs, InputDecoder.read of one typed record


def _time_decoder(frames: list[_Frame]) -> float:
    decoder = InputDecoder(
        ("EEC1", "ETC1", "ETC2", "WheelSpeedHiRes", "ClutchTorqueRequest"),
    )
    update = decoder.update
    start = time.perf_counter_ns()
    for arbitration_id, data, t in frames:
        update(arbitration_id, data, t)
    elapsed = time.perf_counter_ns() - start
    if decoder.counters.accepted != len(frames):
        raise RuntimeError(f"bench mix not fully accepted: {decoder.counters}")
    return elapsed / len(frames)


def _time_cantools(frames: list[_Frame]) -> float:
    db = load_database().cantools_db
    lookup = db.get_message_by_frame_id
    start = time.perf_counter_ns()
    for arbitration_id, data, _ in frames:
        lookup(arbitration_id).decode(data, decode_choices=False)
    return (time.perf_counter_ns() - start) / len(frames)


def _time_read(frames: list[_Frame], reads: int = 2000) -> float:
    from dbc.codec import Eec1Record

    decoder = InputDecoder(("EEC1",))
    for arbitration_id, data, t in frames:
        decoder.update(arbitration_id, data, t)
    start = time.perf_counter_ns()
    for _ in range(reads):
        decoder.read(Eec1Record, 1.0)
    return (time.perf_counter_ns() - start) / reads


def run_bench(*, cycles: int = 1000, runs: int = 7) -> BenchResult:
    """Median decoder cost per frame over ``runs`` passes of ``cycles`` x 10 ms of traffic."""
    if cycles < 1 or runs < 1:
        raise ValueError(f"cycles and runs must be >= 1, got {cycles} and {runs}")
    frames = frame_mix(cycles)
    _time_decoder(frames[: min(len(frames), 500)])  # warm up
    decoder = [_time_decoder(frames) for _ in range(runs)]
    reference = [_time_cantools(frames) for _ in range(runs)]
    reads = [_time_read(frames[:50]) for _ in range(runs)]
    return BenchResult(
        frames_per_run=len(frames),
        runs=runs,
        decoder_ns_per_frame=statistics.median(decoder),
        cantools_ns_per_frame=statistics.median(reference),
        read_ns_per_record=statistics.median(reads),
    )


def format_result(result: BenchResult) -> str:
    return (
        f"decoder: {result.decoder_ns_per_frame:.0f} ns/frame "
        f"({result.decoder_ns_per_frame / 1000:.2f} us/frame), median of {result.runs} runs "
        f"x {result.frames_per_run} frames\n"
        f"cantools lookup+decode (reference): {result.cantools_ns_per_frame:.0f} ns/frame\n"
        f"typed record read: {result.read_ns_per_record:.0f} ns/record"
    )


def result_dict(result: BenchResult) -> dict[str, float | int]:
    return asdict(result)
