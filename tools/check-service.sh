#!/usr/bin/env bash
# The ECU service build: `beacon-dr` without the `tools` feature (run and replay, NMEA
# included), in the size-optimised `service` profile. Checks that it links only libc, libm
# and libgcc_s (and the loader and vDSO), that it has exactly the service's commands, and
# that it stays within 2 MB; prints its size and the duplicate crates of the service build.
set -euo pipefail
cd "$(dirname "$0")/.."
TARGET_DIR="${BEACON_DR_SERVICE_TARGET:-target/service}"
cargo build --quiet --profile service --no-default-features --target-dir "$TARGET_DIR"
bin="$TARGET_DIR/service/beacon-dr"
say() { printf 'check-service: %s\n' "$*"; }

libs=$(ldd "$bin" | awk '{print $1}')
bad=$(grep -Ev '^(linux-vdso\.so\.1|libgcc_s\.so\.1|libm\.so\.6|libc\.so\.6|/lib64/ld-linux-x86-64\.so\.2)$' <<<"$libs" || true)
if [ -n "$bad" ]; then
    say "FAIL: the service binary links more than libc, libm, libgcc_s: $bad"
    exit 1
fi
say "ldd: $(tr '\n' ' ' <<<"$libs")"

cmds=$("$bin" --help | awk '/^Commands:/ {on = 1; next} on && NF == 0 {exit} on {print $1}' | tr '\n' ' ')
if [ "$cmds" != "replay run help " ]; then
    say "FAIL: the service binary's commands are '$cmds', want 'replay run help'"
    exit 1
fi

size=$(stat -c %s "$bin")
say "stripped size: $size bytes ($(awk -v s="$size" 'BEGIN { printf "%.2f", s / 1048576 }') MiB), limit 2 MiB"
if [ "$size" -gt $((2 * 1024 * 1024)) ]; then
    say "FAIL: the service binary is over 2 MiB"
    exit 1
fi
dups=$(cargo tree --no-default-features -e normal -d --depth 0 --prefix none --format '{p}' 2>/dev/null | awk 'NF {print $1, $2}' | sort -u | tr '\n' ';')
say "duplicate crates in the service build: ${dups:-none}"
