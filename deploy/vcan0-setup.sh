#!/usr/bin/env bash
# Create and bring up the virtual CAN bus vcan0 (bench rehearsals); idempotent, needs root.
# For a setting that survives reboots use deploy/80-vcan0.netdev + 80-vcan0.network.
set -euo pipefail
if ! ip link show vcan0 >/dev/null 2>&1; then
    modprobe vcan || { echo "vcan0: kernel has no vcan module (no SocketCAN here)" >&2; exit 1; }
    ip link add dev vcan0 type vcan
fi
ip link set up vcan0
# a longer transmit queue than the default 10 keeps bursts (rehearsal + flood) from ENOBUFS
ip link set vcan0 txqueuelen 1000
ip -details link show vcan0
