#!/usr/bin/env bash
# integration.sh: the gateway's integration checks on a real SocketCAN bus (issue 4).
#
# Usage:
#   integration.sh --data DIR [--rav4 DIR] [--checks 1,2,3,4,5] [--start S] [--drive S]
#
#   --data DIR    a simulated drive: DIR/input.log (candump -l, interface can0), as written
#                 by `beacon-dr simulate --scenario test-course --out DIR`.
#   --rav4 DIR    a real car's recording for check 7: DIR/drive.log (the comma2k19 RAV4 log,
#                 interfaces can0..can3, with virtual beacons on can1 merged by `beacon-dr
#                 beacons add`) and DIR/vehicle.toml (the preset config/vehicles/
#                 toyota-rav4-2018.toml) with its DBC beside it. Default: DATA/rav4 if it exists;
#                 without it check 7 prints `SKIP: check 7: ...`.
#   --checks      which checks to run (default all: 1,2,3,4,5,6,7,8; 6: permanent errors on the
#                 real kernel: `--can lo` exits 68, a missing interface is waited for; 7: the
#                 RAV4 drive, car on vcan0 and beacons on vcan1, live == replay; 8: the same
#                 for a car that sends CAN FD frames, DATA/canfd/).
#   --start S     where the played clip starts in input.log, seconds (default 32: the last 8 s of
#                 the initial stop, so the zero point is measured, then the first beacon fix).
#   --drive S     length of the played clip, seconds (default 50). Played in real time.
#
# Runs where vcan0 is up and can-utils are on PATH: inside the VM
# (`run-in-vm.sh --copy target/debug/beacon-dr --copy integration.sh --copy DIR -- bash
# integration.sh --data DIR`, which tests/vcan_gateway.rs does) or natively on a host with vcan
# (after setup-vcan.sh). The gateway is `beacon-dr` from PATH (or $BEACON_DR). Everything it
# captures and logs is kept in $OUT_DIR/integration (default ./integration-out).
#
# Prints one `PASS: check N: ...` or `FAIL: check N: ...` line per check (and `info:` lines
# with the measured numbers), then `integration: N passed, M failed`; exits 1 on any failure.
#
# What the gateway must provide (see the final report of the test-infrastructure helper):
#   - `beacon-dr run --can vcan0 --config FILE`, logs (tracing) on stderr;
#   - a line containing `listening on vcan0` once the socket is open;
#   - on SIGTERM: save the state, exit 0 within 1 s, and log the exit summary
#     `summary: received=.. accepted=.. unknown_id=.. crc=.. dlc=.. range=.. counter_gaps=..
#     lost=.. speed=.. gyro=.. info=.. passage=.. sent=.. tx_dropped=.. cpu_s=.. max_rss_kb=..`;
#   - `interface vcan0 down` when the link goes, `interface vcan0 back` when it returns;
#   - at start `state restored from ...` (or `no saved state` / `unusable`), and the startup line
#     `starting on interface vcan0 ... zero_point=X mV (measured|nominal) ...`;
#   - `[gateway] state_dir`, `persist_interval_s`, `receive_all_ids` in the configuration;
#   - `beacon-dr replay IN.log -o OUT.log --config FILE` writing the output frames stamped
#     with the input's clock.
set -u

# ---------------------------------------------------------------------------------------------
# Options and environment
# ---------------------------------------------------------------------------------------------
DATA="" RAV4="" CHECKS="1,2,3,4,5,6,7,8" START_S=32 DRIVE_S=50
while [ $# -gt 0 ]; do
    case "$1" in
    --data) DATA="$2"; shift 2 ;;
    --rav4) RAV4="$2"; shift 2 ;;
    --checks) CHECKS="$2"; shift 2 ;;
    --start) START_S="$2"; shift 2 ;;
    --drive) DRIVE_S="$2"; shift 2 ;;
    -h | --help) sed -n '2,/^set -u/{/^set -u/d;s/^# \{0,1\}//;p}' "$0"; exit 0 ;;
    *) echo "integration: unknown argument '$1' (see --help)" >&2; exit 2 ;;
    esac
done
IFACE=vcan0
BEACON_DR="${BEACON_DR:-beacon-dr}"
# Work on a local file system (the state directory needs real fsync/rename semantics, and the
# captures are written fast); everything is copied to ART at the end.
export LC_ALL=C
ART="${OUT_DIR:-$PWD/integration-out}/integration"
# Positions of a live run and of the replay of its capture must agree within this (m).
TOL_M="${TOL_M:-0.2}"
# Two plays of the same drive are not the same input: canplayer's timing (under load, tens of
# ms) moves the frames' stamps, and with them the integrated heading. Measured in the VM: 0.27 m
# after 50 s. So the loaded run is held to the unloaded one within this (m).
TOL_RUNS_M="${TOL_RUNS_M:-1.0}"
# ... as long as the player kept its timing: where a play's largest gap between two frames of
# the car's bus exceeds the other's by more than this (ms; canplayer stalled in a slow VM: 87
# and 96 ms against 10 and 21 ms seen on this project's TCG VM), the two are not the same input
# (a yaw rate held over a stall and then bunched integrates another heading), and the
# comparison is reported, not held to TOL_RUNS_M. Live == replay of its own capture is held
# to TOL_M whatever the player did.
STALL_MS="${STALL_MS:-30}"
# SIGTERM to exit, seconds (issue 4: "exit 0 within a second").
TERM_LIMIT_S="${TERM_LIMIT_S:-1.0}"
# The configuration's nominal gyro zero point (the default; the test configs do not set it).
NOMINAL_ZERO_MV=2500.0
export NO_COLOR=1 RUST_LOG="${RUST_LOG:-info}"

[ -n "$DATA" ] && [ -s "$DATA/input.log" ] || { echo "integration: --data DIR with DIR/input.log is required" >&2; exit 2; }
command -v "$BEACON_DR" >/dev/null || { echo "integration: $BEACON_DR not found (PATH or \$BEACON_DR)" >&2; exit 2; }
for t in candump canplayer cangen cansend ip; do
    command -v "$t" >/dev/null || { echo "integration: $t not found (can-utils / iproute2)" >&2; exit 2; }
done
ip link show dev "$IFACE" >/dev/null 2>&1 || { echo "integration: no $IFACE (run setup-vcan.sh, or use run-in-vm.sh)" >&2; exit 2; }
rm -rf "$ART" && mkdir -p "$ART"
WORK="$(mktemp -d "${TMPDIR:-/tmp}/integration.XXXXXX")"

passed=0 failed=0
pass() { echo "PASS: check $1: $2"; passed=$((passed + 1)); }
fail() { echo "FAIL: check $1: $2"; failed=$((failed + 1)); }
info() { echo "info: $*"; }
wants() { [[ ",$CHECKS," == *",$1,"* ]]; }

# ---------------------------------------------------------------------------------------------
# Helpers: time, logs, frames
# ---------------------------------------------------------------------------------------------
now() { echo "$EPOCHREALTIME"; }
elapsed() { awk -v a="$1" -v b="$2" 'BEGIN { printf "%.3f", b - a }'; }
lt() { awk -v a="$1" -v b="$2" 'BEGIN { exit !(a < b) }'; }
plain() { sed 's/\x1b\[[0-9;]*m//g' "$1"; }

# wait_line FILE REGEX TIMEOUT_S: wait until FILE has a line matching REGEX.
wait_line() {
    local deadline
    deadline=$(awk -v t="$(now)" -v d="$3" 'BEGIN { printf "%.3f", t + d }')
    while ! plain "$1" 2>/dev/null | grep -Eq "$2"; do
        lt "$(now)" "$deadline" || return 1
        sleep 0.05
    done
}

# summary_field LOG KEY: a value of the gateway's exit summary line.
summary_field() {
    plain "$1" | grep -o 'summary: .*' | tail -n1 | tr ' ' '\n' | sed -n "s/^$2=//p"
}

