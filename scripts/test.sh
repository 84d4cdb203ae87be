#!/usr/bin/env bash
# The whole test suite, exactly as CI runs it (.ci/run calls this after installing what a fresh
# machine lacks): formatting, lints, every test of the workspace, and the no_std build.
set -euo pipefail
cd "$(dirname "$0")/.."

echo "== the repository stands alone (no path outside it in any tracked file)"
# A user's clone has nothing beside it, so no tracked file may name the reference folder beside the
# checkout or an absolute path of a developer's machine. (CI runs with that folder beside the
# clone, so a test reading it would pass there and fail for every user.)
outside=$(git grep -nIE '\.\./shared([^-]|$)|(^|[^A-Za-z0-9_.~-])/(work|root|home)/[A-Za-z]' -- . || true)
if [ -n "$outside" ]; then
  echo "tracked files name a path outside the repository:"
  echo "$outside"
  exit 1
fi

echo "== no import cycles between the modules of any crate"
python3 scripts/check_module_cycles.py

echo "== cargo fmt --check"
cargo fmt --all -- --check

echo "== cargo clippy (all targets, -D warnings)"
cargo clippy --workspace --all-targets --locked -- -D warnings

echo "== no_std + no alloc build of shared-types (staticlib with its own panic handler)"
cargo build --release --locked --manifest-path shared-types/nostd-check/Cargo.toml

echo "== doctests (nextest does not run them; before nextest, whose summary closes the run)"
cargo test --workspace --locked --doc

echo "== loom model checks of the lock-free hand-over (handover/tests/loom.rs)"
# Every interleaving of the tick and the intake up to 3 preemptions, with loom's atomics and cells
# (handover built with --cfg loom). A target directory of its own: --cfg loom in RUSTFLAGS would
# otherwise invalidate the main build's cache. Cold 3 min 22 s on 2 loaded cores, nearly all of it
# building loom's dependencies; the checks themselves take 2-4 s (docs/design.md).
LOOM_MAX_PREEMPTIONS=3 RUSTFLAGS="--cfg loom" CARGO_TARGET_DIR=target/loom \
  cargo test -p handover --release --locked --test loom

echo "== the stand-in for the vendor's Kinova library (a cdylib: nextest does not build it)"
# tests/tests/bridge_*.rs load target/debug/libkinova_standin.so into jaco-bridge
# (hil_tests::bridge::standin_sdk).
cargo build -p kinova-standin --locked

echo "== tests (nextest: one process per test, so iceoryx2 nodes and allocation counters never mix)"
cargo nextest run --workspace --locked --no-fail-fast

