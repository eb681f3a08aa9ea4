#!/usr/bin/env bash
# Build (and optionally run) the fuzz targets.
#   fuzz/run.sh                     build both targets (what CI does); skips without cargo-fuzz
#   fuzz/run.sh RUNS [TARGET]       build, then run RUNS executions of TARGET (default:
#                                   decoder; the other is controller) on one core
# The toolchain here is stable; cargo-fuzz passes -Z sanitizer flags, which stable
# rustc accepts only with RUSTC_BOOTSTRAP=1.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
if ! cargo fuzz --version >/dev/null 2>&1; then
    echo "fuzz: SKIP (cargo-fuzz not installed; cargo install cargo-fuzz)"
    exit 0
fi
cd "$here"
export RUSTC_BOOTSTRAP=1
cargo fuzz build -O
echo "fuzz: built targets: $(cargo fuzz list | tr '\n' ' ')"
if [ "${1:-}" != "" ]; then
    target="${2:-decoder}"
    mkdir -p "corpus/$target"
    cargo fuzz run -O "$target" "corpus/$target" -- -runs="$1" -max_len=2048 -print_final_stats=1
fi
