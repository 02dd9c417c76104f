#!/usr/bin/env bash
# Prepare the SocketCAN QEMU guest once and cache it (see docs/socketcan-guest.md).
# Installs qemu-system-x86, can-utils and busybox-static with apt, downloads the
# stock Debian kernel package with `apt-get download` and extracts only vmlinuz
# plus the virtio/9p/CAN modules (linux-image is never installed on the host),
# then builds a busybox initramfs whose /init is guest-init.
# A second call with an intact cache is a no-op (a few milliseconds).
#
# Usage: bash hil/socketcan_guest/prepare.sh [--force]
# Env:   SOCKETCAN_GUEST_CACHE  cache root (default ${XDG_CACHE_HOME:-$HOME/.cache}/backlash-ecu/socketcan-guest)
# Prints the cache directory of the prepared guest on stdout.
set -euo pipefail
# shellcheck source=hil/socketcan_guest/lib.sh
. "$(dirname "$0")/lib.sh"

force=0
case "${1:-}" in
  --force) force=1 ;;
  "") ;;
  -h | --help) sed -n '2,12p' "$0"; exit 0 ;;
  *) sg_log "unknown argument: $1"; exit 2 ;;
esac

C=$(sg_cache_dir)

host_tools_ok() {
  command -v qemu-system-x86_64 >/dev/null && command -v candump >/dev/null \
    && command -v cansend >/dev/null && [ -x /bin/busybox ]
}

if [ "$force" = 0 ] && [ -f "$C/ready" ] && host_tools_ok; then
  printf '%s\n' "$C"
  exit 0
fi

t0=$(sg_now)
export DEBIAN_FRONTEND=noninteractive
apt_updated=0
apt_update() {
  if [ "$apt_updated" = 0 ]; then
    sg_log "apt-get update"
    apt-get update -q >&2
    apt_updated=1
  fi
}

missing=()
for p in "${SG_APT_PACKAGES[@]}"; do
  if ! dpkg-query -W -f='${Status}\n' "$p" 2>/dev/null | grep -q '^install ok installed$'; then
    missing+=("$p")
  fi
done
if [ "${#missing[@]}" -gt 0 ]; then
  apt_update
  sg_log "apt-get install ${missing[*]}"
  apt-get install -y -qq --no-install-recommends "${missing[@]}" >&2
fi
host_tools_ok || { sg_log "qemu-system-x86_64, candump, cansend or /bin/busybox still missing"; exit 1; }

# Build into a temporary folder, then rename: an interrupted prepare never leaves
# a half-built cache entry marked ready.
mkdir -p "$SG_CACHE_ROOT"
T=$(mktemp -d "$SG_CACHE_ROOT/.build.XXXXXX")
trap 'rm -rf "$T"' EXIT
mkdir -p "$T/debs" "$T/k"

kernel_pkg() {
  apt-cache depends linux-image-amd64 2>/dev/null \
    | awk '/Depends: linux-image-[0-9]/ { print $2; exit }'
}
KPKG=$(kernel_pkg || true)
if [ -z "$KPKG" ]; then
  apt_update
  KPKG=$(kernel_pkg)
fi
[ -n "$KPKG" ] || { sg_log "cannot resolve linux-image-amd64 to a kernel package"; exit 1; }
sg_log "apt-get download $KPKG"
if ! (cd "$T/debs" && apt-get download -q -o APT::Sandbox::User=root "$KPKG" >&2); then
  # Stale package lists point at a kernel the mirror no longer has.
  apt_update
  KPKG=$(kernel_pkg)
  (cd "$T/debs" && apt-get download -q -o APT::Sandbox::User=root "$KPKG" >&2)
fi

patterns=('./boot/vmlinuz-*')
for m in "${SG_MODULES[@]}"; do
  patterns+=("./lib/modules/*/kernel/$m.ko*")
done
dpkg-deb --fsys-tarfile "$T"/debs/"$KPKG"_*.deb | tar -x -C "$T/k" --wildcards "${patterns[@]}"
KVER=$(ls "$T/k/lib/modules")
# Newer Debian kernels ship compressed modules; busybox insmod wants plain .ko.
find "$T/k/lib/modules" -name '*.ko.xz' -exec xz -d {} + 2>/dev/null || true
find "$T/k/lib/modules" -name '*.ko.zst' -exec zstd -q -d --rm {} + 2>/dev/null || true

R=$T/initramfs
mkdir -p "$R/bin" "$R/proc" "$R/sys" "$R/dev" "$R/host" "$R/lib"
cp /bin/busybox "$R/bin/busybox"
for a in sh mount umount mkdir insmod ip poweroff chroot cat cut echo tr sed sync sleep; do
  ln -s busybox "$R/bin/$a"
done
cp -a "$T/k/lib/modules" "$R/lib/"
cp "$SG_DIR/guest-init" "$R/init"
printf '%s\n' "${SG_MODULES[@]}" >"$R/modules"
chmod +x "$R/init"
(cd "$R" && find . | /bin/busybox cpio -o -H newc 2>/dev/null | gzip -1) >"$T/initrd.gz"
cp "$T/k/boot/vmlinuz-$KVER" "$T/vmlinuz"
printf '%s\n' "$KVER" >"$T/kernel-version"
printf '%s\n' "$KPKG" >"$T/kernel-package"
rm -rf "$T/debs" "$T/k" "$R"
date -u +%FT%TZ >"$T/ready"

rm -rf "$C"
# A concurrent prepare may have won the race: its entry is as good as ours.
mv -T "$T" "$C" 2>/dev/null || [ -f "$C/ready" ]
trap - EXIT
rm -rf "$T"
# Entries under other keys (other harness versions) and stale .build.* dirs from
# interrupted runs, built over a day ago: drop them (a rebuild takes seconds).
find "$SG_CACHE_ROOT" -mindepth 1 -maxdepth 1 -type d ! -name "$(basename "$C")" \
  -mmin +1440 -exec rm -rf {} +
sg_log "prepared $C (kernel $KVER) in $(sg_elapsed "$t0")s"
printf '%s\n' "$C"
