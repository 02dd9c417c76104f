"""Bus fault injection for rehearsals and tests: drop / delay / corrupt frames, flood the bus.

:class:`FrameFaultInjector` sits inside the plant node (``plant-sim node --drop ...``) and
works on the frames that cross between plant and ECU:

* outgoing sensor frames (EEC1, ETC1, ETC2, WheelSpeedHiRes, CVW): each is dropped with
  probability ``drop``, else corrupted (one payload bit flipped) with ``corrupt``, else
  delayed by ``delay_cycles`` cycles with ``delay``. Simulation frames (SimTruth*,
  SimTick) are never touched: lockstep and evaluation must keep working.
* incoming ClutchTorqueRequest frames: dropped / corrupted with the same probabilities
  (a corrupted request fails its E2E CRC at the actuator).

Faults apply only inside ``[start_s, end_s)`` of simulated time, so a test can see the
ECU degrade and then recover. One seeded generator: a run is repeatable.

``python -m hil.faults flood -c ws://127.0.0.1:PORT/ --rate 2000`` floods the bus with
frames whose IDs are not in the DBC (receivers must count and ignore them).
"""

from __future__ import annotations

import argparse
import random
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass

import can

from dbc.arguments import non_negative_int, number, positive_seconds
from dbc.bus import BusChoice, SafeBus, add_bus_arguments, bus_choice_from_args, open_bus
from dbc.codec import ECU_INPUT_MESSAGES, J1939_ID_MASK, load_database
from dbc.errors import CanInterfaceError

_DB = load_database()
_SENSOR_KEYS = frozenset(_DB.message(n).frame_id & J1939_ID_MASK for n in ECU_INPUT_MESSAGES)
_REQUEST_KEY = _DB.message("ClutchTorqueRequest").frame_id & J1939_ID_MASK

#: Flood IDs: proprietary B PGNs from source 0x77, none of them in the DBC.
FLOOD_BASE_ID = 0x18FF8077


@dataclass(frozen=True)
class FaultSpec:
    drop: float = 0.0
    corrupt: float = 0.0
    delay: float = 0.0
    delay_cycles: int = 3
    start_s: float = 0.0
    end_s: float = float("inf")
    seed: int = 0
    period_s: float = 0.01

    def __post_init__(self) -> None:
        for name in ("drop", "corrupt", "delay"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"fault {name} must be a probability in [0, 1], got {value}")
        if self.delay_cycles < 1:
            raise ValueError(f"delay_cycles must be >= 1, got {self.delay_cycles}")

    @property
    def active(self) -> bool:
        return self.drop > 0 or self.corrupt > 0 or self.delay > 0


@dataclass
class FaultCounts:
    dropped: int = 0
    corrupted: int = 0
    delayed: int = 0
    requests_dropped: int = 0
    requests_corrupted: int = 0


def _corrupt(msg: can.Message, rng: random.Random) -> can.Message:
    data = bytearray(msg.data)
    if data:
        bit = rng.randrange(8 * len(data))
        data[bit // 8] ^= 1 << (bit % 8)
    return can.Message(
        arbitration_id=msg.arbitration_id,
        data=bytes(data),
        is_extended_id=msg.is_extended_id,
        timestamp=msg.timestamp,
    )


class FrameFaultInjector:
    """Implements ``plant_sim.node.FrameFaults`` with a seeded generator."""

    def __init__(self, spec: FaultSpec) -> None:
        self.spec = spec
        self.rng = random.Random(spec.seed)
        self.counts = FaultCounts()
        self._delayed: list[tuple[int, can.Message]] = []
        self._cycle = 0

    def _in_window(self, cycle: int) -> bool:
        t = cycle * self.spec.period_s
        return self.spec.start_s <= t < self.spec.end_s

    def outgoing(self, frames: list[can.Message], cycle: int) -> list[can.Message]:
        self._cycle = cycle
        out = [m for due, m in self._delayed if due <= cycle]
        self._delayed = [(due, m) for due, m in self._delayed if due > cycle]
        active = self._in_window(cycle)
        spec, rng = self.spec, self.rng
        for msg in frames:
            if not active or (msg.arbitration_id & J1939_ID_MASK) not in _SENSOR_KEYS:
                out.append(msg)
                continue
            r = rng.random()
            if r < spec.drop:
                self.counts.dropped += 1
            elif r < spec.drop + spec.corrupt:
                self.counts.corrupted += 1
                out.append(_corrupt(msg, rng))
            elif r < spec.drop + spec.corrupt + spec.delay:
                self.counts.delayed += 1
                self._delayed.append((cycle + spec.delay_cycles, msg))
            else:
                out.append(msg)
        return out

    def incoming(self, msg: can.Message) -> can.Message | None:
        if (msg.arbitration_id & J1939_ID_MASK) != _REQUEST_KEY or not self._in_window(self._cycle):
            return msg
        r = self.rng.random()
        if r < self.spec.drop:
            self.counts.requests_dropped += 1
            return None
        if r < self.spec.drop + self.spec.corrupt:
            self.counts.requests_corrupted += 1
            return _corrupt(msg, self.rng)
        return msg


# ---------------------------------------------------------------------------------------
# Flood

#: More 8-byte extended frames per second than a 1 Mbit/s bus carries (about 7800 at
#: worst-case stuffing): beyond it the flood only measures the sender's loop.
MAX_FLOOD_RATE_HZ = 20_000.0


def flood(choice: BusChoice, rate_hz: float, duration_s: float | None, seed: int = 0) -> int:
    """Send unrelated frames at ``rate_hz`` (absolute deadlines) until stopped; frames sent."""
    stop = {"now": False}

    def _stop(_sig: int, _frame: object) -> None:
        stop["now"] = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    rng = random.Random(seed)
    period = 1.0 / rate_hz
    sent = 0
    with open_bus(choice) as raw:
        bus = SafeBus(raw)
        print(f"flood: ready on {choice.describe()} at {rate_hz:g} frames/s", flush=True)
        start = time.monotonic()
        deadline = start
        while not stop["now"]:
            if duration_s is not None and time.monotonic() - start >= duration_s:
                break
            msg = can.Message(
                arbitration_id=FLOOD_BASE_ID | (rng.randrange(16) << 8),
                data=bytes(rng.randrange(256) for _ in range(8)),
                is_extended_id=True,
            )
            if bus.send(msg):
                sent += 1
            deadline += period
            remaining = deadline - time.monotonic()
            if remaining > 0:
                time.sleep(remaining)
            elif remaining < -0.1:
                deadline = time.monotonic()  # stalled: do not burst
    print(f"flood: sent {sent} frames", flush=True)
    return sent


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hil.faults", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("flood", help="flood the bus with frames not in the DBC")
    p.add_argument(
        "--rate",
        type=number(0.0, MAX_FLOOD_RATE_HZ, unit="frames/s"),
        default=2000.0,
        help=f"frames per second, at most {MAX_FLOOD_RATE_HZ:g}",
    )
    p.add_argument(
        "--duration-s", type=positive_seconds, help="stop after this long (default: SIGTERM)"
    )
    p.add_argument("--seed", type=non_negative_int, default=0, help="frame-content seed")
    add_bus_arguments(p)
    args = parser.parse_args(argv)
    try:
        flood(bus_choice_from_args(args), args.rate, args.duration_s, args.seed)
    except CanInterfaceError as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
