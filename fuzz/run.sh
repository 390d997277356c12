#!/usr/bin/env bash
# Builds and runs a fuzz target (ogawa, c3d, trc, usd, config, model) with cargo-fuzz's
# instrumentation, adding --ignore-rust-version (openusd declares rustc 1.96;
# cargo-fuzz cannot pass the flag). A run over -timeout seconds counts as a
# crash (a hang). Usage: fuzz/run.sh [TARGET] [SECONDS]   (default: ogawa 600)
set -euo pipefail
cd "$(dirname "$0")"
target="ogawa"
if [[ $# -gt 0 && ! "$1" =~ ^[0-9]+$ ]]; then target="$1"; shift; fi
secs="${1:-600}"
export RUSTC_BOOTSTRAP=1 ASAN_OPTIONS="detect_odr_violation=0"
export RUSTFLAGS="-Cpasses=sancov-module -Cllvm-args=-sanitizer-coverage-level=4 -Cllvm-args=-sanitizer-coverage-inline-8bit-counters -Cllvm-args=-sanitizer-coverage-pc-table -Cllvm-args=-sanitizer-coverage-trace-compares --cfg fuzzing -Zsanitizer=address -Cdebug-assertions -Ccodegen-units=1"
cargo build --manifest-path Cargo.toml --target x86_64-unknown-linux-gnu --release --ignore-rust-version --bin "$target"
mkdir -p "corpus/$target" "artifacts/$target"
exec "target/x86_64-unknown-linux-gnu/release/$target" "corpus/$target" -artifact_prefix="artifacts/$target/" -max_total_time="$secs" -timeout=10 -rss_limit_mb=2048 -max_len=65536 -print_final_stats=1
