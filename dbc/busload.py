"""Bus load at the nominal rates of the DBC.

Frame length in bits, classic CAN, worst-case bit stuffing (Davis, Burns, Bril, Lukkien
2007, "Controller Area Network (CAN) schedulability analysis: refuted, revisited and
revised", eq. 2): ``g + 8 s + 13 + floor((g + 8 s - 1) / 4)`` with ``g = 34`` (11-bit ID)
or ``54`` (29-bit ID) stuffable control bits, ``s`` data bytes, and 13 fixed-form bits
(CRC delimiter, ACK, end of frame, 3-bit interframe space). An 8-byte extended frame is
131 bits without stuffing and 160 bits at worst.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import asdict, dataclass

from dbc.codec import SIM_TRUTH_PREFIX, MessageLayout, TruckDatabase, load_database

DEFAULT_BITRATE = 250_000
TARGET_LOAD = 0.30
SIMULATION_SOURCE_ADDRESS = 0xF0


def frame_bits(data_bytes: int, *, extended: bool = True, worst_case_stuffing: bool = True) -> int:
    """Bits on the wire for one classic CAN data frame, interframe space included."""
    if not 0 <= data_bytes <= 8:
        raise ValueError(f"classic CAN carries 0..8 data bytes, not {data_bytes}")
    g = 54 if extended else 34
    stuffable = g + 8 * data_bytes
    stuff = (stuffable - 1) // 4 if worst_case_stuffing else 0
    return stuffable + 13 + stuff


@dataclass(frozen=True, slots=True)
class MessageLoad:
    name: str
    length: int
    cycle_time_ms: float
    bits: int
    bits_per_s: float
    load: float  # fraction of the bitrate
    simulation_only: bool


@dataclass(frozen=True, slots=True)
class BusLoadReport:
    bitrate: int
    worst_case_stuffing: bool
    messages: tuple[MessageLoad, ...]
    vehicle_load: float  # every node but the simulation-only one (0xF0)
    bench_load: float  # everything, as on the simulation bench
    target_load: float

    def to_json(self) -> str:
        return json.dumps(asdict(self))


def _simulation_only(layout: MessageLayout) -> bool:
    return layout.source_address == SIMULATION_SOURCE_ADDRESS or layout.name.startswith(
        SIM_TRUTH_PREFIX
    )


def bus_load(
    database: TruckDatabase | None = None,
    *,
    bitrate: int = DEFAULT_BITRATE,
    worst_case_stuffing: bool = True,
    names: Iterable[str] | None = None,
) -> BusLoadReport:
    """Bus load of every (or the named) DBC message at its GenMsgCycleTime."""
    if bitrate <= 0:
        raise ValueError(f"bitrate must be > 0 bit/s, got {bitrate}")
    db = database or load_database()
    layouts = [db.message(n) for n in names] if names is not None else list(db.messages.values())
    rows = []
    for layout in layouts:
        bits = frame_bits(layout.length, worst_case_stuffing=worst_case_stuffing)
        rate = bits / layout.cycle_time_s
        rows.append(
            MessageLoad(
                name=layout.name,
                length=layout.length,
                cycle_time_ms=layout.cycle_time_s * 1000.0,
                bits=bits,
                bits_per_s=rate,
                load=rate / bitrate,
                simulation_only=_simulation_only(layout),
            )
        )
    vehicle = sum(r.load for r in rows if not r.simulation_only)
    bench = sum(r.load for r in rows)
    return BusLoadReport(bitrate, worst_case_stuffing, tuple(rows), vehicle, bench, TARGET_LOAD)


def format_report(report: BusLoadReport) -> str:
    """A plain-text table of a BusLoadReport."""
    stuffing = "worst-case stuffing" if report.worst_case_stuffing else "no stuffing"
    lines = [
        f"Bus load at {report.bitrate} bit/s, nominal cycle times, {stuffing}",
        f"{'message':<22}{'DLC':>4}{'cycle ms':>10}{'bits':>6}{'kbit/s':>9}{'load %':>8}",
    ]
    for r in report.messages:
        mark = "  (simulation only)" if r.simulation_only else ""
        lines.append(
            f"{r.name:<22}{r.length:>4}{r.cycle_time_ms:>10.0f}{r.bits:>6}"
            f"{r.bits_per_s / 1000:>9.2f}{100 * r.load:>8.2f}{mark}"
        )
    verdict = "meets" if report.vehicle_load <= report.target_load else "EXCEEDS"
    lines.append(
        f"vehicle bus (without 0xF0): {100 * report.vehicle_load:.2f} %  "
        f"({verdict} the {100 * report.target_load:.0f} % target)"
    )
    lines.append(
        f"simulation bench (all messages): {100 * report.bench_load:.2f} %  "
        "(virtual bus only, no bitrate limit)"
    )
    return "\n".join(lines)
