#!/usr/bin/env bash
# The README's learning figures, reproduced: runs `learner demo` for each scenario and seed and
# prints one line per run from its summary.json, then the mean per scenario.
#
#   scripts/figures.sh [SCENARIO...]      SCENARIO: arm2d, pointmass, jaco2 (default: all three)
#   SEEDS="1 2 3" OUT=runs/figures scripts/figures.sh arm2d
#
# Needs python3 (standard library only) to read the summaries. Takes about 1 min per Box2D run
# and 5 min per Jaco 2 run on this project's 2-core machine kind (real-time mode).
set -euo pipefail
cd "$(dirname "$0")/.."

scenarios=("$@")
[ ${#scenarios[@]} -gt 0 ] || scenarios=(arm2d pointmass jaco2)
seeds=${SEEDS:-"1 2 3"}
out=${OUT:-runs/figures-$(date +%Y%m%d-%H%M%S)}

cargo build --release --locked -p learner -p controller-rt -p sim-plant
mkdir -p "$out"
for s in "${scenarios[@]}"; do
  case "$s" in
    arm2d|pointmass) extra=(--time-scale 10) ;;
    jaco2) extra=() ;;
    *) echo "figures.sh: unknown scenario '$s' (arm2d, pointmass, jaco2)" >&2; exit 2 ;;
  esac
  for seed in $seeds; do
    dir="$out/$s-seed$seed"
    echo "== $s seed $seed -> $dir"
    start=$(date +%s)
    ./target/release/learner demo --plant "$s" --seed "$seed" --run-dir "$dir" "${extra[@]}" >"$dir.log" 2>&1 \
      || { echo "learner demo failed; see $dir.log" >&2; exit 1; }
    echo "$(( $(date +%s) - start ))" > "$dir/wall_seconds"
  done
done

python3 - "$out" <<'PY'
import json, os, sys
out = sys.argv[1]
runs = {}
for name in sorted(os.listdir(out)):
    p = os.path.join(out, name, "summary.json")
    if not os.path.isfile(p):
        continue
    s = json.load(open(p))
    s["wall"] = int(open(os.path.join(out, name, "wall_seconds")).read())
    runs.setdefault(name.rsplit("-seed", 1)[0], []).append((name, s))
def f(v, fmt):
    return "—" if v is None else format(v, fmt)
keys = [("mean_cost_last", ".2f"), ("noise_free_cost_last", ".2f"), ("known_model_optimal_cost", ".2f"),
        ("final_ee_distance", ".4f"), ("final_joint_error", ".3f"), ("learner_ms_per_iteration", ".1f"),
        ("torque_limit_violations", "d"), ("wall", "d")]
print("\nrun | " + " | ".join(k for k, _ in keys))
for scen, rs in runs.items():
    for name, s in rs:
        print(name + " | " + " | ".join(f(s.get(k), fm) for k, fm in keys))
    means = []
    for k, fm in keys:
        vals = [s.get(k) for _, s in rs if isinstance(s.get(k), (int, float))]
        means.append(f(sum(vals) / len(vals), ".4f" if fm == "d" else fm) if vals else "—")
    print(f"{scen} mean of {len(rs)} | " + " | ".join(means))
PY
