#!/usr/bin/env bash
# The whole test suite, exactly as CI runs it (.ci/run calls this after installing what a fresh
# machine lacks): formatting, lints, every test of the workspace, and the no_std build.
set -euo pipefail
cd "$(dirname "$0")/.."

echo "== cargo fmt --check"
cargo fmt --all -- --check

echo "== cargo clippy (all targets, -D warnings)"
cargo clippy --workspace --all-targets --locked -- -D warnings

echo "== no_std + no alloc build of shared-types (staticlib with its own panic handler)"
cargo build --release --locked --manifest-path shared-types/nostd-check/Cargo.toml

echo "== tests (nextest: one process per test, so iceoryx2 nodes and allocation counters never mix)"
cargo nextest run --workspace --locked --no-fail-fast
