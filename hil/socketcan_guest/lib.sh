# shellcheck shell=bash
# Shared by prepare.sh, run.sh and ci.sh (sourced, not executed).
# Where the cached guest lives and how its cache key is computed.

SG_DIR=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
# The clone this harness belongs to (works from any clone path, e.g. CI's).
# shellcheck disable=SC2034  # used by the scripts that source this file
SG_REPO=$(cd "$SG_DIR/../.." && pwd)
SG_CACHE_ROOT=${SOCKETCAN_GUEST_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/backlash-ecu/socketcan-guest}
SG_APT_PACKAGES=(qemu-system-x86 can-utils busybox-static)

# Kernel modules the guest loads, in load order (Debian 6.1: virtio_ring before
# virtio, 9p needs netfs+fscache, vcan needs can-dev). Paths under kernel/.
SG_MODULES=(
  drivers/virtio/virtio_ring drivers/virtio/virtio drivers/virtio/virtio_pci_modern_dev
  drivers/virtio/virtio_pci_legacy_dev drivers/virtio/virtio_pci
  fs/netfs/netfs fs/fscache/fscache net/9p/9pnet net/9p/9pnet_virtio fs/9p/9p
  net/can/can net/can/can-raw net/can/can-bcm net/can/can-gw
  drivers/net/can/dev/can-dev drivers/net/can/vcan
)

# The cache key: a hash of everything that goes into the guest image, so editing
# prepare.sh, guest-init or the module list gives a fresh cache entry.
sg_cache_key() {
  {
    cat "$SG_DIR/prepare.sh" "$SG_DIR/guest-init"
    printf '%s\n' "${SG_MODULES[@]}" "${SG_APT_PACKAGES[@]}"
  } | sha256sum | cut -c1-16
}

sg_cache_dir() {
  printf '%s/%s\n' "$SG_CACHE_ROOT" "$(sg_cache_key)"
}

sg_now() {
  # Seconds since the epoch with microseconds (bash >= 5).
  printf '%s\n' "${EPOCHREALTIME/,/.}"
}

sg_elapsed() {
  # sg_elapsed START [END]: seconds between two sg_now values, 1 decimal.
  awk -v a="$1" -v b="${2:-$(sg_now)}" 'BEGIN { printf "%.1f\n", b - a }'
}

sg_log() {
  printf 'socketcan-guest: %s\n' "$*" >&2
}
