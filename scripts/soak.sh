#!/usr/bin/env bash
# The soak with faults (not in CI): sim-plant serve, controller-rt and learner run on the point mass,
# on the wall clock at a time scale, while a seeded fault injector kills and restarts the learner,
# stalls the plant, sends bad and untrusted policies and forged records, and loads the CPU; then
# the checks and the figures (docs/reliability.md, "The soak").
#
#   scripts/soak.sh                                   30 min at 5x, seed 1, output runs/soak-<time>
#   DURATION_S=300 SEED=7 OUT=runs/soak-trial scripts/soak.sh
#   scripts/soak.sh --mean-gap-s 20                   extra flags go to the driver (soak --help)
#
# Environment: DURATION_S (wall seconds, default 1800), TIME_SCALE (default 5), SEED (default 1),
# OUT (output folder, must not exist or be empty), PREFIX (iceoryx2 prefix, default unique).
# Builds the release binaries first; exit 0 when every check passed, 1 when one failed, 130 on
# Ctrl-C (the driver stops its processes and still writes the figures so far).
set -euo pipefail
cd "$(dirname "$0")/.."

duration=${DURATION_S:-1800}
scale=${TIME_SCALE:-5}
seed=${SEED:-1}
out=${OUT:-runs/soak-$(date -u +%Y%m%d-%H%M%S)}
prefix=${PREFIX:-}

cargo build --release --locked --workspace --bins
args=(--out "$out" --duration-s "$duration" --time-scale "$scale" --seed "$seed")
[ -z "$prefix" ] || args+=(--prefix "$prefix")
# exec: Ctrl-C and SIGTERM reach the driver, which stops the processes it started.
exec target/release/soak "${args[@]}" "$@"