# clip SRC DST FROM_S TO_S: the frames of SRC between FROM_S and TO_S after its first frame.
clip() {
    awk -v from="$3" -v to="$4" '
        /^\(/ { t = substr($1, 2, length($1) - 2) + 0
                if (t0 == "") t0 = t
                if (t - t0 >= to) exit
                if (t - t0 >= from) print }' "$1" >"$2"
}
lines() { awk '/^\(/ { n++ } END { print n + 0 }' "$1" 2>/dev/null; }

# frames_of LOG HEXID: "t b0 b1 .. b7" (decimal bytes) for every frame of that id.
frames_of() {
    awk -v want="$2" '
        BEGIN { for (i = 0; i < 16; i++) hv[substr("0123456789ABCDEF", i + 1, 1)] = i }
        /^\(/ { split($3, p, "#"); if (toupper(p[1]) != toupper(want)) next
                d = toupper(p[2]); t = substr($1, 2, length($1) - 2)
                printf "%s", t
                for (i = 0; i < length(d) / 2; i++)
                    printf " %d", hv[substr(d, 2 * i + 1, 1)] * 16 + hv[substr(d, 2 * i + 2, 1)]
                printf "\n" }' "$1"
}
# DR_LOCAL (0x302) as "t east_m north_m".
local_track() {
    frames_of "$1" 302 | awk '
        function s32(a, b, c, d,   v) { v = a + 256 * b + 65536 * c + 16777216 * d; return v >= 2147483648 ? v - 4294967296 : v }
        { printf "%s %.2f %.2f\n", $1, s32($2, $3, $4, $5) / 100, s32($6, $7, $8, $9) / 100 }'
}
# DR_CALIBRATION (0x303) as "t zero_point_mv sensitivity distance_per_pulse".
calibration_of() {
    frames_of "$1" 303 | awk '{ printf "%s %.1f %.3f %.5f\n", $1, ($2 + 256 * $3) / 10, ($4 + 256 * $5) / 1000, ($6 + 256 * $7) / 100000 }'
}
# DR_STATUS (0x301) as "t mode zero_point_valid".
status_of() {
    frames_of "$1" 301 | awk '{ printf "%s %d %d\n", $1, int($7 / 16), int($8 / 2) % 2 }'
}

# Live and replay are compared through a dense replay: the same engine over the captured
# input, with DR_LOCAL every 10 ms instead of 100 ms (the output period only decides when the
# estimate is sampled, not what it is). A live output is the estimate at its engine deadline
# D, written when the first frame stamped after D is read, or by the timer output_delay_ms
# (100 ms) after D on a silent bus, so its candump stamp t is D plus a few milliseconds, up
# to 100 ms plus the scheduling delay. The live position must therefore equal a dense replay
# position stamped within [t - LAG_S, t + AHEAD_S]: LAG_S covers the timer path with 150 ms of
# scheduling slack for the loaded VM; AHEAD_S is one dense period and a millisecond, because D
# falls between two dense samples and the frames stamped up to D are those of the sample
# before D or of the one after it (seen in CI: a pulse frame stamped 0.5 ms before a live
# deadline, so only the dense sample 9 ms after the live frame held it; the earlier bound
# t + 5 ms missed it, twice, and read as a 0.39 m difference). The largest lag actually needed
# is printed (lag_ms; 0-8 ms in the runs so far), so a slow gateway is visible in the log.
# Comparing with the 100 ms replay instead would measure the sampling phase (a frame landing
# just before or after a deadline moves the estimate by a whole pulse, 0.39 m).
LAG_S="${LAG_S:-0.25}"
DENSE_PERIOD_MS=10
AHEAD_S=$(awk -v p="$DENSE_PERIOD_MS" 'BEGIN { printf "%.3f", p / 1000 + 0.001 }')

# compare_tracks LIVE DENSE_REPLAY: prints "n=.. max_m=.. over=.. unmatched=.. replay_n=..
# lag_ms=.. after_end=.."; exit 1 if any live point is further than TOL_M from every candidate,
# if more than 5 % of the live points have no candidate, or if fewer than 50 points were
# compared. lag_ms is the largest, over the live points, of the smallest lag at which a
# candidate matches. A candidate is a dense sample or a point between two consecutive ones:
# an output carries the position at its deadline, moved on from the last odometer frame at
# the car's speed, so an output whose prefix of frames ends between two dense samples lies
# on the track between them (on two buses the live loop may emit at D before it has read a
# frame stamped just before D on the other bus: the RAV4's 17 m/s make that 0.17 m per dense
# period). The live outputs stamped after the last dense replay sample (after_end: the
# timer's, on the bus that fell silent when the drive ended) are not compared: the replay has
# no estimate there, and a live one has moved on from the last odometer frame by up to one
# odometer period.
compare_tracks() {
    awk -v tol="$TOL_M" -v lag="$LAG_S" -v ahead="$AHEAD_S" '
        function seg(px, py, ax, ay, bx, by,    dx, dy, l2, u) {
            dx = bx - ax; dy = by - ay; l2 = dx * dx + dy * dy
            u = l2 > 0 ? ((px - ax) * dx + (py - ay) * dy) / l2 : 0
            if (u < 0) u = 0; if (u > 1) u = 1
            return sqrt((px - ax - u * dx) ^ 2 + (py - ay - u * dy) ^ 2) }
        FNR == NR { rt[++rn] = $1; re[rn] = $2; rnn[rn] = $3; next }
        $1 > rt[rn] + ahead { after++; next }
        { t = $1; best = -1; near = -1
          for (; lo < rn && rt[lo + 1] < t - lag; lo++) ;
          for (i = lo + 1; i <= rn && rt[i] <= t + ahead; i++) {
              d = sqrt(($2 - re[i]) ^ 2 + ($3 - rnn[i]) ^ 2)
              if (i < rn) { s = seg($2, $3, re[i], rnn[i], re[i + 1], rnn[i + 1]); if (s < d) d = s }
              if (d <= tol) near = t - rt[i]
              if (best < 0 || d < best) best = d }
          n++
          if (best < 0) { missing++; next }
          if (best > max) max = best
          if (best > tol) over++
          else if (t <= rt[rn] && near > maxlag) maxlag = near }
        END { printf "n=%d max_m=%.3f over=%d unmatched=%d replay_n=%d lag_ms=%.0f after_end=%d\n", n, max, over, missing, rn, maxlag * 1000, after
              exit !(n >= 50 && over == 0 && missing + 0 <= n / 20) }' "$2" "$1"
}
# same_slot LIVE REPLAY100: how many live outputs carry exactly (1 cm) the value of the 100 ms
# replay's output of their slot (the last replay stamp <= t). Information, not a criterion.
same_slot() {
    awk 'FNR == NR { rt[++rn] = $1; re[rn] = $2; rnn[rn] = $3; next }
        { for (; k < rn && rt[k + 1] <= $1 + 0.001; k++) ;
          n++; if (k > 0 && ($2 - re[k]) ^ 2 + ($3 - rnn[k]) ^ 2 < 0.0002) same++ }
        END { printf "%d of %d live outputs equal the 100 ms replay of their slot\n", same, n }' "$2" "$1"
}
# compare_relative A DENSE_B A0 B0: two runs of the same drive, each timed from its own first
# input frame (A0, B0): at the same drive time (within RUNS_LAG_S, for the players' timing), the
# estimates must agree within TOL_M.
compare_relative() {
    awk -v tol="$TOL_M" -v lag="${RUNS_LAG_S:-0.15}" -v a0="$3" -v b0="$4" '
        FNR == NR { bt[++bn] = $1 - b0; be[bn] = $2; bno[bn] = $3; next }
        { t = $1 - a0; best = -1
          for (; lo < bn && bt[lo + 1] < t - lag; lo++) ;
          for (i = lo + 1; i <= bn && bt[i] <= t + lag; i++) {
              d = sqrt(($2 - be[i]) ^ 2 + ($3 - bno[i]) ^ 2)
              if (best < 0 || d < best) best = d }
          if (best < 0) next
          n++; if (best > max) max = best; if (best > tol) over++ }
        END { printf "n=%d max_m=%.3f over=%d\n", n, max, over; exit !(n >= 50 && over == 0) }' "$2" "$1"
}
first_time() { awk '/^\(/ { print substr($1, 2, length($1) - 2); exit }' "$1"; }
# largest_gap_ms LOG IFACE: the largest time between two consecutive frames of IFACE (ms).
largest_gap_ms() {
    awk -v i="$2" '/^\(/ && $2 == i { t = substr($1, 2, length($1) - 2) + 0
        if (n++ && t - p > m) m = t - p; p = t } END { printf "%.0f\n", m * 1000 }' "$1"
}
# stalled A_LOG A_IFACE B_LOG B_IFACE: prints both plays' largest gaps; true where A's exceeds
# B's by more than STALL_MS (A is not the same input as B).
stalled() {
    local a b
    a=$(largest_gap_ms "$1" "$2") b=$(largest_gap_ms "$3" "$4")
    echo "largest gap between two frames of the car's bus: $a ms against $b ms"
    [ "$((a - b))" -gt "$STALL_MS" ]
}

# CRC-8/SAE-J1850 of the given byte values (poly 0x1D, init 0xFF, xorout 0xFF).
crc8() {
    local crc=255 b i
    for b in "$@"; do
        crc=$((crc ^ b))
        for i in 1 2 3 4 5 6 7 8; do
            if ((crc & 128)); then crc=$((((crc << 1) ^ 0x1D) & 255)); else crc=$(((crc << 1) & 255)); fi
        done
    done
    echo $((crc ^ 255))
}
# frame_with_crc ID BITS: an 8-byte frame whose bits 0..55 are BITS, with a correct CRC.
frame_with_crc() {
    local id="$1" bits="$2" i bytes=() hex=""
    for i in 0 1 2 3 4 5 6; do bytes+=($(((bits >> (8 * i)) & 255))); done
    bytes+=("$(crc8 "${bytes[@]}")")
    for i in "${bytes[@]}"; do hex+=$(printf '%02X' "$i"); done
    echo "$id#$hex"
}

# ---------------------------------------------------------------------------------------------
# The gateway and the bus tools
# ---------------------------------------------------------------------------------------------
write_config() { # FILE STATE_DIR PERSIST_S ALL_IDS
    cat >"$1" <<EOF
[gateway]
state_dir = "$2"
persist_interval_s = $3
reject_log_interval_s = 1
receive_all_ids = $4
EOF
}

GW_PID="" GW_LOG=""
gw_start() { # NAME CONFIG: start the gateway, wait until it listens
    GW_LOG="$WORK/$1.gateway.log"
    "$BEACON_DR" run --can "$IFACE" --config "$2" 2>"$GW_LOG" >"$WORK/$1.gateway.stdout" &
    GW_PID=$!
    if ! wait_line "$GW_LOG" "listening on $IFACE" 10; then
        echo "gateway $1 did not report 'listening on $IFACE' within 10 s; its log:" >&2
        tail -n 20 "$GW_LOG" >&2
        gw_alive && gw_kill9
        return 1
    fi
}
gw_alive() { [ -n "$GW_PID" ] && kill -0 "$GW_PID" 2>/dev/null; }
# gw_stop: SIGTERM; sets GW_STATUS and GW_STOP_S (seconds to exit). Killed after 10 s.
gw_stop() {
    local t0 t1 guard
    t0=$(now)
    kill -TERM "$GW_PID" 2>/dev/null
    (sleep 10; kill -9 "$GW_PID" 2>/dev/null) &
    guard=$!
    wait "$GW_PID"
    GW_STATUS=$?
    t1=$(now)
    kill "$guard" 2>/dev/null; wait "$guard" 2>/dev/null
    GW_STOP_S=$(elapsed "$t0" "$t1")
    GW_PID=""
}
gw_kill9() { kill -9 "$GW_PID" 2>/dev/null; wait "$GW_PID" 2>/dev/null; GW_PID=""; }

DUMPS=()
# dump_start FILE FILTER: candump -L of the given filters on $IFACE into FILE (kept on link down).
dump_start() { dump_start_on "$1" "$IFACE,$2"; }
# dump_start_on FILE SPEC...: candump -L of candump's IFACE[,FILTER] specs into FILE.
dump_start_on() {
    local file="$1"
    shift
    candump -D -d -r 8388608 -L "$@" >"$file" &
    DUMPS+=($!)
}
dump_stop_all() {
    sleep 0.3 # let the last frames land
    local p
    for p in "${DUMPS[@]}"; do kill -INT "$p" 2>/dev/null; done
    for p in "${DUMPS[@]}"; do wait "$p" 2>/dev/null; done
    DUMPS=()
}
INPUT_FILTER="120:7FF,121:7FF,130:7FF,131:7FF"
OUTPUT_FILTER="300:7F8"
# the frames of a capture in the order of their kernel stamps (stable): candump reads its
# interfaces' sockets in turn, so a capture of two buses can hold a frame before one stamped
# earlier on the other bus; the gateway feeds what it finds queued in stamp order, and a
# replay of the capture must see that order too
frames_only() { grep '^(' "$1" | LC_ALL=C sort -s -k1,1; }
dropped() { grep -h 'DROPCOUNT' "$@" 2>/dev/null | head -n 3; }

cleanup() {
    local p
    [ -n "$GW_PID" ] && kill -9 "$GW_PID" 2>/dev/null
    for p in "${DUMPS[@]}" ${LOAD_PID:-}; do kill -9 "$p" 2>/dev/null; done
    ip link show dev "$IFACE" >/dev/null 2>&1 || ip link add dev "$IFACE" type vcan 2>/dev/null
    ip link set dev "$IFACE" txqueuelen 1000 up 2>/dev/null
    for p in "${MADE_IFACES[@]}"; do ip link del dev "$p" 2>/dev/null; done
    for p in "${MTU_RESTORE[@]}"; do
        ip link show dev "${p%%=*}" >/dev/null 2>&1 || continue
        ip link set dev "${p%%=*}" down && ip link set dev "${p%%=*}" mtu "${p#*=}" && ip link set dev "${p%%=*}" up
    done
    cp -a "$WORK"/. "$ART"/ 2>/dev/null
    rm -rf "$WORK"
}
MADE_IFACES=() # vcan interfaces this script created (checks 7, 8), deleted at the end
MTU_RESTORE=() # IFACE=MTU of the vcans checks 7 and 8 put in FD mode, restored at the end
trap cleanup EXIT

# One live run: gateway + captures + canplayer of CLIP; NAME.in.log / NAME.out.log.
# Returns 1 (with a reason in RUN_WHY) if the gateway did not start or did not exit cleanly.
RUN_WHY="" REPLAY_WHY=""
live_run() { # NAME CONFIG CLIP
    local name="$1" rc=0
    RUN_WHY=""
    dump_start "$WORK/$name.in.raw" "$INPUT_FILTER"
    dump_start "$WORK/$name.out.raw" "$OUTPUT_FILTER"
    sleep 0.3
    gw_start "$name" "$2" || { dump_stop_all; RUN_WHY="the gateway did not start"; return 1; }
    canplayer -I "$3" "$IFACE=can0" || rc=$?
    sleep 0.5 # the last outputs
    if ! gw_alive; then
        dump_stop_all
        wait "$GW_PID"; RUN_WHY="the gateway died during the drive (status $?)"; GW_PID=""
        return 1
    fi
    gw_stop
    dump_stop_all
    frames_only "$WORK/$name.in.raw" >"$WORK/$name.in.log"
    frames_only "$WORK/$name.out.raw" >"$WORK/$name.out.log"
    [ "$rc" = 0 ] || { RUN_WHY="canplayer failed (status $rc)"; return 1; }
    [ "$GW_STATUS" = 0 ] || { RUN_WHY="the gateway exited with status $GW_STATUS after SIGTERM"; return 1; }
}

replay() { # IN OUT CONFIG
    "$BEACON_DR" replay "$1" -o "$2" --config "$3" 2>"$2.stderr"
}
# dense_replay NAME CONFIG [DENSE_CONFIG]: NAME.replay.log (100 ms, as configured) and
# NAME.dense.log (DR_LOCAL every 10 ms) of NAME.in.log, and their tracks; 1 with a message on
# failure. DENSE_CONFIG is CONFIG with [output] period_ms = DENSE_PERIOD_MS (default: CONFIG
# with that section appended, for configurations without an [output] section).
dense_replay() {
    local name="$1" cfg="$2" dense="${3:-$WORK/$1.dense.toml}"
    [ -n "${3:-}" ] || { cat "$cfg"; printf '[output]\nperiod_ms = %d\n' "$DENSE_PERIOD_MS"; } >"$dense"
    replay "$WORK/$name.in.log" "$WORK/$name.replay.log" "$cfg" \
        && replay "$WORK/$name.in.log" "$WORK/$name.dense.log" "$dense" \
        || { REPLAY_WHY="beacon-dr replay of the capture failed: $(tail -n 3 "$WORK/$name".*.log.stderr)"; return 1; }
    local_track "$WORK/$name.out.log" >"$WORK/$name.live.track"
    local_track "$WORK/$name.replay.log" >"$WORK/$name.replay.track"
    local_track "$WORK/$name.dense.log" >"$WORK/$name.dense.track"
}

CLIP="$WORK/drive.log"
clip "$DATA/input.log" "$CLIP" "$START_S" "$((START_S + DRIVE_S))"
CLIP_N=$(lines "$CLIP")
# frames per input id, "speed/gyro/info/passage" as the summary counts them
CLIP_BY_ID=$(awk '{ split($3, p, "#"); n[p[1]]++ } END { printf "%d/%d/%d/%d", n["120"], n["121"], n["130"], n["131"] }' "$CLIP")
info "drive clip: $CLIP_N frames, ${DRIVE_S} s from ${START_S} s of $DATA/input.log (speed/gyro/info/passage: $CLIP_BY_ID)"
[ "$CLIP_N" -gt 0 ] || { echo "integration: the clip is empty" >&2; exit 2; }

# ---------------------------------------------------------------------------------------------
# Check 1: live == replay of the capture
# ---------------------------------------------------------------------------------------------
check_1() {
    local cfg="$WORK/c1.toml" r
    write_config "$cfg" "$WORK/c1.state" 30 false
    if ! live_run c1 "$cfg" "$CLIP"; then fail 1 "live run: $RUN_WHY"; return; fi
    if ! dense_replay c1 "$cfg"; then fail 1 "$REPLAY_WHY"; return; fi
    local drops
    drops=$(dropped "$WORK/c1.in.raw" "$WORK/c1.out.raw")
    [ -z "$drops" ] || info "check 1: candump itself dropped frames: $drops"
    info "check 1: $(same_slot "$WORK/c1.live.track" "$WORK/c1.replay.track")"
    if r=$(compare_tracks "$WORK/c1.live.track" "$WORK/c1.dense.track"); then
        pass 1 "live DR_LOCAL == replay of the captured input within $TOL_M m ($r; captured $(lines "$WORK/c1.in.log") of $CLIP_N input frames)"
    else
        fail 1 "live DR_LOCAL differs from the replay of its capture ($r; tolerance $TOL_M m; see $ART/c1.*.track)"
    fi
    info "check 1: SIGTERM -> exit in ${GW_STOP_S} s; $(plain "$GW_LOG" | grep -o 'summary: .*' | tail -n1)"
    plain "$GW_LOG" | grep -o 'latency: .*' | sed 's/^/info: check 1: /'
}

# ---------------------------------------------------------------------------------------------
# Check 2: the same under full bus load of unrelated frames
# ---------------------------------------------------------------------------------------------
check_2() {
    local cfg="$WORK/c2.toml" r why=""
    write_config "$cfg" "$WORK/c2.state" 30 false
    local tx0 tx1 t0 t1
    tx0=$(cat "/sys/class/net/$IFACE/statistics/tx_packets")
    t0=$(now)
    cangen "$IFACE" -g 0 -I 7FF -L 8 -i &
    LOAD_PID=$!
    sleep 0.5
    local ok=1
    live_run c2 "$cfg" "$CLIP" || ok=0
    kill -INT "$LOAD_PID" 2>/dev/null; wait "$LOAD_PID" 2>/dev/null; LOAD_PID=""
    tx1=$(cat "/sys/class/net/$IFACE/statistics/tx_packets")
    t1=$(now)
    info "check 2: load: about $(awk -v a="$tx0" -v b="$tx1" -v n="$CLIP_N" -v s="$(elapsed "$t0" "$t1")" 'BEGIN { printf "%d frames/s of 0x7FF (%d in %.0f s)", (b - a - n) / s, b - a - n, s }') beside the drive"
    [ "$ok" = 1 ] || { fail 2 "live run under load: $RUN_WHY"; return; }

    # No input frame lost: the gateway accepted, per input, exactly what canplayer sent (the
    # clip), saw no alive-counter gap, and read every one of them from its socket (received
    # minus the foreign frames it counted as unknown ids).
    local recv acc sp gy inf pa gaps lost unk
    recv=$(summary_field "$GW_LOG" received) acc=$(summary_field "$GW_LOG" accepted)
    unk=$(summary_field "$GW_LOG" unknown_id)
    sp=$(summary_field "$GW_LOG" speed) gy=$(summary_field "$GW_LOG" gyro)
    inf=$(summary_field "$GW_LOG" info) pa=$(summary_field "$GW_LOG" passage)
    gaps=$(summary_field "$GW_LOG" counter_gaps) lost=$(summary_field "$GW_LOG" lost)
    [ -n "$recv" ] || why="no 'summary:' line in $GW_LOG"
    [ -z "$why" ] && [ "$((recv - unk))" != "$CLIP_N" ] && why="received=$recv unknown_id=$unk, canplayer sent $CLIP_N"
    [ -z "$why" ] && [ "$sp/$gy/$inf/$pa" != "$CLIP_BY_ID" ] \
        && why="accepted per input speed/gyro/info/passage=$sp/$gy/$inf/$pa, sent $CLIP_BY_ID"
    [ -z "$why" ] && [ "${gaps:-x}/${lost:-x}" != "0/0" ] && why="counter_gaps=$gaps lost=$lost"
    if [ -z "$why" ]; then
        pass 2 "no input frame lost under load: accepted=$acc of $CLIP_N sent (speed/gyro/info/passage $sp/$gy/$inf/$pa), counter_gaps=0 lost=0"
        # With the kernel filter on, a foreign frame can only come in before the filter is set
        # (between bind and setsockopt): worth knowing, not a loss.
        [ "$unk" = 0 ] || info "check 2: $unk load frames reached the gateway although its kernel filter is on (received=$recv): frames queued between bind() and CAN_RAW_FILTER?"
    else
        fail 2 "input frames lost under load: $why"
    fi

    # Estimates unchanged: live == replay of the capture, and == the unloaded run (check 1).
    if ! dense_replay c2 "$cfg"; then fail 2 "$REPLAY_WHY"; return; fi
    info "check 2: $(same_slot "$WORK/c2.live.track" "$WORK/c2.replay.track")"
    if r=$(compare_tracks "$WORK/c2.live.track" "$WORK/c2.dense.track"); then
        pass 2 "under load, live DR_LOCAL == replay of the capture within $TOL_M m ($r)"
    else
        fail 2 "under load, live DR_LOCAL differs from the replay of its capture ($r)"
    fi
    plain "$GW_LOG" | grep -o 'latency: .*' | sed 's/^/info: check 2: /'
    if [ -s "$WORK/c1.dense.track" ]; then
        local gaps
        if r=$(TOL_M="$TOL_RUNS_M" compare_relative "$WORK/c2.live.track" "$WORK/c1.dense.track" "$(first_time "$WORK/c2.in.log")" "$(first_time "$WORK/c1.in.log")"); then
            pass 2 "estimates under load == without load, at the same drive time, within $TOL_RUNS_M m ($r)"
        elif gaps=$(stalled "$WORK/c2.in.log" "$IFACE" "$WORK/c1.in.log" "$IFACE"); then
            info "check 2: the player stalled under load ($gaps): not the same input as the unloaded run, so not held to $TOL_RUNS_M m ($r)"
        else
            fail 2 "estimates under load differ from the unloaded run ($r; $gaps)"
        fi
    fi
}

# ---------------------------------------------------------------------------------------------
# Checks 3 and 4: link down/up mid-drive; SIGTERM + restart; kill -9 during state writes
# ---------------------------------------------------------------------------------------------
check_3_4() {
    local cfg="$WORK/c34.toml" state="$WORK/c34.state" gap_s=3
    # the drive in three parts: [0, a) link down gap_s [a + gap_s, b) link deleted and
    # re-created gap_s [b + gap_s, end); both faults come after the first beacon fix
    local a=$((DRIVE_S * 2 / 5)) b=$((DRIVE_S * 2 / 5 + gap_s + DRIVE_S / 5))
    write_config "$cfg" "$state" 1 false
    clip "$CLIP" "$WORK/c34.part1.log" 0 "$a"
    clip "$CLIP" "$WORK/c34.part2.log" $((a + gap_s)) "$b"
    clip "$CLIP" "$WORK/c34.part3.log" $((b + gap_s)) "$DRIVE_S"
    dump_start "$WORK/c34.out.raw" "$OUTPUT_FILTER"
    sleep 0.3
    if ! gw_start c34 "$cfg"; then dump_stop_all; fail 3 "the gateway did not start"; wants 4 && fail 4 "the gateway did not start"; return; fi
    local g1_log="$GW_LOG" t_up t_del t_new alive=1
    canplayer -I "$WORK/c34.part1.log" "$IFACE=can0"
    ip link set dev "$IFACE" down
    sleep "$gap_s"
    ip link set dev "$IFACE" up
    t_up=$(now)
    canplayer -I "$WORK/c34.part2.log" "$IFACE=can0"
    gw_alive || alive=0
    # deleted and re-created: the capture must be reopened on the new interface too
    dump_stop_all
    t_del=$(now)
    ip link del dev "$IFACE"
    sleep "$gap_s"
    ip link add dev "$IFACE" type vcan && ip link set dev "$IFACE" txqueuelen 1000 && ip link set dev "$IFACE" up
    t_new=$(now)
    dump_start "$WORK/c34.out2.raw" "$OUTPUT_FILTER"
    canplayer -I "$WORK/c34.part3.log" "$IFACE=can0"
    sleep 0.5
    gw_alive || alive=0
    if gw_alive; then gw_stop; else wait "$GW_PID"; GW_STATUS=$?; GW_PID=""; GW_STOP_S="-"; fi
    dump_stop_all
    frames_only "$WORK/c34.out.raw" >"$WORK/c34.out.log"
    frames_only "$WORK/c34.out2.raw" >"$WORK/c34.out2.log"
    local g1_status="$GW_STATUS" g1_stop="$GW_STOP_S"

    if wants 3; then
        # After each fault: output frames again, the position kept (Mode >= 1), the outage in
        # the log.
        local after modes why="" seen back
        after=$(awk -v t="$t_up" -v u="$t_del" '/^\(/ { x = substr($1, 2, length($1) - 2) + 0; if (x > t + 0 && x < u + 0) n++ } END { print n + 0 }' "$WORK/c34.out.log")
        modes=$(status_of "$WORK/c34.out.log" | awk -v t="$t_up" '$1 + 0 > t + 0 { print $2 }' | sort -u | tr '\n' ' ')
        [ "$alive" = 1 ] || why="the process died (status $g1_status)"
        [ -z "$why" ] && [ "$after" -lt 20 ] && why="only $after output frames after the link came back"
        [ -z "$why" ] && [[ " $modes" == *" 0 "* || -z "$modes" ]] && why="DR_STATUS Mode after the link came back: $modes(the position was lost)"
        # the outage must be visible in the log, going down and coming back: while the socket
        # stays, the transmit errors say it ('down or bus-off' ... 'up again'); when the kernel
        # reports it on the socket first, the socket is reopened ('down, retrying' ... 'back')
        seen=$(plain "$g1_log" | grep -Eo "interface $IFACE down.*" | head -n1)
        back=$(plain "$g1_log" | grep -Eo "interface $IFACE (up again|back)" | head -n1)
        [ -z "$why" ] && [ -z "$seen" ] && why="the log does not mention the outage (no 'interface $IFACE down')"
        [ -z "$why" ] && [ -z "$back" ] && why="the log does not mention the recovery (no 'interface $IFACE up again' or 'back')"
        if [ -z "$why" ]; then
            pass 3 "link down ${gap_s} s mid-drive: service alive, $after output frames after it came back, Mode $modes(kept); logged '${seen:0:60}' and '$back'"
        else
            fail 3 "link down/up mid-drive: $why"
        fi

        local first resume
        why=""
        first=$(awk '/^\(/ { print substr($1, 2, length($1) - 2); exit }' "$WORK/c34.out2.log")
        after=$(lines "$WORK/c34.out2.log")
        modes=$(status_of "$WORK/c34.out2.log" | awk '{ print $2 }' | sort -u | tr '\n' ' ')
        [ "$alive" = 1 ] || why="the process died (status $g1_status)"
        [ -z "$why" ] && [ "$after" -lt 20 ] && why="only $after output frames on the re-created interface"
        [ -z "$why" ] && [[ " $modes" == *" 0 "* || -z "$modes" ]] && why="DR_STATUS Mode on the re-created interface: $modes(the position was lost)"
        [ -z "$why" ] && ! plain "$g1_log" | grep -q "interface $IFACE back" && why="no 'interface $IFACE back' in the log"
        resume=$(elapsed "$t_new" "${first:-$t_new}")
        if [ -z "$why" ]; then
            pass 3 "link deleted ${gap_s} s and re-created mid-drive: outputs resumed ${resume} s after it came back ($after frames), Mode $modes(kept), logged 'interface $IFACE back'"
        else
            fail 3 "link deleted and re-created mid-drive: $why"
        fi
    fi
    wants 4 || return

    # 4a. SIGTERM -> exit 0 in time, state written; restart -> the calibration is restored.
    local why=""
    [ "$g1_status" = 0 ] || why="exit status $g1_status after SIGTERM"
    [ -z "$why" ] && ! lt "$g1_stop" "$TERM_LIMIT_S" && why="SIGTERM -> exit took ${g1_stop} s (limit ${TERM_LIMIT_S} s)"
    [ -z "$why" ] && [ ! -s "$state/state.json" ] && why="no $state/state.json after SIGTERM"
    local last_cal last_zpv
    cat "$WORK/c34.out.log" "$WORK/c34.out2.log" >"$WORK/c34.all.log"
    last_cal=$(calibration_of "$WORK/c34.all.log" | tail -n1)
    last_zpv=$(status_of "$WORK/c34.all.log" | tail -n1 | awk '{ print $3 }')
    [ -z "$why" ] && [ "$last_zpv" != 1 ] && why="precondition: the drive ended with ZeroPointValid=${last_zpv:-none} (no zero point measured, nothing to restore)"
    if [ -n "$why" ]; then fail 4 "first run: $why"; return; fi

    dump_start "$WORK/c4.out.raw" "$OUTPUT_FILTER"
    sleep 0.3
    if ! gw_start c4-restart "$cfg"; then dump_stop_all; fail 4 "restart: the gateway did not start"; return; fi
    local g2_log="$GW_LOG"
    # the car stands: within 1.5 s no new zero point can be measured, so what is on the bus
    # now is the restored calibration
    clip "$CLIP" "$WORK/c4.stand.log" 0 1.5
    canplayer -I "$WORK/c4.stand.log" "$IFACE=can0"
    sleep 1.2
    gw_stop
    dump_stop_all
    frames_only "$WORK/c4.out.raw" >"$WORK/c4.out.log"
    local start_line zp_log zp_bus1 zp_bus2
    start_line=$(plain "$g2_log" | grep -o 'starting on interface.*' | head -n1)
    zp_log=$(echo "$start_line" | sed -n 's/.*zero_point=\([0-9.]*\) mV (measured).*/\1/p')
    zp_bus1=$(echo "$last_cal" | awk '{ print $2 }')
    zp_bus2=$(calibration_of "$WORK/c4.out.log" | head -n1 | awk '{ print $2 }')
    why=""
    plain "$g2_log" | grep -q "state restored from" || why="no 'state restored from' in the restart's log"
    [ -z "$why" ] && [ -z "$zp_log" ] && why="the restart's startup line has no measured zero point: $start_line"
    [ -z "$why" ] && ! awk -v a="$zp_log" -v b="$zp_bus1" 'BEGIN { exit !((a - b) * (a - b) <= 0.0036) }' && why="restored zero point $zp_log mV, the first run's last DR_CALIBRATION said $zp_bus1 mV"
    # On the bus: the restart's first DR_CALIBRATION carries the restored zero point, not the
    # nominal one. Within 3 mV: the engine predicts it at the gyro's temperature, and the
    # restart replays the clip's start, about 2 degC cooler than where the first run ended
    # (0.9 mV/degC). (ZeroPointValid in
    # DR_STATUS stays 0 after a restore by the engine's rule: it means "measured at a stop
    # since start".)
    [ -z "$why" ] && ! awk -v a="$zp_bus1" -v n="$NOMINAL_ZERO_MV" 'BEGIN { exit !((a - n) * (a - n) > 1.0) }' \
        && why="precondition: the drive's zero point $zp_bus1 mV is within 1 mV of the nominal $NOMINAL_ZERO_MV mV, a restore would not show"
    [ -z "$why" ] && ! awk -v a="$zp_bus2" -v b="$zp_bus1" -v n="$NOMINAL_ZERO_MV" 'BEGIN { exit !(a != "" && (a - b) * (a - b) <= 9.0 && (a - n) * (a - n) > 1.0) }' \
        && why="the restart's first DR_CALIBRATION ZeroPoint ${zp_bus2:-none} mV, before the restart $zp_bus1 mV (nominal $NOMINAL_ZERO_MV)"
    [ -z "$why" ] && [ "$GW_STATUS" != 0 ] && why="the restart exited with $GW_STATUS after SIGTERM"
    if [ -z "$why" ]; then
        pass 4 "SIGTERM: exit 0 in ${g1_stop} s; restart restored the calibration (zero point $zp_log mV measured; DR_CALIBRATION before $zp_bus1 / after $zp_bus2 mV, nominal $NOMINAL_ZERO_MV; $(echo "$start_line" | grep -o 'position=[^ ]*')"
    else
        fail 4 "SIGTERM + restart: $why"
    fi

    # 4b. kill -9 at any moment, also in the middle of the shutdown save, never leaves a state
    # file that fails to load: every next start restores it, and the service starts.
    local i delay_ms bad=""
    for i in 1 2 3 4 5 6; do
        if ! gw_start "c4-kill$i" "$cfg"; then bad="start $i: did not start"; break; fi
        if ((i > 1)) && ! plain "$GW_LOG" | grep -q "state restored from"; then
            bad="start $i after kill -9: state not restored: $(plain "$GW_LOG" | grep -E 'state|unusable' | head -n 2)"
            gw_kill9
            break
        fi
        if ((i % 2)); then
            # during the periodic saves (every 1 s)
            sleep "1.$((RANDOM % 900 + 100))"
        else
            # during the shutdown save: SIGTERM, then kill -9 a few ms later
            sleep 0.5
            delay_ms=$((RANDOM % 20))
            kill -TERM "$GW_PID"
            sleep "0.0$(printf '%02d' "$delay_ms")"
        fi
        gw_kill9
    done
    if [ -z "$bad" ]; then
        if gw_start c4-after-kills "$cfg" && plain "$GW_LOG" | grep -q "state restored from"; then
            sleep 1
            if gw_alive; then
                gw_stop
                [ "$GW_STATUS" = 0 ] || bad="after the kills: exit status $GW_STATUS on SIGTERM"
            else
                bad="after the kills: the gateway died"
            fi
        else
            bad="after the kills: $(plain "$GW_LOG" | grep -E 'state|unusable|listening' | head -n 3)"
            gw_alive && gw_kill9
        fi
    fi
    local leftovers
    leftovers=$(ls -A "$state" | tr '\n' ' ')
    if [ -z "$bad" ]; then
        pass 4 "6 x kill -9 (during periodic and shutdown saves): every restart restored the state and the service started (state dir: $leftovers)"
    else
        fail 4 "kill -9 during state writes: $bad (state dir: $leftovers)"
    fi
}

# ---------------------------------------------------------------------------------------------
# Check 5: corrupted and unknown frames are counted, never fatal
# ---------------------------------------------------------------------------------------------
check_5() {
    local cfg="$WORK/c5.toml" why=""
    write_config "$cfg" "$WORK/c5.state" 30 true
    clip "$CLIP" "$WORK/c5.drive.log" 0 10
    local played
    played=$(lines "$WORK/c5.drive.log")
    # bad CRC: real frames of the drive with the CRC byte flipped
    local crc_frames=() f id data last
    for id in 120 121 130; do
        f=$(grep -m1 " $id#" "$WORK/c5.drive.log" | awk '{ print $3 }')
        data=${f#*#}
        last=$(printf '%02X' $((0x${data:14:2} ^ 0x5A)))
        crc_frames+=("$id#${data:0:14}$last")
    done
    local dlc_frames=("120#0102" "121#" "131#01020304050607")
    # out of range with a correct CRC: BEACON_INFO page 0 latitude 95 deg, page 1 longitude 200 deg
    local range_frames=(
        "$(frame_with_crc 130 $((0 | (999 << 4) | (950000000 << 20))))"
        "$(frame_with_crc 130 $((1 | (999 << 4) | (2000000000 << 20))))"
    )
    local unknown_frames=("7FF#0011223344556677" "310#0000000000000000" "12345678#00" "555#R")
    local all=("${crc_frames[@]}" "${dlc_frames[@]}" "${range_frames[@]}" "${unknown_frames[@]}")
    info "check 5: injecting ${all[*]}"

    dump_start "$WORK/c5.out.raw" "$OUTPUT_FILTER"
    sleep 0.3
    if ! gw_start c5 "$cfg"; then dump_stop_all; fail 5 "the gateway did not start"; return; fi
    canplayer -I "$WORK/c5.drive.log" "$IFACE=can0" &
    local player=$!
    sleep 3
    local sent=0 dead=""
    for f in "${all[@]}"; do
        cansend "$IFACE" "$f" || why="cansend $f failed"
        sent=$((sent + 1))
        sleep 0.2
        gw_alive || { dead="after $f"; break; }
    done
    wait "$player"
    sleep 0.5
    local t_end
    t_end=$(now)
    if [ -n "$dead" ]; then
        dump_stop_all
        wait "$GW_PID"; fail 5 "the gateway died $dead (status $?)"; GW_PID=""
        return
    fi
    gw_stop
    dump_stop_all
    frames_only "$WORK/c5.out.raw" >"$WORK/c5.out.log"
    local crc dlc range unk recv acc
    crc=$(summary_field "$GW_LOG" crc) dlc=$(summary_field "$GW_LOG" dlc)
    range=$(summary_field "$GW_LOG" range) unk=$(summary_field "$GW_LOG" unknown_id)
    recv=$(summary_field "$GW_LOG" received) acc=$(summary_field "$GW_LOG" accepted)
    local expect="crc=${#crc_frames[@]} dlc=${#dlc_frames[@]} range=${#range_frames[@]} unknown_id=${#unknown_frames[@]} received=$((played + ${#all[@]})) accepted=$played"
    local got="crc=$crc dlc=$dlc range=$range unknown_id=$unk received=$recv accepted=$acc"
    [ -z "$why" ] && [ "$GW_STATUS" != 0 ] && why="exit status $GW_STATUS after SIGTERM"
    [ -z "$why" ] && [ "$got" != "$expect" ] && why="counted $got, expected $expect"
    local late
    late=$(awk -v t="$t_end" '/^\(/ { if (substr($1, 2, length($1) - 2) + 0 > t - 2) n++ } END { print n + 0 }' "$WORK/c5.out.log")
    [ -z "$why" ] && [ "$late" -lt 5 ] && why="only $late output frames in the last 2 s (the service stopped sending)"
    plain "$GW_LOG" | grep -o 'rejected in the last.*' | head -n 2 | sed 's/^/info: check 5: warning: /'
    if [ -z "$why" ]; then
        pass 5 "bad and unknown frames counted ($got), service kept running and sending, exit 0"
    else
        fail 5 "$why"
    fi
}

# ---------------------------------------------------------------------------------------------
t_all=$(now)
# ---------------------------------------------------------------------------------------------
# Check 6: permanent errors on a CAN-capable kernel: `lo` is not a CAN interface (exit 68 with
# the advice), a missing interface is waited for (info line every 10 s) and SIGTERM still
# exits 0.
# ---------------------------------------------------------------------------------------------
check_6() {
    local log="$WORK/c6.lo.log" st rc why=""
    mkdir -p "$WORK/c6"
    timeout 10 "$BEACON_DR" run --can lo --state-dir "$WORK/c6" 2>"$log" >/dev/null
    rc=$?
    [ "$rc" = 68 ] || why="run --can lo exited $rc, want 68"
    [ -z "$why" ] && ! plain "$log" | grep -q 'lo is not a CAN interface' && why="no 'lo is not a CAN interface' line"
    [ -z "$why" ] && ! plain "$log" | grep -q 'ip -details link show type can' && why="no ip link advice"
    GW_LOG="$WORK/c6.missing.log"
    "$BEACON_DR" run --can bdrmissing0 --state-dir "$WORK/c6" 2>"$GW_LOG" >/dev/null &
    GW_PID=$!
    if [ -z "$why" ] && ! wait_line "$GW_LOG" 'still waiting for bdrmissing0 \(10 s\)' 14; then
        why="no 'still waiting for bdrmissing0 (10 s)' within 14 s"
    fi
    if gw_alive; then gw_stop; st="$GW_STATUS"; else wait "$GW_PID"; st=$?; GW_PID=""; fi
    [ -z "$why" ] && [ "$st" != 0 ] && why="the waiting service exited $st on SIGTERM"
    if [ -z "$why" ]; then
        pass 6 "run --can lo: exit 68 ($(plain "$log" | grep -o 'lo is not a CAN interface[^.]*')); a missing interface is waited for ('still waiting for bdrmissing0 (10 s)'), SIGTERM exit 0"
    else
        fail 6 "$why"
    fi
}

# ---------------------------------------------------------------------------------------------
# Check 7: a real car's recording on its own buses. The comma2k19 RAV4 drive (60 s, four
# buses, virtual beacons merged into can1 by `beacon-dr beacons add`) is played in real time
# with every recorded bus canN on vcanN: the car's powertrain bus on vcan0, the beacon
# receiver's bus on vcan1, the other two on vcan2/vcan3 (the Toyota's own id 0x130 on can3
# among them). The gateway runs the preset's [vehicle_bus] mapping on vcan0, reads beacons
# on vcan1 and sends there. Its live DR_LOCAL must equal the replay of what it was sent
# (check 1's comparison), BEACON_INFO must be only the virtual units' pages, and the live
# estimates must follow `beacon-dr replay` of the recording itself at the same drive time.
# ---------------------------------------------------------------------------------------------
# toml_get FILE SECTION KEY: a string value of a flat TOML file (the first KEY in [SECTION]).
toml_get() {
    awk -v want="$2" -v key="$3" '
        /^[ \t]*\[/ { sec = $0; sub(/^[ \t]*\[[ \t]*/, "", sec); sub(/[ \t]*\].*/, "", sec); next }
        sec == want && $0 ~ "^[ \t]*" key "[ \t]*=" {
            v = $0; sub(/^[^=]*=[ \t]*"/, "", v); sub(/".*/, "", v); print v; exit }' "$1"
}
# rav4_config PRESET OUT PERIOD_MS STATE_DIR: the preset with its interfaces renamed as the
# recording's buses are played (`interface = "canN"` -> "vcanN"), its DBC path made absolute,
# and [output] (on the beacon bus, every PERIOD_MS) and [gateway] of this test's own.
rav4_config() {
    local dir beacon
    dir=$(cd "$(dirname "$1")" && pwd)
    awk -v dir="$dir" '
        /^[ \t]*\[/ { sec = $0; sub(/^[ \t]*\[[ \t]*/, "", sec); sub(/[ \t]*\].*/, "", sec)
                      skip = (sec ~ /^(gateway|output)(\.|$)/) }
        skip { next }
        /^[ \t]*interface[ \t]*=[ \t]*"can[0-9]+"/ { sub(/"can/, "\"vcan") }
        /^[ \t]*dbc[ \t]*=[ \t]*"[^\/]/ { sub(/"/, "\"" dir "/") }
        { print }' "$1" >"$2"
    beacon=$(toml_get "$2" beacon_bus interface)
    [ -n "$beacon" ] || beacon=$(toml_get "$2" vehicle_bus interface)
    printf '\n[output]\ninterface = "%s"\nperiod_ms = %d\n\n' "$beacon" "$3" >>"$2"
    write_config "$2.gateway" "$4" 30 false
    cat "$2.gateway" >>"$2" && rm -f "$2.gateway"
}

# car_check N DIR WHAT: a car's recording DIR/drive.log (buses canN) with its mapping
# DIR/vehicle.toml, played on vcanN in FD mode (MTU 72: classic and CAN FD frames).
car_check() {
    local n="$1" RAV4="$2" what="$3" c="c$1"
    local cfg="$WORK/$c.toml" dense="$WORK/$c.dense.toml" rec="$WORK/$c.recording.log" r why=""
    rav4_config "$RAV4/vehicle.toml" "$cfg" 100 "$WORK/$c.state"
    rav4_config "$RAV4/vehicle.toml" "$dense" "$DENSE_PERIOD_MS" "$WORK/$c.state"
    local veh bea
    veh=$(toml_get "$cfg" vehicle_bus interface)
    bea=$(toml_get "$cfg" beacon_bus interface)
    [ -n "$bea" ] || bea="$veh"
    [ -n "$veh" ] || { fail "$n" "$RAV4/vehicle.toml has no [vehicle_bus] interface"; return; }
    # every recorded bus canN is played on vcanN (canplayer fails on a bus without one)
    # (no process substitution: the VM has no /dev/fd)
    local ifs=() assign=() i
    ifs=($(awk '/^\(/ && !($2 in s) { s[$2] = 1; print $2 }' "$RAV4/drive.log" | sort))
    for i in "${ifs[@]}"; do
        [[ "$i" =~ ^can[0-9]+$ ]] || { fail "$n" "the recording has a bus '$i': only canN are played (on vcanN)"; return; }
        if ! ip link show dev "v$i" >/dev/null 2>&1; then
            ip link add dev "v$i" type vcan || { fail "$n" "cannot create v$i"; return; }
            MADE_IFACES+=("v$i")
        fi
        # an FD-capable bus (a vcan's MTU is changed only while it is down; restored at exit)
        local mtu
        mtu=$(cat "/sys/class/net/v$i/mtu" 2>/dev/null || echo 16)
        if [ "$mtu" != 72 ]; then
            ip link set dev "v$i" down
            ip link set dev "v$i" mtu 72 || { fail "$n" "cannot set v$i's MTU to 72 (CAN FD)"; return; }
            MTU_RESTORE+=("v$i=$mtu")
        fi
        ip link set dev "v$i" txqueuelen 1000 up
        assign+=("v$i=$i")
    done
    # the recording as the buses it is played on name it: what `replay` of it reads
    awk '/^\(/ { if ($2 ~ /^can[0-9]+$/) $2 = "v" $2; print }' "$RAV4/drive.log" >"$rec"
    local pages passages foreign
    local counts
    counts=$(awk -v b="$bea" '
        { split($3, p, "#"); id = toupper(p[1]) }
        $2 == b && id == "130" { n++ } $2 == b && id == "131" { m++ } $2 != b && id == "130" { f++ }
        END { print n + 0, m + 0, f + 0 }' "$rec")
    read -r pages passages foreign <<<"$counts"
    info "check $n: the recording ($what): $(lines "$rec") frames on ${#ifs[@]} buses, played as ${assign[*]}; on $bea $pages BEACON_INFO pages and $passages BEACON_PASSAGE of virtual beacons, elsewhere $foreign frames of id 0x130 (the car's own)"

    # the bus as the gateway sees it (without its own outputs), and its outputs
    dump_start_on "$WORK/$c.in.raw" "$veh" "$bea,300~7F8"
    dump_start_on "$WORK/$c.out.raw" "$bea,300:7F8"
    sleep 0.3
    if ! gw_start "$c" "$cfg" || ! wait_line "$GW_LOG" "listening on $bea" 10; then
        dump_stop_all; gw_alive && gw_kill9
        fail "$n" "the gateway did not start listening on $veh and $bea: $(plain "$GW_LOG" | tail -n 3)"
        return
    fi
    local t0 t1 rc=0
    t0=$(now)
    canplayer -I "$RAV4/drive.log" "${assign[@]}" || rc=$?
    t1=$(now)
    sleep 0.5 # the last outputs
    if ! gw_alive; then
        dump_stop_all
        wait "$GW_PID"; fail "$n" "the gateway died during the drive (status $?)"; GW_PID=""
        return
    fi
    gw_stop
    dump_stop_all
    frames_only "$WORK/$c.in.raw" >"$WORK/$c.in.log"
    frames_only "$WORK/$c.out.raw" >"$WORK/$c.out.log"
    local drops
    drops=$(dropped "$WORK/$c.in.raw" "$WORK/$c.out.raw")
    [ -z "$drops" ] || info "check $n: candump itself dropped frames: $drops"
    info "check $n: played in $(elapsed "$t0" "$t1") s; captured $(lines "$WORK/$c.in.log") input frames on $veh and $bea, $(lines "$WORK/$c.out.log") output frames; $(plain "$GW_LOG" | grep -o 'summary: .*' | tail -n1)"
    plain "$GW_LOG" | grep -o 'listening on .*' | sed "s/^/info: check $n: /"
    [ "$rc" = 0 ] || { fail "$n" "canplayer ${assign[*]} failed (status $rc)"; return; }
    [ "$GW_STATUS" = 0 ] || { fail "$n" "the gateway exited with status $GW_STATUS after SIGTERM"; return; }

    # routing: BEACON_INFO and BEACON_PASSAGE read from the beacon bus only (the car's own
    # 0x130 is on another bus), every one of them
    local inf pa unk
    inf=$(summary_field "$GW_LOG" info) pa=$(summary_field "$GW_LOG" passage) unk=$(summary_field "$GW_LOG" unknown_id)
    [ "$inf/$pa" = "$pages/$passages" ] || why="accepted BEACON_INFO/BEACON_PASSAGE $inf/$pa, the virtual beacons sent $pages/$passages on $bea"
    [ -z "$why" ] && [ "$pages" -gt 0 ] && [ "$passages" -gt 0 ] || why="${why:-precondition: no virtual beacons on $bea in the recording}"
    if [ -z "$why" ]; then
        pass "$n" "routing: BEACON_INFO/BEACON_PASSAGE accepted $inf/$pa = the virtual beacons' on $bea (the $foreign frames of the car's own 0x130 on other buses not read; unknown_id=$unk)"
    else
        fail "$n" "routing: $why"
    fi

    # live == replay of the captured input (check 1's comparison, same tolerance)
    if ! dense_replay "$c" "$cfg" "$dense"; then fail "$n" "$REPLAY_WHY"; return; fi
    info "check $n: $(same_slot "$WORK/$c.live.track" "$WORK/$c.replay.track")"
    if r=$(compare_tracks "$WORK/$c.live.track" "$WORK/$c.dense.track"); then
        pass "$n" "$what, car on $veh through its mapping, beacons and outputs on $bea: live DR_LOCAL == replay of the captured input within $TOL_M m ($r)"
    else
        fail "$n" "$what: live DR_LOCAL differs from the replay of its capture ($r; tolerance $TOL_M m; see $ART/$c.*.track)"
    fi
    plain "$GW_LOG" | grep -o 'latency: .*' | sed "s/^/info: check $n: /"

    # live == replay of the recording itself, at the same drive time: canplayer's timing moves
    # the stamps, so within TOL_RUNS_M as two plays of a drive (check 2)
    if ! replay "$rec" "$WORK/$c.recording.dense.log" "$dense"; then
        fail "$n" "beacon-dr replay of the recording failed: $(tail -n 3 "$WORK/$c.recording.dense.log.stderr")"
        return
    fi
    grep -E 'interfaces:|accepted inputs:|beacons:' "$WORK/$c.recording.dense.log.stderr" | sed "s/^ */info: check $n: replay of the recording: /"
    local_track "$WORK/$c.recording.dense.log" >"$WORK/$c.recording.track"
    local b0
    b0=$(awk -v v="$veh" -v b="$bea" '/^\(/ && ($2 == v || $2 == b) { print substr($1, 2, length($1) - 2); exit }' "$rec")
    local gaps
    if r=$(TOL_M="$TOL_RUNS_M" compare_relative "$WORK/$c.live.track" "$WORK/$c.recording.track" "$(first_time "$WORK/$c.in.log")" "$b0"); then
        pass "$n" "live DR_LOCAL == replay of the recording itself, at the same drive time, within $TOL_RUNS_M m ($r)"
    elif gaps=$(stalled "$WORK/$c.in.log" "$veh" "$rec" "$veh"); then
        info "check $n: canplayer stalled ($gaps in the recording): the capture is not the recording's input, so live against the recording's replay is not held to $TOL_RUNS_M m ($r)"
    else
        fail "$n" "live DR_LOCAL differs from the replay of the recording ($r; tolerance $TOL_RUNS_M m; $gaps)"
    fi
}

check_7() {
    [ -n "$RAV4" ] || { [ -d "$DATA/rav4" ] && RAV4="$DATA/rav4"; }
    if [ -z "$RAV4" ] || [ ! -s "$RAV4/drive.log" ] || [ ! -s "$RAV4/vehicle.toml" ]; then
        echo "SKIP: check 7: no RAV4 drive (--rav4 DIR with drive.log and vehicle.toml; tests/vcan_gateway.rs prepares it where ../shared/realdata/comma2k19-rav4/ exists)"
        return
    fi
    car_check 7 "$RAV4" "RAV4 drive"
}

# ---------------------------------------------------------------------------------------------
# Check 8: a car that sends CAN FD frames. DATA/canfd/drive.log is the simulated drive with its
# yaw rate, wheel speeds and gear as a CAN FD car's frames (opendbc's hyundai_canfd layout,
# 32/24/16 bytes, the gear in the car's own id 0x130) on can0 and the beacons on can1, and
# DATA/canfd/vehicle.toml its mapping (tests/vcan_gateway.rs writes both). The same checks as
# check 7: routing, live == replay of the capture, live == replay of the recording.
# ---------------------------------------------------------------------------------------------
check_8() {
    if [ ! -s "$DATA/canfd/drive.log" ] || [ ! -s "$DATA/canfd/vehicle.toml" ]; then
        echo "SKIP: check 8: no CAN FD drive in $DATA/canfd (drive.log and vehicle.toml; tests/vcan_gateway.rs writes them)"
        return
    fi
    car_check 8 "$DATA/canfd" "CAN FD car"
}

wants 1 && check_1
wants 2 && check_2
{ wants 3 || wants 4; } && check_3_4
wants 5 && check_5
wants 6 && check_6
wants 7 && check_7
wants 8 && check_8
info "integration checks took $(elapsed "$t_all" "$(now)") s; artifacts in $ART"
echo "integration: $passed passed, $failed failed"
[ "$failed" = 0 ] && [ "$passed" -gt 0 ]
