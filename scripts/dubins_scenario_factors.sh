#!/usr/bin/env bash
# Which DubinsCar setting makes our scenario easier or harder than the paper's: evaluates one
# trained policy (greedy) under our defaults, under each `paper` scenario setting alone (except the
# action mode, which a trained policy cannot change), under goals anywhere in the 4 x 4 training
# area (max_travel 6 > its diagonal), and under all of the paper's settings together.
#
#   scripts/dubins_scenario_factors.sh CHECKPOINT [POPULATIONS] [EPISODES] [SEED] > table.md
#
# POPULATIONS default 8,64,256; EPISODES per population default 100 at 8 cars, 20 above; SEED 5000.
set -euo pipefail
ckpt=${1:?usage: scripts/dubins_scenario_factors.sh CHECKPOINT [POPULATIONS] [EPISODES] [SEED]}
pops=${2:-8,64,256}
episodes=${3:-}
seed=${4:-5000}
srsv=${SRSV:-target/release/srsv}
[ -x "$srsv" ] || { echo "error: $srsv not found (cargo build --release, or set SRSV)" >&2; exit 2; }

variants=(
    "ours (max_travel 3, N obstacles, freeze 0.1)|"
    "obstacles = 8 at every N|--set env.obstacles=8"
    "freeze_radius = 0.025|--set env.freeze_radius=0.025"
    "max_travel = 4|--set env.max_travel=4.0"
    "max_travel = 6 (anywhere in 4 x 4)|--set env.max_travel=6.0"
    "all paper settings (8 obstacles, freeze 0.025, max_travel 4)|--set env.obstacles=8 --set env.freeze_radius=0.025 --set env.max_travel=4.0"
)
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
echo "Policy \`$ckpt\`, greedy, seed $seed; reach / safe / success per population (mean over episodes)."
echo "Command: \`scripts/dubins_scenario_factors.sh $*\`"
echo
header="| setting |"
rule="|---|"
IFS=, read -ra plist <<< "$pops"
for p in "${plist[@]}"; do header+=" $p cars |"; rule+="---:|"; done
echo "$header"
echo "$rule"
for v in "${variants[@]}"; do
    name=${v%%|*}
    sets=${v#*|}
    row="| $name |"
    for p in "${plist[@]}"; do
        n=${episodes:-$([ "$p" -le 8 ] && echo 100 || echo 20)}
        # shellcheck disable=SC2086
        "$srsv" eval --checkpoint "$ckpt" --agents "$p" --episodes "$n" --seed "$seed" --greedy --json $sets > "$tmp/out.json"
        row+=" $(python3 -c '
import json, sys
m = json.load(open(sys.argv[1]))["populations"][0]["metrics"]
print(" / ".join("%.3f" % m[k]["mean"] for k in ("reach_ratio", "safe_ratio", "success_ratio")))
' "$tmp/out.json") |"
    done
    echo "$row"
done
