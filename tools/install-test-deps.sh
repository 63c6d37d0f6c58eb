#!/usr/bin/env bash
# Install what beacon-dr's tests need, where it is missing. Idempotent and quick (< 2 s) when
# everything is already there; prints every action it takes.
#
# For a fresh Debian 12 (bookworm) machine, run as root:
#   - apt: qemu-system-x86 (no recommends), busybox-static, can-utils, cpio, kmod, python3-pip,
#     and for the plots pkg-config, libfontconfig1-dev, fonts-dejavu-core; gpsd and
#     gpsd-clients for the NMEA test (tests/nmea_gpsd.rs: gpsd reads the service's NMEA)
#   - PyPI: cantools (only if `python3 -c 'import cantools'` fails)
#   - a Debian kernel for the CAN test VM (vcan-scripts/run-in-vm.sh), downloaded once with
#     `apt-get download` into $BEACON_DR_CACHE/kernel and unpacked with `dpkg -x`.
#
# Environment:
#   BEACON_DR_CACHE   cache directory (default: ${XDG_CACHE_HOME:-$HOME/.cache}/beacon-dr)
#   BEACON_DR_KERNEL_PKG  kernel package to use (default: what linux-image-amd64 depends on)
#
# Why a VM at all: this machine's (and CI's) kernel has no CAN support, so the integration tests
# boot a stock Debian kernel under qemu (TCG) and run there; see vcan-scripts/run-in-vm.sh.
set -euo pipefail

CACHE="${BEACON_DR_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/beacon-dr}"
KDIR="$CACHE/kernel"

say() { printf 'install-test-deps: %s\n' "$*" >&2; }
die() { say "ERROR: $*"; exit 1; }

SUDO=""
if [ "$(id -u)" != 0 ]; then
    command -v sudo >/dev/null 2>&1 && SUDO="sudo" || die "not root and no sudo: cannot install packages"
fi

apt_updated=0
apt_update_once() {
    if [ "$apt_updated" = 0 ]; then
        say "apt-get update"
        $SUDO apt-get update -qq >&2
        apt_updated=1
    fi
}

# --- 1. Debian packages -------------------------------------------------------------------
# package:command-that-proves-it (dpkg-query is the proof when the command is empty)
need=()
is_installed() { dpkg-query -W -f='${Status}' "$1" 2>/dev/null | grep -q 'install ok installed'; }
for pkg in qemu-system-x86 busybox-static can-utils cpio kmod pkg-config libfontconfig1-dev fonts-dejavu-core gpsd gpsd-clients; do
    is_installed "$pkg" || need+=("$pkg")
done
# pip: any working `python3 -m pip` will do (pyenv, venv, Debian's python3-pip)
if ! python3 -m pip --version >/dev/null 2>&1; then
    need+=(python3-pip)
fi
if [ "${#need[@]}" -gt 0 ]; then
    apt_update_once
    say "apt-get install --no-install-recommends ${need[*]}"
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${need[@]}" >&2
else
    say "apt packages: present"
fi

# --- 2. cantools (decodes captures with the DBC) --------------------------------------------
if python3 -c 'import cantools' >/dev/null 2>&1; then
    say "cantools: present"
else
    say "pip install cantools"
    # Debian's own python3 refuses system-wide pip installs (PEP 668) unless told otherwise.
    python3 -m pip install -q cantools >&2 \
        || python3 -m pip install -q --break-system-packages cantools >&2
    python3 -c 'import cantools' || die "cantools still not importable"
fi

# --- 3. The Debian kernel for the VM --------------------------------------------------------
# Layout: $KDIR/<pkg>.deb, $KDIR/<pkg>/ (dpkg -x tree), $KDIR/current -> <pkg>
kernel_ok() {
    local d="$1"
    [ -d "$d" ] && ls "$d"/boot/vmlinuz-* >/dev/null 2>&1 && ls -d "$d"/lib/modules/*/kernel >/dev/null 2>&1
}
if kernel_ok "$KDIR/current"; then
    say "kernel: present ($(readlink "$KDIR/current"))"
else
    mkdir -p "$KDIR"
    pkg="${BEACON_DR_KERNEL_PKG:-}"
    if [ -z "$pkg" ]; then
        pkg="$(apt-cache depends linux-image-amd64 2>/dev/null | sed -n 's/^ *Depends: \(linux-image-[0-9].*-amd64\)$/\1/p' | head -n1)"
        if [ -z "$pkg" ]; then
            apt_update_once
            pkg="$(apt-cache depends linux-image-amd64 2>/dev/null | sed -n 's/^ *Depends: \(linux-image-[0-9].*-amd64\)$/\1/p' | head -n1)"
        fi
        [ -n "$pkg" ] || die "cannot tell which kernel linux-image-amd64 depends on"
    fi
    if kernel_ok "$KDIR/$pkg"; then
        say "kernel: $pkg already unpacked"
    else
        deb="$(ls "$KDIR/$pkg"_*.deb 2>/dev/null | head -n1 || true)"
        if [ -z "$deb" ]; then
            say "apt-get download $pkg (into $KDIR)"
            (cd "$KDIR" && apt-get download -qq -o APT::Sandbox::User=root "$pkg" >&2) || {
                apt_update_once
                (cd "$KDIR" && apt-get download -qq -o APT::Sandbox::User=root "$pkg" >&2)
            }
            deb="$(ls "$KDIR/$pkg"_*.deb | head -n1)"
        fi
        say "dpkg -x $(basename "$deb")"
        rm -rf "$KDIR/$pkg.tmp"
        dpkg -x "$deb" "$KDIR/$pkg.tmp"
        rm -rf "$KDIR/$pkg"
        mv "$KDIR/$pkg.tmp" "$KDIR/$pkg"
    fi
    ln -sfn "$pkg" "$KDIR/current"
    kernel_ok "$KDIR/current" || die "unpacked kernel in $KDIR/current has no vmlinuz or modules"
    say "kernel: $KDIR/current -> $pkg"
fi

command -v qemu-system-x86_64 >/dev/null || die "qemu-system-x86_64 not found after install"
say "done"
