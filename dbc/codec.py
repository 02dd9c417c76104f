"""Frames <-> typed records for the truck bus described by ``dbc/truck.dbc``.

The DBC is the single source of truth: cantools loads it (with the J1939 frame-id mask)
and this module compiles every signal into a (start bit, length, scale, offset, raw
range) layout. Decoding and encoding then work on raw integers, which is both cheap and
the only way to see J1939 "not available" / "error" codes (cantools does not flag them).

Conventions (J1939, see docs/can.md):

- All signals are little-endian and unsigned on the wire; negative physical values come
  from the offset. physical = raw * scale + offset.
- A raw value outside the DBC ``[minimum, maximum]`` is never a number. For signals of
  8 bits or more the most significant byte tells why: 0xFF not available, 0xFE error,
  0xFB-0xFD reserved (out of range). For 2-bit states: 3 not available, 2 error.
- Unused bits are sent as 1.
- Receivers match IDs ignoring the three priority bits (:data:`J1939_ID_MASK`), so the
  source address still matters: EEC1 from another source is an unknown ID.

Time is always passed in, in seconds, on whatever monotonic time base the caller uses;
this module never reads a clock.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields
from enum import Enum, IntEnum
from functools import lru_cache
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import can
import cantools

from dbc.errors import DbcError, EncodeError, SubscriptionError

DBC_PATH = Path(__file__).with_name("truck.dbc")

#: J1939 receivers ignore the 3 priority bits; PGN and source address must match.
J1939_ID_MASK = 0x03FFFFFF

#: A message is stale after this many missed periods (opendbc uses 10 x period).
DEFAULT_TIMEOUT_PERIODS = 10.0

#: Counter faults debounce like opendbc's MAX_BAD_COUNTER: +1 per fault, -1 per good frame,
#: the message is invalid while the score is at this value.
DEFAULT_MAX_BAD_COUNTER = 5

#: Float time stamps (k * 0.01 s) may miss an exact timeout by rounding; 1 ns decides.
_TIME_TOLERANCE_S = 1e-9

#: Alive counters run 0..14 and wrap to 0 (AUTOSAR E2E Profile 1); 15 is invalid.
COUNTER_MODULUS = 15

#: E2E data IDs (16 bit, source address << 8 | destination address) by message name.
E2E_DATA_IDS: Mapping[str, int] = {"ClutchTorqueRequest": 0x5A03}

#: Messages the ECU consumes, and the ones the plant consumes from the ECU.
ECU_INPUT_MESSAGES: tuple[str, ...] = ("EEC1", "ETC1", "ETC2", "WheelSpeedHiRes", "CVW")
PLANT_INPUT_MESSAGES: tuple[str, ...] = ("ClutchTorqueRequest", "BacklashEcuStatus")

SIM_TRUTH_PREFIX = "SimTruth"


class ClutchRequestMode(IntEnum):
    """ClutchTorqueRequest mode field; any other raw value is rejected."""

    PASS_THROUGH = 0  # no request: the actuator keeps the clutch closed
    CONTROLLED = 1  # apply the requested clutch torque capacity


class ControllerMode(IntEnum):
    """BacklashEcuStatus controller mode."""

    PASS_THROUGH = 0
    CONTACT = 1
    CROSSING = 2
    FALLBACK = 3


class SignalStatus(Enum):
    """Why a signal has (or has no) value. Only ``OK`` carries a number."""

    OK = "ok"
    NEVER_RECEIVED = "never received"
    NOT_AVAILABLE = "not available"
    ERROR = "error indicator"
    OUT_OF_RANGE = "out of range"
    STALE = "stale"
    COUNTER_FAULT = "counter fault"


# ---------------------------------------------------------------------------------------
# CRC-8 SAE J1850


def _crc8_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8_J1850_TABLE = _crc8_table(0x1D)


def _crc8_state(data: bytes | bytearray, crc: int = 0xFF) -> int:
    """The running CRC-8 J1850 register after ``data`` (before the final xor)."""
    table = _CRC8_J1850_TABLE
    for byte in data:
        crc = table[crc ^ byte]
    return crc


def crc8_j1850(data: bytes | bytearray) -> int:
    """CRC-8 SAE J1850: poly 0x1D, init 0xFF, final xor 0xFF (check("123456789") = 0x4B)."""
    return _crc8_state(data) ^ 0xFF


def _data_id_bytes(data_id: int) -> bytes:
    return bytes((data_id & 0xFF, (data_id >> 8) & 0xFF))


def e2e_checksum(data_id: int, payload_without_crc: bytes | bytearray) -> int:
    """E2E Profile 1 style checksum: CRC-8 J1850 over data ID (low, high byte), then data."""
    return crc8_j1850(_data_id_bytes(data_id) + bytes(payload_without_crc))


def next_counter(counter: int) -> int:
    """The alive counter value that follows ``counter`` (0..14, wraps 14 -> 0)."""
    return (counter + 1) % COUNTER_MODULUS


# ---------------------------------------------------------------------------------------
# Compiled layout


@dataclass(frozen=True, slots=True)
class SignalLayout:
    """One signal as raw bits: physical = raw * scale + offset, valid iff raw_min..raw_max."""

    name: str
    field_name: str  # snake_case name used in the typed records
    start: int
    length: int
    scale: float
    offset: float
    raw_min: int
    raw_max: int
    minimum: float
    maximum: float
    unit: str
    spn: int | None

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1

    def invalid_status(self, raw: int) -> SignalStatus:
        """Classify a raw value outside raw_min..raw_max (J1939 indicator ranges)."""
        if self.length >= 8:
            top = raw >> (self.length - 8)
            if top == 0xFF:
                return SignalStatus.NOT_AVAILABLE
            if top == 0xFE:
                return SignalStatus.ERROR
        elif self.length == 2:
            if raw == 3:
                return SignalStatus.NOT_AVAILABLE
            if raw == 2:
                return SignalStatus.ERROR
        elif self.length == 4 and raw == 0xF:
            return SignalStatus.NOT_AVAILABLE  # all ones: a parameter the sender has not
        return SignalStatus.OUT_OF_RANGE

    def as_sent(self, value: float) -> float:
        """The physical value a receiver decodes after ``value`` is encoded here: rounded
        to the signal's resolution (half to even on the raw value) and clipped to its
        range, exactly as :func:`encode_message` and the decoder do. In-process loops use
        it to hand the ECU what the bus would carry."""
        raw = min(max(_raw_of(value, self.scale, self.offset), self.raw_min), self.raw_max)
        return raw * self.scale + self.offset

    def not_available_raw(self) -> int | None:
        """The raw code for "not available", or None when the field has none: 1-bit, or
        every raw value is a valid one (ControllerMode's four modes)."""
        if self.raw_max >= self.mask:
            return None
        if self.length >= 8 or self.length == 4:
            return self.mask
        if self.length == 2:
            return 3
        return None


@dataclass(frozen=True, slots=True)
class MessageLayout:
    """One message: its 29-bit ID (with the DBC's default priority), length and signals."""

    name: str
    frame_id: int
    length: int
    cycle_time_s: float
    signals: tuple[SignalLayout, ...]
    counter_index: int | None  # index into signals of the alive counter
    checksum_index: int | None  # index into signals of the E2E checksum
    fill: int  # the frame as an integer with every bit set that no signal uses
    signal_index: Mapping[str, int] = field(compare=False, hash=False)  # name -> index

    @property
    def pgn(self) -> int:
        pf = (self.frame_id >> 16) & 0xFF
        pgn = (self.frame_id >> 8) & 0x3FF00
        return pgn if pf < 240 else pgn | ((self.frame_id >> 8) & 0xFF)

    @property
    def source_address(self) -> int:
        return self.frame_id & 0xFF

    @property
    def priority(self) -> int:
        return (self.frame_id >> 26) & 0x7

    @property
    def sim_truth(self) -> bool:
        return self.name.startswith(SIM_TRUTH_PREFIX)

    def signal(self, name: str) -> SignalLayout:
        try:
            return self.signals[self.signal_index[name]]
        except KeyError:
            raise SubscriptionError(f"message {self.name} has no signal {name!r}") from None


def _snake(name: str) -> str:
    """DriverDemandTorque_pct -> driver_demand_torque_pct."""
    head, sep, unit = name.partition("_")
    words = re.sub(r"(?<=[a-z0-9])(?=[A-Z])", "_", head).lower()
    return f"{words}{sep}{unit.lower()}"


def _raw_of(value: float, scale: float, offset: float) -> int:
    return round((value - offset) / scale)


def _compile_signal(message_name: str, sig: Any) -> SignalLayout:
    where = f"{message_name}.{sig.name}"
    if sig.byte_order != "little_endian" or sig.is_signed or sig.is_float:
        raise DbcError(f"{where}: only unsigned little-endian integer signals are supported")
    if sig.multiplexer_ids or sig.is_multiplexer:
        raise DbcError(f"{where}: multiplexed signals are not supported")
    if sig.minimum is None or sig.maximum is None:
        raise DbcError(f"{where}: minimum and maximum are required")
    scale = float(sig.conversion.scale)
    offset = float(sig.conversion.offset)
    raw_min = _raw_of(sig.minimum, scale, offset)
    raw_max = _raw_of(sig.maximum, scale, offset)
    for raw, phys in ((raw_min, sig.minimum), (raw_max, sig.maximum)):
        if abs(raw * scale + offset - phys) > abs(scale) * 1e-6:
            raise DbcError(f"{where}: range limit {phys} is not a whole number of steps")
    if not 0 <= raw_min <= raw_max <= (1 << sig.length) - 1:
        raise DbcError(f"{where}: range does not fit in {sig.length} bits")
    return SignalLayout(
        name=sig.name,
        field_name=_snake(sig.name),
        start=sig.start,
        length=sig.length,
        scale=scale,
        offset=offset,
        raw_min=raw_min,
        raw_max=raw_max,
        minimum=float(sig.minimum),
        maximum=float(sig.maximum),
        unit=sig.unit or "",
        spn=sig.spn,
    )


def _compile_message(msg: Any) -> MessageLayout:
    if not msg.is_extended_frame:
        raise DbcError(f"{msg.name}: J1939 messages must use 29-bit IDs")
    if not msg.cycle_time:
        raise DbcError(f"{msg.name}: GenMsgCycleTime is required")
    signals = tuple(_compile_signal(msg.name, s) for s in msg.signals)
    used = 0
    for s in signals:
        if s.start + s.length > 8 * msg.length:
            raise DbcError(f"{msg.name}.{s.name}: signal runs past the {msg.length}-byte frame")
        bits = s.mask << s.start
        if used & bits:
            raise DbcError(f"{msg.name}.{s.name}: overlaps another signal")
        used |= bits
    counter = [i for i, s in enumerate(signals) if s.name.endswith("Counter")]
    checksum = [i for i, s in enumerate(signals) if s.name.endswith("Checksum")]
    if len(counter) > 1 or len(checksum) > 1:
        raise DbcError(f"{msg.name}: at most one counter and one checksum signal")
    if checksum and msg.name not in E2E_DATA_IDS:
        raise DbcError(f"{msg.name}: has a checksum but no E2E data ID")
    if checksum and (signals[checksum[0]].start != 0 or signals[checksum[0]].length != 8):
        raise DbcError(f"{msg.name}: the checksum must be byte 1")
    return MessageLayout(
        name=msg.name,
        frame_id=msg.frame_id,
        length=msg.length,
        cycle_time_s=msg.cycle_time / 1000.0,
        signals=signals,
        counter_index=counter[0] if counter else None,
        checksum_index=checksum[0] if checksum else None,
        fill=((1 << (8 * msg.length)) - 1) & ~used,
        signal_index={s.name: i for i, s in enumerate(signals)},
    )


@dataclass(frozen=True)
class TruckDatabase:
    """The loaded DBC: the cantools database plus the compiled layouts."""

    path: Path
    cantools_db: Any
    messages: Mapping[str, MessageLayout]
    by_masked_id: Mapping[int, MessageLayout]

    def message(self, name: str) -> MessageLayout:
        try:
            return self.messages[name]
        except KeyError:
            raise SubscriptionError(f"no message {name!r} in {self.path.name}") from None

    def lookup(self, arbitration_id: int) -> MessageLayout | None:
        """The message a received 29-bit ID belongs to (any priority), or None."""
        return self.by_masked_id.get(arbitration_id & J1939_ID_MASK)


@lru_cache(maxsize=8)
def load_database(path: str | Path = DBC_PATH) -> TruckDatabase:
    """Load and compile a DBC (cached per path). Raises DbcError with one clear line."""
    path = Path(path)
    try:
        db = cantools.database.load_file(str(path), frame_id_mask=J1939_ID_MASK)
    except (OSError, ValueError, cantools.database.errors.Error) as exc:
        # ValueError: cantools refuses a file whose suffix is no database format it knows
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise DbcError(f"cannot load {path}: {first}") from exc
    if not isinstance(db, cantools.database.can.Database):
        raise DbcError(f"{path} is not a CAN database")
    try:
        messages = {m.name: _compile_message(m) for m in db.messages}
    except DbcError as err:  # it names the message; the file is the caller's --dbc
        raise DbcError(f"{path}: {err}") from None
    by_id: dict[int, MessageLayout] = {}
    for layout in messages.values():
        key = layout.frame_id & J1939_ID_MASK
        if key in by_id:
            raise DbcError(
                f"{path}: {layout.name} and {by_id[key].name} share PGN and source address"
            )
        by_id[key] = layout
    return TruckDatabase(path=path, cantools_db=db, messages=messages, by_masked_id=by_id)


# ---------------------------------------------------------------------------------------
# Encoding


@dataclass(frozen=True, slots=True)
class EncodedFrame:
    """A packed frame; ``clipped`` names the signals that were limited to their range."""

    arbitration_id: int
    data: bytes
    clipped: tuple[str, ...]

    def to_message(self) -> can.Message:
        return can.Message(arbitration_id=self.arbitration_id, data=self.data, is_extended_id=True)


def _pack(layout: MessageLayout, raws: Mapping[int, int]) -> bytes:
    word = layout.fill
    for index, raw in raws.items():
        word |= raw << layout.signals[index].start
    return word.to_bytes(layout.length, "little")


def encode_message(
    name: str,
    values: Mapping[str, float | None],
    *,
    database: TruckDatabase | None = None,
) -> EncodedFrame:
    """Pack physical values (DBC units) into a frame, never emitting an out-of-range raw value.

    Finite values outside the signal range are clipped to it and reported in ``clipped``.
    None sends the J1939 "not available" code. NaN/inf, a missing signal, None for a field
    with no n/a code, or an unknown signal raise EncodeError. The E2E checksum, if the
    message has one, is computed here and must not be given.
    """
    layout = (database or load_database()).message(name)
    expected = {s.name for i, s in enumerate(layout.signals) if i != layout.checksum_index}
    unknown = set(values) - expected
    if unknown:
        raise EncodeError(f"{name}: unknown or computed signals {sorted(unknown)}")
    missing = expected - set(values)
    if missing:
        raise EncodeError(f"{name}: missing signals {sorted(missing)}")
    raws: dict[int, int] = {}
    clipped: list[str] = []
    for index, sig in enumerate(layout.signals):
        if index == layout.checksum_index:
            continue
        value = values[sig.name]
        if value is None:
            na = sig.not_available_raw()
            if na is None:
                raise EncodeError(f"{name}.{sig.name}: has no 'not available' code")
            raws[index] = na
            continue
        value = float(value)
        if not math.isfinite(value):
            raise EncodeError(f"{name}.{sig.name}: value {value} is not finite")
        raw = _raw_of(value, sig.scale, sig.offset)
        if raw < sig.raw_min or raw > sig.raw_max:
            raw = min(max(raw, sig.raw_min), sig.raw_max)
            clipped.append(sig.name)
        raws[index] = raw
    data = _pack(layout, raws)
    if layout.checksum_index is not None:
        crc = e2e_checksum(E2E_DATA_IDS[name], data[1:])
        data = bytes((crc,)) + data[1:]
    return EncodedFrame(layout.frame_id, data, tuple(clipped))


def _counter(name: str, counter: int) -> int:
    if not isinstance(counter, int) or not 0 <= counter < COUNTER_MODULUS:
        raise EncodeError(f"{name}: alive counter {counter!r} not in 0..{COUNTER_MODULUS - 1}")
    return counter


def _flag(name: str, value: bool) -> int:
    if not isinstance(value, bool | int) or value not in (0, 1):
        raise EncodeError(f"{name}: flag {value!r} is not a bool")
    return int(value)


def split_actual_torque_pct(
    pct: float | None, high_resolution: bool = True
) -> tuple[float | None, float | None]:
    """EEC1's actual engine torque (% of reference torque) as its two fields: SPN 513 and
    SPN 4154. With ``high_resolution`` the torque rounds to 0.125 % and SPN 513 carries its
    whole percent rounded down, SPN 4154 the eighths above it (0..0.875 %); without, SPN
    513 carries it rounded to 1 % and SPN 4154 is not sent. Both clipped to SPN 513's
    range (-125..125 %)."""
    if pct is None or not high_resolution or not math.isfinite(pct):
        return pct, None  # the encoder rounds (or refuses a non-finite value)
    eighths = min(max(round(pct * 8.0), -1000), 1000)
    return float(eighths // 8), (eighths % 8) * 0.125


def actual_torque_pct_as_sent(pct: float, high_resolution: bool = True) -> float:
    """The actual engine torque (%) an ECU reading both EEC1 fields decodes for ``pct``
    sent by :func:`create_eec1` (in-process loops hand the ECU this, not the exact
    figure)."""
    layout = _eec1_torque_fields()
    whole, eighths = split_actual_torque_pct(pct, high_resolution)
    assert whole is not None  # a finite pct
    out = layout[0].as_sent(whole)
    return out if eighths is None else out + layout[1].as_sent(eighths)


def demand_torque_pct_as_sent(pct: float) -> float:
    """The driver's demand torque (%) a receiver decodes for ``pct`` sent by
    :func:`create_eec1` (SPN 512: 1 % steps, no high-resolution part)."""
    return _eec1_torque_fields()[2].as_sent(pct)


@lru_cache(maxsize=1)
def _eec1_torque_fields() -> tuple[SignalLayout, SignalLayout, SignalLayout]:
    eec1 = load_database().message("EEC1")
    return (
        eec1.signal("ActualEngineTorque_pct"),
        eec1.signal("ActualEngineTorqueHiRes_pct"),
        eec1.signal("DriverDemandTorque_pct"),
    )


def create_eec1(
    *,
    driver_demand_torque_pct: float | None,
    actual_engine_torque_pct: float | None,
    engine_speed_rpm: float | None,
    high_resolution: bool = True,
) -> can.Message:
    """EEC1 from the engine: torques in % of reference torque (+ = driving), speed in rpm.

    The actual torque goes as SPN 513 plus SPN 4154 (0.125 % steps), or with
    ``high_resolution=False`` as SPN 513 alone (1 %), an engine without SPN 4154
    (:func:`split_actual_torque_pct`). The driver's demand (SPN 512) has 1 % only.
    """
    whole, eighths = split_actual_torque_pct(actual_engine_torque_pct, high_resolution)
    return encode_message(
        "EEC1",
        {
            "ActualEngineTorqueHiRes_pct": eighths,
            "DriverDemandTorque_pct": driver_demand_torque_pct,
            "ActualEngineTorque_pct": whole,
            "EngineSpeed_rpm": engine_speed_rpm,
        },
    ).to_message()


def create_etc1(
    *,
    output_shaft_speed_rpm: float | None,
    percent_clutch_slip: float | None,
    input_shaft_speed_rpm: float | None,
) -> can.Message:
    """ETC1 from the transmission: shaft speeds in rpm (magnitudes), clutch slip in %."""
    return encode_message(
        "ETC1",
        {
            "OutputShaftSpeed_rpm": output_shaft_speed_rpm,
            "PercentClutchSlip": percent_clutch_slip,
            "InputShaftSpeed_rpm": input_shaft_speed_rpm,
        },
    ).to_message()


def create_etc2(*, actual_gear_ratio: float | None, current_gear: int | None) -> can.Message:
    """ETC2 from the transmission: ratio input/output speed; gear < 0 reverse, 0 neutral."""
    return encode_message(
        "ETC2", {"ActualGearRatio": actual_gear_ratio, "CurrentGear": current_gear}
    ).to_message()


def create_cvw(*, gross_combination_weight_kg: float | None) -> can.Message:
    """CVW (PGN 65136) from the brake ECU: the combination's weight in kg (SPN 1760; None:
    not available). The powered vehicle's own weight (SPN 1585) is sent as not available."""
    return encode_message(
        "CVW",
        {
            "PoweredVehicleWeight_kg": None,
            "GrossCombinationVehicleWeight_kg": gross_combination_weight_kg,
        },
    ).to_message()


def create_wheel_speed_hi_res(
    *, left_radps: float | None, right_radps: float | None, counter: int
) -> can.Message:
    """WheelSpeedHiRes from the brakes: driven-wheel speeds, rad/s, + = forward; counter 0..14."""
    return encode_message(
        "WheelSpeedHiRes",
        {
            "WheelSpeedLeft_radps": left_radps,
            "WheelSpeedRight_radps": right_radps,
            "WheelSpeedCounter": _counter("WheelSpeedHiRes", counter),
        },
    ).to_message()


def create_clutch_torque_request(
    *, torque_nm: float | None, mode: ClutchRequestMode | int, counter: int
) -> can.Message:
    """ClutchTorqueRequest to the clutch actuator, with E2E counter (0..14) and checksum.

    ``torque_nm`` is the requested clutch torque capacity (>= 0 Nm, clipped to
    0..16063.75). In PASS_THROUGH mode it may be None ("not available"); in CONTROLLED mode
    it is required.
    """
    try:
        mode = ClutchRequestMode(mode)
    except ValueError:
        raise EncodeError(f"ClutchTorqueRequest: mode {mode!r} is not 0 or 1") from None
    if mode is ClutchRequestMode.CONTROLLED and torque_nm is None:
        raise EncodeError("ClutchTorqueRequest: CONTROLLED mode needs a torque")
    return encode_message(
        "ClutchTorqueRequest",
        {
            "ClutchTorqueReqCounter": _counter("ClutchTorqueRequest", counter),
            "ClutchTorqueReqMode": int(mode),
            "ClutchTorqueReq_Nm": torque_nm,
        },
    ).to_message()


def create_backlash_ecu_status(
    *,
    controller_mode: ControllerMode | int,
    backlash_position_rad: float | None,
    backlash_half_gap_rad: float | None,
    position_estimate_valid: bool,
    size_estimate_valid: bool,
    input_fault: bool,
    observer_fault: bool,
    overrun_count: int,
    lag_ms: float,
    contact_side: int = 0,
) -> can.Message:
    """BacklashEcuStatus: mode, final-drive backlash position/half gap (rad at the wheel side,
    + = traction contact), flags, overruns (saturating at 250) and cycle lag in ms (<= 25);
    ``contact_side`` the position observer's contact flag (+1 traction, -1 coast, 0 gap)."""
    try:
        controller_mode = ControllerMode(controller_mode)
    except ValueError:
        raise EncodeError(f"BacklashEcuStatus: controller mode {controller_mode!r}") from None
    if isinstance(contact_side, bool) or contact_side not in (-1, 0, 1):
        raise EncodeError(f"BacklashEcuStatus: contact side {contact_side!r} is not -1, 0 or 1")
    return encode_message(
        "BacklashEcuStatus",
        {
            "ControllerMode": int(controller_mode),
            "ContactSide": int(contact_side),
            "PositionEstimateValid": _flag("PositionEstimateValid", position_estimate_valid),
            "SizeEstimateValid": _flag("SizeEstimateValid", size_estimate_valid),
            "InputFault": _flag("InputFault", input_fault),
            "ObserverFault": _flag("ObserverFault", observer_fault),
            "BacklashPosition_rad": backlash_position_rad,
            "BacklashHalfGap_rad": backlash_half_gap_rad,
            "OverrunCount": overrun_count,
            "Lag_ms": lag_ms,
        },
    ).to_message()


def create_sim_truth_backlash(
    *,
    final_drive_position_rad: float,
    final_drive_half_gap_rad: float,
    gearbox_position_rad: float,
    gearbox_half_gap_rad: float,
) -> can.Message:
    """SimTruthBacklash (simulation only): final drive in rad at the wheel side, gearbox in rad
    at the output shaft; positions + = traction-side contact."""
    return encode_message(
        "SimTruthBacklash",
        {
            "TrueFinalDrivePosition_rad": final_drive_position_rad,
            "TrueFinalDriveHalfGap_rad": final_drive_half_gap_rad,
            "TrueGearboxPosition_rad": gearbox_position_rad,
            "TrueGearboxHalfGap_rad": gearbox_half_gap_rad,
        },
    ).to_message()


def create_sim_truth_driveline(
    *, drive_shaft_torque_nm: float, clutch_slip_radps: float, clutch_slipping: bool
) -> can.Message:
    """SimTruthDriveline (simulation only): total drive-shaft torque, Nm, + = driving forward;
    clutch slip = engine speed - input shaft speed, rad/s."""
    return encode_message(
        "SimTruthDriveline",
        {
            "TrueDriveShaftTorque_Nm": drive_shaft_torque_nm,
            "TrueClutchSlip_radps": clutch_slip_radps,
            "TrueClutchSlipping": _flag("TrueClutchSlipping", clutch_slipping),
        },
    ).to_message()


def create_sim_tick(
    *,
    cycle: int,
    running: bool = True,
    end_of_run: bool = False,
    reset: bool = False,
    lockstep: bool = True,
) -> can.Message:
    """SimTick (simulation only): cycle number (10 ms per cycle) and flags; ``lockstep``
    False for a real-time plant, whose ECU does not answer tick by tick."""
    sig = load_database().message("SimTick").signal("SimTickCycle")
    if not isinstance(cycle, int) or not sig.raw_min <= cycle <= sig.raw_max:
        raise EncodeError(f"SimTick: cycle {cycle!r} not in 0..{sig.raw_max}")
    return encode_message(
        "SimTick",
        {
            "SimTickCycle": cycle,
            "SimTickRunning": _flag("SimTickRunning", running),
            "SimTickEndOfRun": _flag("SimTickEndOfRun", end_of_run),
            "SimTickReset": _flag("SimTickReset", reset),
            "SimTickLockstep": _flag("SimTickLockstep", lockstep),
        },
    ).to_message()


# ---------------------------------------------------------------------------------------
# Decoding


@dataclass(frozen=True, slots=True)
class SignalValue:
    """One decoded signal. ``value`` is a number only when ``valid`` (status OK).

    ``age_s`` is the time since the frame that delivered the current status, in seconds
    (None if no frame was ever accepted).
    """

    value: float | None
    valid: bool
    age_s: float | None
    status: SignalStatus


@dataclass(frozen=True, slots=True)
class MessageHealth:
    """Per-message reception state at the time of reading."""

    status: SignalStatus  # OK, NEVER_RECEIVED, STALE or COUNTER_FAULT
    age_s: float | None  # since the last accepted frame, s
    fresh: bool  # accepted within the timeout and no counter fault
    accepted: int
    rejected: int


@dataclass(slots=True)
class DecoderCounters:
    """What the decoder has seen. Every frame lands in exactly one outcome counter."""

    frames: int = 0
    accepted: int = 0
    unknown_id: int = 0  # not in the DBC (any priority), or not a 29-bit data frame
    not_subscribed: int = 0  # in the DBC but not asked for by this decoder
    error_frames: int = 0
    wrong_length: int = 0
    checksum_errors: int = 0
    counter_rejected: int = 0  # repeated or invalid counter: frame dropped
    invalid_content: int = 0  # e.g. a reserved mode value
    counter_jumps: int = 0  # frames lost in between; the frame itself is used


class _MessageState:
    __slots__ = (
        "accepted",
        "counter_fail",
        "crc_seed",
        "last_counter",
        "last_time_s",
        "layout",
        "rejected",
        "rule",
        "spec",
        "statuses",
        "timeout_s",
        "values",
    )

    def __init__(self, layout: MessageLayout, timeout_s: float) -> None:
        self.layout = layout
        self.timeout_s = timeout_s
        n = len(layout.signals)
        self.values: list[float | None] = [None] * n
        self.statuses: list[SignalStatus] = [SignalStatus.NEVER_RECEIVED] * n
        self.last_time_s: float | None = None
        self.last_counter: int | None = None
        self.counter_fail = 0
        self.accepted = 0
        self.rejected = 0
        # hot-path copies: (start, mask, raw_min, raw_max, scale, offset) per signal
        self.spec = tuple(
            (s.start, s.mask, s.raw_min, s.raw_max, s.scale, s.offset) for s in layout.signals
        )
        data_id = E2E_DATA_IDS.get(layout.name)
        self.crc_seed = None if data_id is None else _crc8_state(_data_id_bytes(data_id))
        self.rule = _CONTENT_RULES.get(layout.name)


R = TypeVar("R", bound="MessageRecord")


@dataclass(frozen=True, slots=True)
class MessageRecord:
    """Base of the typed records: one SignalValue per signal plus the message health."""

    MESSAGE: ClassVar[str] = ""
    health: MessageHealth


def _reject_invalid_request(layout: MessageLayout, raws: list[int]) -> bool:
    """ClutchTorqueRequest content rule: mode must be known, CONTROLLED needs a torque."""
    mode_i = layout.signal_index["ClutchTorqueReqMode"]
    torque_i = layout.signal_index["ClutchTorqueReq_Nm"]
    mode_sig, torque_sig = layout.signals[mode_i], layout.signals[torque_i]
    mode = raws[mode_i]
    if not mode_sig.raw_min <= mode <= mode_sig.raw_max:
        return True
    valid_torque = torque_sig.raw_min <= raws[torque_i] <= torque_sig.raw_max
    return mode == ClutchRequestMode.CONTROLLED and not valid_torque


_CONTENT_RULES = {"ClutchTorqueRequest": _reject_invalid_request}


class InputDecoder:
    """Decodes received frames into per-message state, opendbc CANParser style.

    - Only subscribed messages are decoded; other IDs are counted and ignored.
    - A frame with the wrong length, a bad E2E checksum, an invalid or repeated alive
      counter, or invalid content (reserved mode) is rejected whole; the last valid values
      are kept and age.
    - Counter jumps (lost frames) are accepted but scored: +1 per fault, -1 per good
      frame, capped at ``max_bad_counter``; while the score is at the cap every signal of
      the message is invalid (COUNTER_FAULT).
    - A message is stale ``timeout_periods`` x its GenMsgCycleTime after the last accepted
      frame; stale signals have no value. After a timeout, counter tracking restarts.
    - J1939 not-available / error / reserved raw values give that signal no value.

    Time (``time_s``, ``now_s``) is passed in by the caller, in seconds.
    """

    def __init__(
        self,
        messages: Iterable[str],
        *,
        timeout_periods: float = DEFAULT_TIMEOUT_PERIODS,
        max_bad_counter: int = DEFAULT_MAX_BAD_COUNTER,
        allow_sim_truth: bool = False,
        database: TruckDatabase | None = None,
    ) -> None:
        if not timeout_periods > 0:
            raise SubscriptionError(f"timeout_periods must be > 0, got {timeout_periods}")
        if max_bad_counter < 1:
            raise SubscriptionError(f"max_bad_counter must be >= 1, got {max_bad_counter}")
        self.database = database or load_database()
        self.max_bad_counter = max_bad_counter
        self.counters = DecoderCounters()
        self._states: dict[str, _MessageState] = {}
        self._by_key: dict[int, _MessageState] = {}
        for name in messages:
            layout = self.database.message(name)
            if layout.sim_truth and not allow_sim_truth:
                raise SubscriptionError(
                    f"{name} is simulation truth: only evaluation code may subscribe "
                    "(allow_sim_truth=True)"
                )
            state = _MessageState(layout, timeout_periods * layout.cycle_time_s)
            self._states[name] = state
            self._by_key[layout.frame_id & J1939_ID_MASK] = state

    @property
    def subscribed(self) -> tuple[str, ...]:
        return tuple(self._states)

    def update_message(self, msg: can.Message, time_s: float | None = None) -> str | None:
        """Decode a python-can message; ``time_s`` defaults to ``msg.timestamp``."""
        return self.update(
            msg.arbitration_id,
            msg.data,
            msg.timestamp if time_s is None else time_s,
            is_extended_id=msg.is_extended_id,
            is_remote_frame=msg.is_remote_frame,
            is_error_frame=msg.is_error_frame,
        )

    def update(
        self,
        arbitration_id: int,
        data: bytes | bytearray,
        time_s: float,
        *,
        is_extended_id: bool = True,
        is_remote_frame: bool = False,
        is_error_frame: bool = False,
    ) -> str | None:
        """Feed one received frame. Returns the message name if the frame was accepted."""
        counters = self.counters
        counters.frames += 1
        if is_error_frame:
            counters.error_frames += 1
            return None
        if not is_extended_id or is_remote_frame or not 0 <= arbitration_id < (1 << 29):
            counters.unknown_id += 1
            return None
        key = arbitration_id & J1939_ID_MASK
        state = self._by_key.get(key)
        if state is None:
            if key in self.database.by_masked_id:
                counters.not_subscribed += 1
            else:
                counters.unknown_id += 1
            return None
        layout = state.layout
        if len(data) != layout.length:
            counters.wrong_length += 1
            state.rejected += 1
            return None
        if state.crc_seed is not None:
            crc = state.crc_seed
            for byte in data[1:]:
                crc = _CRC8_J1850_TABLE[crc ^ byte]
            if data[0] != crc ^ 0xFF:
                counters.checksum_errors += 1
                state.rejected += 1
                return None
        word = int.from_bytes(data, "little")
        spec = state.spec
        raws = [(word >> start) & mask for start, mask, _, _, _, _ in spec]
        rule = state.rule
        if rule is not None and rule(layout, raws):
            counters.invalid_content += 1
            state.rejected += 1
            return None
        if layout.counter_index is not None and not self._check_counter(
            state, raws[layout.counter_index], time_s
        ):
            counters.counter_rejected += 1
            state.rejected += 1
            return None
        values = state.values
        statuses = state.statuses
        ok = SignalStatus.OK
        for i, (_, _, raw_min, raw_max, scale, offset) in enumerate(spec):
            raw = raws[i]
            if raw_min <= raw <= raw_max:
                values[i] = raw * scale + offset
                statuses[i] = ok
            else:
                values[i] = None
                statuses[i] = layout.signals[i].invalid_status(raw)
        state.last_time_s = time_s
        state.accepted += 1
        counters.accepted += 1
        return layout.name

    def _check_counter(self, state: _MessageState, counter: int, time_s: float) -> bool:
        """Score the alive counter; False means reject this frame."""
        layout = state.layout
        sig = layout.signals[layout.counter_index]  # type: ignore[index]
        if not sig.raw_min <= counter <= sig.raw_max:
            state.counter_fail = min(state.counter_fail + 1, self.max_bad_counter)
            return False
        last = state.last_counter
        silent = (
            state.last_time_s is not None
            and time_s - state.last_time_s > state.timeout_s + _TIME_TOLERANCE_S
        )
        if silent:
            last = None  # the sender was silent: a fresh start, not a fault
        if last is not None:
            if counter == last:  # frozen sender: same data again
                state.counter_fail = min(state.counter_fail + 1, self.max_bad_counter)
                return False
            if counter == (last + 1) % COUNTER_MODULUS:
                state.counter_fail = max(state.counter_fail - 1, 0)
            else:
                self.counters.counter_jumps += 1
                state.counter_fail = min(state.counter_fail + 1, self.max_bad_counter)
        state.last_counter = counter
        return True

    def health(self, name: str, now_s: float) -> MessageHealth:
        """Reception state of a subscribed message at time ``now_s`` (s)."""
        state = self._state(name)
        return self._health(state, now_s)

    def _state(self, name: str) -> _MessageState:
        try:
            return self._states[name]
        except KeyError:
            raise SubscriptionError(f"decoder is not subscribed to {name!r}") from None

    def _health(self, state: _MessageState, now_s: float) -> MessageHealth:
        if state.last_time_s is None:
            status, age = SignalStatus.NEVER_RECEIVED, None
        else:
            age = max(now_s - state.last_time_s, 0.0)
            if not age <= state.timeout_s + _TIME_TOLERANCE_S:  # also catches NaN
                status = SignalStatus.STALE
            elif state.counter_fail >= self.max_bad_counter:
                status = SignalStatus.COUNTER_FAULT
            else:
                status = SignalStatus.OK
        return MessageHealth(
            status=status,
            age_s=age,
            fresh=status is SignalStatus.OK,
            accepted=state.accepted,
            rejected=state.rejected,
        )

    def signals(self, name: str, now_s: float) -> dict[str, SignalValue]:
        """Every signal of a subscribed message by DBC name, as seen at ``now_s`` (s)."""
        state = self._state(name)
        health = self._health(state, now_s)
        out: dict[str, SignalValue] = {}
        for i, sig in enumerate(state.layout.signals):
            if health.status is SignalStatus.OK:
                status = state.statuses[i]
                value = state.values[i] if status is SignalStatus.OK else None
            else:
                status, value = health.status, None
            out[sig.name] = SignalValue(value, value is not None, health.age_s, status)
        return out

    def read(self, record_type: type[R], now_s: float) -> R:
        """A typed record (e.g. ``Eec1Record``) of a subscribed message at ``now_s`` (s)."""
        name = record_type.MESSAGE
        by_signal = self.signals(name, now_s)
        layout = self._states[name].layout
        kwargs: dict[str, Any] = {"health": self._health(self._states[name], now_s)}
        for sig in layout.signals:
            if sig.field_name in record_type.__dataclass_fields__:
                kwargs[sig.field_name] = by_signal[sig.name]
        return record_type(**kwargs)


def ecu_decoder(**kwargs: Any) -> InputDecoder:
    """A decoder for the ECU's inputs (EEC1, ETC1, ETC2, WheelSpeedHiRes, CVW)."""
    return InputDecoder(ECU_INPUT_MESSAGES, **kwargs)


def plant_decoder(**kwargs: Any) -> InputDecoder:
    """A decoder for what the plant receives from the ECU (request, status)."""
    return InputDecoder(PLANT_INPUT_MESSAGES, **kwargs)


# ---------------------------------------------------------------------------------------
# Typed records (field names are the snake_case DBC signal names; counters and checksums
# are frame-integrity internals and are left out)


@dataclass(frozen=True, slots=True)
class Eec1Record(MessageRecord):
    """EEC1: torques in % of engine reference torque (+ = driving), engine speed in rpm;
    the actual torque is SPN 513 plus SPN 4154's ``actual_engine_torque_hi_res_pct`` when
    that is sent (:func:`split_actual_torque_pct`)."""

    MESSAGE: ClassVar[str] = "EEC1"
    actual_engine_torque_hi_res_pct: SignalValue = field(kw_only=True)
    driver_demand_torque_pct: SignalValue = field(kw_only=True)
    actual_engine_torque_pct: SignalValue = field(kw_only=True)
    engine_speed_rpm: SignalValue = field(kw_only=True)


@dataclass(frozen=True, slots=True)
class Etc1Record(MessageRecord):
    """ETC1: output and input shaft speeds in rpm (magnitudes), clutch slip in %."""

    MESSAGE: ClassVar[str] = "ETC1"
    output_shaft_speed_rpm: SignalValue = field(kw_only=True)
    percent_clutch_slip: SignalValue = field(kw_only=True)
    input_shaft_speed_rpm: SignalValue = field(kw_only=True)


@dataclass(frozen=True, slots=True)
class Etc2Record(MessageRecord):
    """ETC2: actual gear ratio (input/output speed) and current gear (< 0 reverse)."""

    MESSAGE: ClassVar[str] = "ETC2"
    actual_gear_ratio: SignalValue = field(kw_only=True)
    current_gear: SignalValue = field(kw_only=True)


@dataclass(frozen=True, slots=True)
class WheelSpeedRecord(MessageRecord):
    """WheelSpeedHiRes: driven-wheel speeds in rad/s, + = vehicle moving forward."""

    MESSAGE: ClassVar[str] = "WheelSpeedHiRes"
    wheel_speed_left_radps: SignalValue = field(kw_only=True)
    wheel_speed_right_radps: SignalValue = field(kw_only=True)


@dataclass(frozen=True, slots=True)
class CvwRecord(MessageRecord):
    """CVW: the powered vehicle's and the whole combination's weights, kg."""

    MESSAGE: ClassVar[str] = "CVW"
    powered_vehicle_weight_kg: SignalValue = field(kw_only=True)
    gross_combination_vehicle_weight_kg: SignalValue = field(kw_only=True)


@dataclass(frozen=True, slots=True)
class ClutchTorqueRequestRecord(MessageRecord):
    """ClutchTorqueRequest: mode (0 pass-through, 1 controlled), capacity in Nm (>= 0)."""

    MESSAGE: ClassVar[str] = "ClutchTorqueRequest"
    clutch_torque_req_mode: SignalValue = field(kw_only=True)
    clutch_torque_req_nm: SignalValue = field(kw_only=True)

    @property
    def mode(self) -> ClutchRequestMode | None:
        """The valid mode, or None (missing, stale or faulted: the actuator falls back)."""
        value = self.clutch_torque_req_mode.value
        return None if value is None else ClutchRequestMode(int(value))


@dataclass(frozen=True, slots=True)
class BacklashEcuStatusRecord(MessageRecord):
    """BacklashEcuStatus: mode, flags, backlash position/half gap in rad, overruns, lag in ms."""

    MESSAGE: ClassVar[str] = "BacklashEcuStatus"
    controller_mode: SignalValue = field(kw_only=True)
    contact_side: SignalValue = field(kw_only=True)
    position_estimate_valid: SignalValue = field(kw_only=True)
    size_estimate_valid: SignalValue = field(kw_only=True)
    input_fault: SignalValue = field(kw_only=True)
    observer_fault: SignalValue = field(kw_only=True)
    backlash_position_rad: SignalValue = field(kw_only=True)
    backlash_half_gap_rad: SignalValue = field(kw_only=True)
    overrun_count: SignalValue = field(kw_only=True)
    lag_ms: SignalValue = field(kw_only=True)


@dataclass(frozen=True, slots=True)
class SimTruthBacklashRecord(MessageRecord):
    """SimTruthBacklash (evaluation only): true backlash positions and half gaps, rad."""

    MESSAGE: ClassVar[str] = "SimTruthBacklash"
    true_final_drive_position_rad: SignalValue = field(kw_only=True)
    true_final_drive_half_gap_rad: SignalValue = field(kw_only=True)
    true_gearbox_position_rad: SignalValue = field(kw_only=True)
    true_gearbox_half_gap_rad: SignalValue = field(kw_only=True)


@dataclass(frozen=True, slots=True)
class SimTruthDrivelineRecord(MessageRecord):
    """SimTruthDriveline (evaluation only): drive-shaft torque Nm, clutch slip rad/s."""

    MESSAGE: ClassVar[str] = "SimTruthDriveline"
    true_drive_shaft_torque_nm: SignalValue = field(kw_only=True)
    true_clutch_slip_radps: SignalValue = field(kw_only=True)
    true_clutch_slipping: SignalValue = field(kw_only=True)


@dataclass(frozen=True, slots=True)
class SimTickRecord(MessageRecord):
    """SimTick: simulated cycle number (10 ms per cycle) and lockstep flags."""

    MESSAGE: ClassVar[str] = "SimTick"
    sim_tick_cycle: SignalValue = field(kw_only=True)
    sim_tick_running: SignalValue = field(kw_only=True)
    sim_tick_end_of_run: SignalValue = field(kw_only=True)
    sim_tick_reset: SignalValue = field(kw_only=True)
    sim_tick_lockstep: SignalValue = field(kw_only=True)


RECORD_TYPES: tuple[type[MessageRecord], ...] = (
    Eec1Record,
    Etc1Record,
    Etc2Record,
    WheelSpeedRecord,
    ClutchTorqueRequestRecord,
    BacklashEcuStatusRecord,
    SimTruthBacklashRecord,
    SimTruthDrivelineRecord,
    SimTickRecord,
    CvwRecord,
)


def record_fields(record_type: type[MessageRecord]) -> tuple[str, ...]:
    """The SignalValue field names of a record type (everything but ``health``)."""
    return tuple(f.name for f in fields(record_type) if f.name != "health")
