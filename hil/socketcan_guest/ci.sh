#!/usr/bin/env bash
# CI's SocketCAN step (called from .ci/run): runs guest-ci.sh (candump/python-can
# self-test + `pytest -m vcan`) directly when this host has SocketCAN and vcan0,
# otherwise prepares the QEMU guest (cached) and runs it there. Prints timings.
# Env: SOCKETCAN_GUEST_TIMEOUT (guest timeout, default 900 s, keeps CI bounded).
set -euo pipefail
# shellcheck source=hil/socketcan_guest/lib.sh
. "$(dirname "$0")/lib.sh"
cd "$SG_REPO"
py=$SG_REPO/.venv/bin/python
[ -x "$py" ] || { sg_log "no $py: run bash scripts/setup first"; exit 1; }

host_has_socketcan() {
  "$py" -c 'import socket; socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()' \
    2>/dev/null || return 1
  ip link show vcan0 >/dev/null 2>&1 && return 0
  { modprobe vcan && ip link add dev vcan0 type vcan && ip link set up vcan0; } >/dev/null 2>&1
}

if host_has_socketcan; then
  sg_log "host has SocketCAN and vcan0: running the vcan checks directly on the host"
  exec bash "$SG_DIR/guest-ci.sh"
fi

# Collecting the whole suite under TCG takes minutes (every test module imports
# numpy/scipy/... emulated), so pick the files with vcan tests here, natively:
# those pytest collects with -m vcan, plus any module that skipped at collection
# time here (it may hold vcan tests that only exist where SocketCAN does).
# pytest -m vcan in the guest still does the selecting; with no file found it
# collects the whole suite.
vcan_test_files() {
  "$py" -m pytest -m vcan --collect-only -q -rs -p no:cacheprovider 2>/dev/null \
    | sed -n -e 's/::.*//p' -e 's/^SKIPPED \[[0-9]*\] \([^:]*\.py\):.*/\1/p' | sort -u || true
}

sg_log "host kernel has no SocketCAN: running the vcan checks in the QEMU guest"
mapfile -t files < <(vcan_test_files)
sg_log "files with vcan tests: ${files[*]:-none found, the guest collects the whole suite}"
t0=$(sg_now)
bash "$SG_DIR/prepare.sh" >/dev/null
t1=$(sg_now)
out=$SG_REPO/out/socketcan-guest
rc=0
bash "$SG_DIR/run.sh" -o "$out" -t "${SOCKETCAN_GUEST_TIMEOUT:-900}" -- bash "$SG_DIR/guest-ci.sh" "${files[@]}" || rc=$?
t2=$(sg_now)
guest_t=$(sed 's/^prepare=[^ ]* //' "$out/timings" 2>/dev/null || echo "n/a")
sg_log "harness timings: prepare=$(sg_elapsed "$t0" "$t1")s $guest_t harness_total=$(sg_elapsed "$t0" "$t2")s"
if [ "$rc" != 0 ]; then
  sg_log "FAILED: guest exit code $rc (console: $out/console.log)"
fi
# The closing line: the in-guest summary, or a failure line when the guest gave none.
if [ -f "$out/summary" ]; then
  cat "$out/summary"
else
  echo "socketcan-guest: 0 passed, 1 failed"
fi
exit "$rc"
