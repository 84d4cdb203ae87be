#!/usr/bin/env bash
# The README's executor lateness rows: a 60 s run of controller-rt (release) at RATE Hz beside
# `sim-plant serve --plant jaco2` (gravity-compensated torque mode, same rate) with a learner
# stub running episodes the whole time, then the figures of controller-rt's --summary.
#
#   controller-rt/scripts/lateness.sh RATE [fifo] [SECONDS]
#
# `fifo`: the tick thread under SCHED_FIFO 80 with mlockall (the plant stays SCHED_OTHER).
# The hold/reset gains are the ones the three-process test uses (tests/tests/three_process.rs):
# the shipped ones are unstable on the rigid-body Jaco model once an episode moves the wrist.
# Needs `cargo build --release -p controller-rt -p sim-plant --bins`.
set -euo pipefail
cd "$(dirname "$0")/../.."
rate=${1:?usage: lateness.sh RATE [fifo] [SECONDS]}
mode=${2:-other}
secs=${3:-60}
bin=target/release
prefix="lateness_$$"
dir=$(mktemp -d)
trap 'kill $(jobs -p) 2>/dev/null || true; rm -rf "$dir"' EXIT

sed -e 's/^token = .*/token = 77/' \
    -e "s/^rate_hz = .*/rate_hz = $rate/" \
    -e 's/^kp = \[.*/kp = [4.4, 45.0, 7.7, 0.87, 0.48, 0.11]/' \
    -e 's/^kd = \[.*/kd = [0.44, 4.5, 0.77, 0.087, 0.048, 0.011]/' \
    config/jaco2.toml > "$dir/c.toml"
if [ "$mode" = fifo ]; then
    sed -i -e 's/^sched_fifo_priority = .*/sched_fifo_priority = 80/' -e 's/^mlockall = .*/mlockall = true/' "$dir/c.toml"
fi

"$bin/sim-plant" serve --plant jaco2 --mode gravity_compensated_torque --rate "$rate" \
    --prefix "$prefix" --token 77 > "$dir/plant.json" 2> "$dir/plant.err" &
sleep 0.5
RUST_LOG=warn "$bin/controller-rt" --config "$dir/c.toml" --prefix "$prefix" \
    --duration "$secs" --summary "$dir/s.json" 2> "$dir/ctrl.err" &
ctrl=$!
sleep 0.5
"$bin/learner-stub" --prefix "$prefix" --token 77 --episodes 100000 --linger --dx 18 --du 6 \
    --horizon 100 --dt 0.05 --gain-scale 1e-6 --noise 1e-4 \
    --reset-q 4.8046852,2.92482,1.002,4.2031852,1.4458,1.3233 > "$dir/stub.out" &
load0=$(cut -d' ' -f1 /proc/loadavg)
wait "$ctrl"
load1=$(cut -d' ' -f1 /proc/loadavg)
python3 - "$dir/s.json" "$rate" "$mode" "$load0" "$load1" <<'EOF'
import json, sys
s = json.load(open(sys.argv[1]))
l, c = s["lateness_us"], s["compute_us"]
print(f"{sys.argv[2]} Hz {sys.argv[3]} (load average {sys.argv[4]} -> {sys.argv[5]}): "
      f"ticks {s['ticks']}, deadline misses {s['deadline_misses']} ({s['skipped_periods']} skipped), "
      f"longest run {s['max_consecutive_misses']}, lateness p50/p99/p99.9/max "
      f"{l['p50']} / {l['p99']} / {l['p999']} / {l['max']} us, compute p50/p99/max "
      f"{c['p50']} / {c['p99']} / {c['max']} us, episodes {s['episodes']}, "
      f"allocations after start {s['allocations_after_start']}")
EOF
