#!/usr/bin/env bash
# Reference policies on every built-in SMAC-like map at both clocks (`env.timing`): the random
# policy (uniform over available actions) and SMAC's scripted heuristic, 200 episodes from seed
# 1000. Prints a Markdown table (docs/results.md, "SMAC-like reference policies").
#
#   scripts/smac_reference.sh [EPISODES] > docs/results/smac_reference.md
set -euo pipefail
cd "$(dirname "$0")/.."
episodes=${1:-200}
bin=${SRSV:-target/release/srsv}
[ -x "$bin" ] || cargo build --release --quiet
maps="3m 8m 2s3z 3s5z MMM MMM2 8m_vs_9m 10m_vs_11m 5m_vs_6m 3s_vs_5z 27m_vs_30m"
row() { # map timing policy -> "return | length | win"
  "$bin" eval --env smac --map "$1" --policy "$3" --episodes "$episodes" --seed 1000 \
    --set "env.timing=\"$2\"" --json |
    python3 -c 'import json,sys; m=json.load(sys.stdin)["populations"][0]["metrics"]; print("%.2f | %.1f | %.3f" % (m["return"]["mean"], m["length"]["mean"], m["win_rate"]["mean"]))'
}
echo "| map | random, smac: return / length / win | random, smaclite | heuristic win, smac | heuristic win, smaclite |"
echo "|---|---|---|---:|---:|"
for m in $maps; do
  rs=$(row "$m" smac random); rl=$(row "$m" smaclite random)
  hs=$(row "$m" smac heuristic | awk -F' [|] ' '{print $3}'); hl=$(row "$m" smaclite heuristic | awk -F' [|] ' '{print $3}')
  echo "| $m | ${rs//|//} | ${rl//|//} | $hs | $hl |"
done
