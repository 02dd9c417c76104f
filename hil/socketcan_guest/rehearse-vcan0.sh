#!/usr/bin/env bash
# In-guest CI step (issue 7): a lockstep `hil rehearse` with the plant and the ECU as
# separate processes on -i socketcan -c vcan0 while can-utils' `candump -L vcan0`
# records the bus; then the kernel's log and the project's own recording must hold the
# same frames in the same order, and `cantools decode` must read the project's log.
# Usage: rehearse-vcan0.sh OUTDIR [DURATION_S]
set -euo pipefail
repo=$(cd "$(dirname "$0")/../.." && pwd)
cd "$repo"
out=$1
duration=${2:-1.2}  # the default scenario steps the demand at 1.0 s: include that crossing
py=$repo/.venv/bin/python
mkdir -p "$out"
command -v candump >/dev/null || { echo "candump (can-utils) is not installed"; exit 1; }
candump -L vcan0 >"$out/candump-kernel.log" &
cd_pid=$!
sleep 0.5
rc=0
"$py" -m hil.cli rehearse --timing lockstep -i socketcan -c vcan0 --duration-s "$duration" \
  --no-plots --out "$out/rehearsal" || rc=$?
sleep 0.5
kill "$cd_pid" 2>/dev/null || true
wait "$cd_pid" 2>/dev/null || true
if [ "$rc" != 0 ]; then
  echo "hil rehearse on vcan0 failed (exit $rc)"
  exit "$rc"
fi
"$py" hil/socketcan_guest/compare_logs.py "$out/candump-kernel.log" "$out/rehearsal/candump.log"
decoded=$("$py" -m cantools decode dbc/truck.dbc <"$out/rehearsal/candump.log" | tee "$out/decoded.txt" \
  | grep -c "ClutchTorqueRequest(" || true)
echo "cantools decode: $decoded ClutchTorqueRequest frames decoded"
[ "$decoded" -gt 0 ]
