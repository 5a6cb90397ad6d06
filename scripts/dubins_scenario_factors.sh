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

tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
# The `paper` scenario's settings as `srsv config show` resolves them (one description: the
# preset table in srsv-envs), without the action mode.
printf '[env]\nname = "dubins"\nscenario = "paper"\n' > "$tmp/paper.toml"
mapfile -t paper < <("$srsv" config show --config "$tmp/paper.toml" |
    awk -F'  # ' '$2 ~ /^scenario paper:/ { split($1, kv, " = "); if (kv[1] != "action") print kv[1] "=" (kv[2] ~ /^[0-9.]+$/ ? sprintf("%g", kv[2]) : kv[2]) }')
[ "${#paper[@]}" -gt 0 ] || { echo "error: srsv config show listed no paper scenario settings" >&2; exit 1; }
variants=("ours (srsv scenario defaults)|")
all_sets=""
for kv in "${paper[@]}"; do
    variants+=("${kv/=/ = }|--set env.$kv")
    all_sets+=" --set env.$kv"
done
variants+=("max_travel = 6 (anywhere in 4 x 4)|--set env.max_travel=6.0")
variants+=("all paper settings (${paper[*]})|${all_sets# }")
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
