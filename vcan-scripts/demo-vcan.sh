#!/usr/bin/env bash
# demo-vcan.sh: watch the gateway on a real CAN bus. A simulated drive is played with canplayer
# on vcan0 while `beacon-dr run --can vcan0` serves it; its output frames, read with candump,
# are decoded with the project's DBC by cantools as they come.
#
# Usage:
#   vcan-scripts/demo-vcan.sh [--bin PATH] [--scenario NAME] [--start S] [--seconds S] [--filter F]
#
#   --bin PATH       the beacon-dr binary (default: target/debug/beacon-dr, else beacon-dr on PATH)
#   --scenario NAME  the simulated drive (default test-course; `beacon-dr simulate --list`)
#   --start S        where in the drive to start playing, seconds (default 32: the end of the
#                    first stop, the first beacon fix 13 s later)
#   --seconds S      how long to play, in real time (default 30)
#   --filter F       candump filter of what to show (default 300:7F8: the gateway's frames
#                    0x300-0x307; 0:0 shows the sensor frames too)
#
# Runs natively where vcan exists (setup-vcan.sh first, as root), in the VM of run-in-vm.sh
# elsewhere; decoding needs cantools (`pip install cantools`; tools/install-test-deps.sh), without
# it the raw candump lines are shown. The gateway's own log goes to stderr at the end.
#
# Internal: `demo-vcan.sh --on-bus DRIVE.log FILTER` is the part that runs where vcan0 is.
set -euo pipefail

if [ "${1:-}" = "--on-bus" ]; then
    drive="$2" filter="$3"
    state="$(mktemp -d "${TMPDIR:-/tmp}/demo-state.XXXXXX")"
    printf '[gateway]\nstate_dir = "%s"\n' "$state" >"$state/demo.toml"
    NO_COLOR=1 beacon-dr run --can vcan0 --config "$state/demo.toml" 2>"$state/gateway.log" &
    gw=$!
    for _ in $(seq 100); do grep -q 'listening on vcan0' "$state/gateway.log" && break; sleep 0.1; done
    # line-buffered where stdout is a pipe (natively); a tty (the VM's serial port) already is
    if command -v stdbuf >/dev/null; then dump=(stdbuf -oL candump); else dump=(candump); fi
    "${dump[@]}" -L "vcan0,$filter" &
    dumper=$!
    sleep 0.3
    canplayer -I "$drive" vcan0=can0
    sleep 0.5
    kill -TERM "$gw" && wait "$gw" || echo "demo: the gateway exited with status $?" >&2
    kill -INT "$dumper" && wait "$dumper" || true
    echo "---- gateway log ----" >&2
    cat "$state/gateway.log" >&2
    rm -rf "$state"
    exit 0
fi

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
REPO="$(dirname "$HERE")"
bin="" scenario=test-course start=32 seconds=30 filter=300:7F8
while [ $# -gt 0 ]; do
    case "$1" in
    --bin) bin="$2"; shift 2 ;;
    --scenario) scenario="$2"; shift 2 ;;
    --start) start="$2"; shift 2 ;;
    --seconds) seconds="$2"; shift 2 ;;
    --filter) filter="$2"; shift 2 ;;
    -h | --help) sed -n '2,/^set -euo/{/^set -euo/d;s/^# \{0,1\}//;p}' "$0"; exit 0 ;;
    *) echo "demo-vcan: unknown argument '$1' (see --help)" >&2; exit 2 ;;
    esac
done
if [ -z "$bin" ]; then
    if [ -x "$REPO/target/debug/beacon-dr" ]; then bin="$REPO/target/debug/beacon-dr"
    else bin="$(command -v beacon-dr)" || { echo "demo-vcan: no beacon-dr; cargo build, or --bin" >&2; exit 2; }
    fi
fi

work="$(mktemp -d "${TMPDIR:-/tmp}/demo-vcan.XXXXXX")"
trap 'rm -rf "$work"' EXIT
NO_COLOR=1 "$bin" simulate --scenario "$scenario" --out "$work/sim" 2>/dev/null
awk -v from="$start" -v to="$((start + seconds))" '
    /^\(/ { t = substr($1, 2, length($1) - 2) + 0; if (t0 == "") t0 = t
            if (t - t0 >= to) exit
            if (t - t0 >= from) print }' "$work/sim/input.log" >"$work/drive.log"
mkdir -p "$work/bin" && cp "$bin" "$work/bin/beacon-dr"
echo "demo-vcan: playing ${seconds} s of '$scenario' from ${start} s on vcan0 ($(grep -c . "$work/drive.log") frames)" >&2

decode=(cat)
if python3 -c 'import cantools' 2>/dev/null; then
    decode=(python3 -m cantools decode --single-line "$REPO/dbc/beacon_dr.dbc")
else
    echo "demo-vcan: cantools not installed, showing raw frames (pip install cantools)" >&2
fi
"$HERE/run-in-vm.sh" --timeout $((seconds + 120)) \
    --copy "$work/bin/beacon-dr" --copy "$work/drive.log" --copy "$HERE/demo-vcan.sh" \
    -- bash demo-vcan.sh --on-bus drive.log "$filter" | "${decode[@]}"
