#!/usr/bin/env bash
# Cross-build botlab for the MBot's Raspberry Pi (aarch64) and smoke-run it under qemu.
# Not part of .ci/run: the target's standard library is a download that may not be reachable.
set -euo pipefail
cd "$(dirname "$0")/.."
target=aarch64-unknown-linux-gnu
rustup target add "$target"
if ! command -v aarch64-linux-gnu-gcc >/dev/null 2>&1; then
    apt-get update -qq && apt-get install -y -qq gcc-aarch64-linux-gnu libc6-dev-arm64-cross
fi
if ! command -v qemu-aarch64-static >/dev/null 2>&1; then
    apt-get update -qq && apt-get install -y -qq qemu-user-static
fi
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc
cargo build --release --target "$target"
bin="target/$target/release/botlab"
file "$bin" 2>/dev/null || true
out=$(mktemp -d)
qemu-aarch64-static -L /usr/aarch64-linux-gnu "$bin" sim --out "$out" --max-sim-time 60
grep -q '"outcome": "succeeded"' "$out/summary.json"
echo "aarch64 build runs the square mission under qemu: $out/summary.json"
