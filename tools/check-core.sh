#!/usr/bin/env bash
# The sans-IO rule as the compiler's: the core crate builds on its own, and nothing it
# depends on (normal or build dependencies) is an async runtime, a socket library, a CLI
# parser, a plotting library or the binary's error type.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --quiet -p beacon-dr-core
forbidden='^(tokio|socketcan|clap|plotters|anyhow|indicatif|socket2|mio)$'
deps=$(cargo tree -p beacon-dr-core -e normal,build --prefix none --format '{p}' | awk '{print $1}' | sort -u)
bad=$(grep -E "$forbidden" <<<"$deps" || true)
if [ -n "$bad" ]; then
  echo "check-core: beacon-dr-core must stay sans-IO, but depends on: $bad" >&2
  exit 1
fi
echo "check-core: beacon-dr-core builds alone; dependencies: $(tr '\n' ' ' <<<"$deps")"
