#!/bin/sh
# setup-vcan.sh [IFACE]   (default IFACE: vcan0)
#
# Bring up a virtual CAN interface on a host whose kernel has vcan: load the module, create the
# interface if it does not exist, give it a 1000-frame transmit queue (the default 10 overflows
# under `cangen -g 0` and makes ENOBUFS the common case instead of the fault case) and set it up.
# Idempotent: running it again on a ready interface changes nothing. Needs root (or CAP_NET_ADMIN).
#
# On a host without CAN support (no vcan module), use vcan-scripts/run-in-vm.sh, which boots a
# small VM that does the same in its init.
# POSIX sh on purpose: it also runs inside the VM's busybox.
set -eu

IFACE="${1:-vcan0}"
QLEN="${VCAN_TXQUEUELEN:-1000}"

if [ ! -d /sys/module/vcan ]; then
    # modprobe may be missing (busybox VM: the module is already in) or the module may be
    # built in; `ip link add ... type vcan` below is the real test.
    modprobe vcan 2>/dev/null || true
fi

if ! ip link show dev "$IFACE" >/dev/null 2>&1; then
    echo "setup-vcan: ip link add dev $IFACE type vcan" >&2
    if ! ip link add dev "$IFACE" type vcan; then
        echo "setup-vcan: ERROR: this kernel cannot create vcan interfaces; use vcan-scripts/run-in-vm.sh" >&2
        exit 1
    fi
fi

ip link set dev "$IFACE" txqueuelen "$QLEN"
ip link set dev "$IFACE" up
echo "setup-vcan: $IFACE up, txqueuelen $QLEN" >&2
