#!/usr/bin/env bash
# The whole test suite, as on a fresh machine: installs what the tests need where missing
# (apt: qemu-system-x86, busybox-static, can-utils, ...; PyPI: cantools; a Debian kernel for
# the CAN VM), then runs every test: unit, property, cantools cross-check, scenarios, and the
# SocketCAN integration tests on a real vcan bus (in a qemu VM where the kernel has no CAN).
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/install-test-deps.sh
bash tools/check-core.sh
bash tools/check-service.sh
cargo test --workspace --all-targets --no-fail-fast "$@"
