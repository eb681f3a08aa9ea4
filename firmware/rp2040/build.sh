#!/usr/bin/env bash
# Cross-build the RP2040 dome firmware when the thumbv6m target can be had; otherwise
# say why and succeed, because the controller logic is covered by host tests anyway.
# Usage: firmware/rp2040/build.sh            (from anywhere)
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
target=thumbv6m-none-eabi

if ! command -v rustup >/dev/null 2>&1; then
    echo "rp2040 firmware: SKIP (no rustup, cannot add $target)"
    exit 0
fi
if ! rustup target list --installed 2>/dev/null | grep -qx "$target"; then
    if ! rustup target add "$target" >/dev/null 2>&1; then
        echo "rp2040 firmware: SKIP (rustup target add $target failed)"
        exit 0
    fi
fi

cd "$here"
cargo build --release --locked
elf="${CARGO_TARGET_DIR:-$here/target}/$target/release/rgbn-dome-rp2040"
echo "rp2040 firmware: built $elf"
# The boot block must be at the very start of flash or the image does not boot.
if command -v rust-objdump >/dev/null 2>&1; then objdump=rust-objdump
elif command -v llvm-objdump >/dev/null 2>&1; then objdump=llvm-objdump
elif command -v arm-none-eabi-objdump >/dev/null 2>&1; then objdump=arm-none-eabi-objdump
else
    # Fall back to reading the ELF section table with the host's readelf.
    objdump=""
fi
if [ -n "$objdump" ]; then
    line="$($objdump -h "$elf" | awk '$2 == ".boot2" {print $4, $3}')"
elif command -v readelf >/dev/null 2>&1; then
    line="$(readelf -SW "$elf" | awk '{for (i = 1; i <= NF; i++) if ($i == ".boot2") print $(i+2), $(i+4)}')"
else
    echo "rp2040 firmware: no objdump/readelf, .boot2 placement not checked"
    exit 0
fi
addr="${line%% *}"; size="${line##* }"
if [ "$((16#$addr))" -ne "$((16#10000000))" ] || [ "$((16#$size))" -ne 256 ]; then
    echo "rp2040 firmware: FAIL: .boot2 at 0x$addr size 0x$size, must be 0x10000000 size 0x100" >&2
    exit 1
fi
echo "rp2040 firmware: .boot2 at 0x10000000, 256 bytes: ok"
