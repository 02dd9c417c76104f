#!/usr/bin/env bash
# The SocketCAN checks CI runs on vcan0: inside the guest (via ci.sh/run.sh), or
# directly on a Linux host that has vcan0 up. Runs every step even when one
# fails, prints "socketcan-guest: N passed, N failed" and exits non-zero if any failed.
# Add steps with `step NAME COMMAND...` below.
# Usage: guest-ci.sh [TEST_PATHS...]: paths limit `pytest -m vcan` to those files
# (ci.sh passes the files that hold vcan tests: collecting the whole suite under
# TCG costs minutes); none = the whole suite.
set -euo pipefail
repo=$(cd "$(dirname "$0")/../.." && pwd)
cd "$repo"
out=${SOCKETCAN_GUEST_OUT:-$repo/out/socketcan-guest}
py=$repo/.venv/bin/python
mkdir -p "$out"
passed=0 failed=0 notes=()

step() {
  local name=$1 rc=0 t0=$SECONDS
  shift
  echo "=== socketcan step: $name: $*"
  "$@" || rc=$?
  if [ "$rc" = 0 ]; then
    passed=$((passed + 1))
    echo "=== socketcan step: $name: PASS ($((SECONDS - t0)) s)"
  else
    failed=$((failed + 1))
    echo "=== socketcan step: $name: FAIL (exit $rc, $((SECONDS - t0)) s)"
  fi
}

# pytest exits 5 when it collected nothing: today that means no vcan-marked tests yet.
vcan_tests() {
  local rc=0 opts=()
  # In the guest, hypothesis' pytest plugin alone costs seconds of emulated imports;
  # @given tests still run without it (it only adds pytest options and reporting).
  [ "${SOCKETCAN_GUEST:-}" = 1 ] && opts+=(-p no:hypothesispytest)
  "$py" -m pytest -m vcan --junitxml="$out/pytest-vcan.xml" "${opts[@]}" "$@" || rc=$?
  if [ "$rc" = 5 ]; then
    echo "pytest -m vcan: no vcan-marked tests collected (exit 5): no vcan tests yet, not a failure"
    notes+=("no vcan-marked tests yet")
    return 0
  fi
  return "$rc"
}

ip -details link show vcan0 >/dev/null || { echo "vcan0 is missing"; exit 1; }
if command -v candump >/dev/null; then
  step selftest-candump-vs-python-can "$py" hil/socketcan_guest/can_selftest.py "$out/selftest"
else
  echo "=== socketcan step: selftest skipped: candump (can-utils) not installed"
  notes+=("selftest skipped: no candump")
fi
# tests/hil/test_rehearse.py::test_rehearse_on_vcan0 is the lockstep `hil rehearse` on
# vcan0 with `candump -L vcan0` recording beside it: the kernel's log and the project's
# must agree frame for frame, and cantools must decode the project's. It is the guest's
# one rehearsal (each emulated process start costs 30-150 s).
step pytest-vcan vcan_tests "$@"

summary="socketcan-guest: $passed passed, $failed failed"
printf '%s\n' "$summary" >"$out/summary"
[ "${#notes[@]}" -gt 0 ] && printf 'note: %s\n' "${notes[@]}"
echo "$summary"
[ "$failed" = 0 ]
