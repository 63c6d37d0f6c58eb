#!/usr/bin/env bash
# selftest.sh [IFACE]: prove that a real SocketCAN bus works here, with can-utils only.
#
# Runs where vcan0 is up: inside the VM (`vcan-scripts/run-in-vm.sh --copy vcan-scripts/selftest.sh
# -- bash selftest.sh`) or natively after setup-vcan.sh. Prints a PASS/FAIL line per check and
# exits 0 only when all pass:
#   1. the interface is up with txqueuelen 1000;
#   2. a frame sent with cansend is received by candump, byte for byte;
#   3. cangen -g 0 for 1 s (full load) reaches candump and canbusload sees the load.
set -u

IFACE="${1:-vcan0}"
WORK="$(mktemp -d "${TMPDIR:-/tmp}/selftest.XXXXXX")"
failures=0
pass() { echo "PASS: $*"; }
fail() { echo "FAIL: $*"; failures=$((failures + 1)); }

# Stop a background helper the way Ctrl-C would, so it flushes what it printed.
stop() { kill -INT "$1" 2>/dev/null; wait "$1" 2>/dev/null; }

# --- 1 --------------------------------------------------------------------------------------
link="$(ip -d link show dev "$IFACE" 2>&1)"
if [[ "$link" == *"state UNKNOWN"* || "$link" == *"state UP"* ]] && [[ "$link" == *"<NOARP,UP,LOWER_UP>"* ]] && [[ "$link" == *"qlen 1000"* ]]; then
    pass "$IFACE is up, txqueuelen 1000"
else
    fail "$IFACE not ready: $link"
fi

# --- 2 --------------------------------------------------------------------------------------
candump -L "$IFACE" >"$WORK/one.log" &
dump=$!
sleep 0.5 # candump binds before the frame goes out
cansend "$IFACE" 123#DEADBEEF00C0FFEE
sleep 0.5
stop "$dump"
if grep -q " $IFACE 123#DEADBEEF00C0FFEE\$" "$WORK/one.log"; then
    pass "cansend -> candump: $(cat "$WORK/one.log")"
else
    fail "cansend -> candump: frame not received (candump printed: $(cat "$WORK/one.log"))"
fi

# --- 3 --------------------------------------------------------------------------------------
candump -L "$IFACE" >"$WORK/load.log" &
dump=$!
canbusload "$IFACE@500000" >"$WORK/busload.txt" &
busload=$!
sleep 0.5
timeout 1 cangen "$IFACE" -g 0 -I 7FF -L 8 -i
gen_status=$?
sleep 1.2 # canbusload prints once a second
stop "$dump"
stop "$busload"
frames="$(grep -c " $IFACE 7FF#" "$WORK/load.log")"
# canbusload lines: " vcan0@500000  FRAMES  BITS  PAYLOADBITS  LOAD%"
peak="$(awk '$1 ~ /@/ { sub(/%/, "", $5); if ($5 + 0 > max) max = $5 + 0 } END { print max + 0 }' "$WORK/busload.txt")"
# cangen stops cleanly on SIGTERM: busybox's timeout then says 0, coreutils' says 124.
if { [ "$gen_status" = 0 ] || [ "$gen_status" = 124 ]; } && [ "$frames" -ge 1000 ]; then
    pass "cangen -g 0 for 1 s: $frames frames reached candump"
else
    fail "cangen -g 0 for 1 s: cangen status $gen_status, $frames frames reached candump"
fi
if [ "$peak" -gt 0 ]; then
    pass "canbusload saw the load: peak $peak % of 500 kbit/s (vcan has no real bitrate)"
else
    fail "canbusload saw no load: $(cat "$WORK/busload.txt")"
fi

rm -rf "$WORK"
if [ "$failures" = 0 ]; then
    echo "selftest: all checks passed"
    exit 0
fi
echo "selftest: $failures check(s) failed"
exit 1
