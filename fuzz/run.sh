#!/usr/bin/env bash
# Builds and runs the Ogawa fuzz target with cargo-fuzz's instrumentation,
# adding --ignore-rust-version (openusd declares rustc 1.96; cargo-fuzz cannot
# pass the flag). Usage: fuzz/run.sh [SECONDS]   (default 600)
set -euo pipefail
cd "$(dirname "$0")"
secs="${1:-600}"
export RUSTC_BOOTSTRAP=1 ASAN_OPTIONS="detect_odr_violation=0"
export RUSTFLAGS="-Cpasses=sancov-module -Cllvm-args=-sanitizer-coverage-level=4 -Cllvm-args=-sanitizer-coverage-inline-8bit-counters -Cllvm-args=-sanitizer-coverage-pc-table -Cllvm-args=-sanitizer-coverage-trace-compares --cfg fuzzing -Zsanitizer=address -Cdebug-assertions -Ccodegen-units=1"
cargo build --manifest-path Cargo.toml --target x86_64-unknown-linux-gnu --release --ignore-rust-version --bin ogawa
mkdir -p corpus/ogawa artifacts/ogawa
exec target/x86_64-unknown-linux-gnu/release/ogawa corpus/ogawa -artifact_prefix=artifacts/ogawa/ -max_total_time="$secs" -rss_limit_mb=2048 -max_len=65536 -print_final_stats=1
