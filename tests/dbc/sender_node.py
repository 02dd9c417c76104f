"""Test helper (not a test): a separate process that sends a known frame sequence.

Opens its bus through dbc.bus like every node does, so ``-i/-c`` are python-can's
arguments. Per cycle k it sends EEC1 (engine speed 1000 + k rpm), WheelSpeedHiRes
(left 1 + 1e-4 k rad/s, counter k mod 15) and ClutchTorqueRequest (100 + k Nm,
counter k mod 15). Exit status 1 if any send failed.
"""

from __future__ import annotations

import argparse
import sys
import time

from dbc import (
    ClutchRequestMode,
    SafeBus,
    add_bus_arguments,
    bus_choice_from_args,
    create_clutch_torque_request,
    create_eec1,
    create_wheel_speed_hi_res,
    open_bus,
)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    add_bus_arguments(parser)
    parser.add_argument("--cycles", type=int, default=20)
    parser.add_argument("--period-s", type=float, default=0.01)
    args = parser.parse_args()
    with open_bus(bus_choice_from_args(args)) as bus:
        safe = SafeBus(bus, send_timeout_s=1.0)
        for k in range(args.cycles):
            counter = k % 15
            safe.send(
                create_eec1(
                    driver_demand_torque_pct=50,
                    actual_engine_torque_pct=40,
                    engine_speed_rpm=1000.0 + k,
                )
            )
            safe.send(
                create_wheel_speed_hi_res(
                    left_radps=1.0 + 1e-4 * k, right_radps=-1.0, counter=counter
                )
            )
            safe.send(
                create_clutch_torque_request(
                    torque_nm=100.0 + k, mode=ClutchRequestMode.CONTROLLED, counter=counter
                )
            )
            time.sleep(args.period_s)
        print(safe.report(), flush=True)
        return 0 if safe.counters.send_failed == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
