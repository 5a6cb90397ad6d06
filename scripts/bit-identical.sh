#!/usr/bin/env bash
# Bit-identity check for refactors that must not change numbers (the block-library issue's
# stages): short runs of every algorithm x value mode, continuous (DubinsCar) and discrete (SMAC)
# actions, compared with reference outputs made by the pre-refactor binary.
#
#   scripts/bit-identical.sh make  OLD_SRSV [DIR]   # reference outputs from the old binary
#   scripts/bit-identical.sh check NEW_SRSV [DIR]   # rerun with the new binary, compare
#   ONLY="smac_3m_gnn dubins8_gnn" scripts/bit-identical.sh ...   # some cases only
#
# DIR defaults to tests/bit-identical: the first nine cases' outputs are commit 7ae378e's binary's,
# the later ones f892295's (identical to 7ae378e's on the nine), all made on this project's AVX2 +
# FMA machine (tests/bit-identical/MADE_WITH).
# Compared: metrics.csv without its timing columns (run_dir.rs TIME_COLUMNS) and eval.jsonl.
# The numbers are the CPU engine's on this machine's instruction set; a machine with other
# SIMD kernels (AVX-512 gemm) may give other bits for both binaries, so make and check on the
# same machine.
set -euo pipefail
mode=${1:?make|check}; bin=$(realpath "${2:?srsv binary}"); dir=$(realpath -m "${3:-tests/bit-identical}")
cd "$(dirname "$0")/.."
cases=(
  "dubins8|configs/dubins8.toml|--set train.epochs=3 --set train.eval_every=3 --set eval.episodes=4"
  "dubins8_srsv_full|configs/dubins8.toml|--set train.epochs=2 --set train.eval_every=2 --set eval.episodes=2 --set model.value=\"srsv\""
  "dubins8_mat|configs/dubins8.toml|--set train.epochs=3 --set train.eval_every=3 --set eval.episodes=4 --set algo.name=\"mat\""
  "dubins8_mappo|configs/dubins8.toml|--set train.epochs=3 --set train.eval_every=3 --set eval.episodes=4 --set algo.name=\"mappo\""
  "smac_3m|configs/smac_3m.toml|--set train.epochs=3 --set train.eval_every=3 --set eval.episodes=4"
  "smac_3m_branches|configs/smac_3m.toml|--set train.epochs=3 --set train.eval_every=3 --set eval.episodes=4 --set model.value_branches=2"
  "mappo_smac_3m|configs/mappo_smac_3m.toml|--set train.epochs=3 --set train.eval_every=3 --set eval.episodes=4"
  "rmappo_smac_3m|configs/mappo_smac_3m.toml|--set train.epochs=3 --set train.eval_every=3 --set eval.episodes=4 --set algo.name=\"rmappo\""
  "a2po_smac_3m|configs/a2po_smac_3m.toml|--set train.epochs=3 --set train.eval_every=3 --set eval.episodes=4"
  "smac_3m_enc|configs/smac_3m.toml|--set train.epochs=2 --set train.eval_every=2 --set eval.episodes=4 --set model.arch=\"enc\" --set model.value=\"mat\""
  "smac_3m_dec|configs/smac_3m.toml|--set train.epochs=2 --set train.eval_every=2 --set eval.episodes=4 --set algo.name=\"srsv\" --set model.arch=\"dec\""
  "smac_3m_mlp|configs/smac_3m.toml|--set train.epochs=2 --set train.eval_every=2 --set eval.episodes=4 --set algo.name=\"srsv\" --set model.arch=\"mlp\""
  "smac_3m_gnn|configs/smac_3m.toml|--set train.epochs=2 --set train.eval_every=2 --set eval.episodes=4 --set algo.name=\"srsv\" --set model.arch=\"gnn\""
  "dubins8_gnn|configs/dubins8.toml|--set train.epochs=2 --set train.eval_every=2 --set eval.episodes=2 --set model.arch=\"gnn\""
)
# Cases after the first nine: references made with f892295's binary (bit-identical to 7ae378e's
# on the first nine), see MADE_WITH.
only=${ONLY:-}
strip() { python3 - "$1" <<'PY'
import csv, sys
TIME = {"wall_s", "env_steps_per_s", "env_s", "decode_s", "update_s"}
rows = list(csv.reader(open(sys.argv[1])))
keep = [i for i, h in enumerate(rows[0]) if h not in TIME]
for r in rows:
    print(",".join(r[i] for i in keep))
PY
}
mkdir -p "$dir"
fail=0
for c in "${cases[@]}"; do
  IFS='|' read -r name cfg args <<<"$c"
  if [ -n "$only" ] && [[ " $only " != *" $name "* ]]; then continue; fi
  run=$(mktemp -d)
  eval "\"$bin\" train --config \"$cfg\" $args --set train.threads=2 --out \"$run/r\"" >"$run/log" 2>&1 \
    || { echo "$name: train failed"; tail -3 "$run/log"; fail=1; continue; }
  if [ "$mode" = make ]; then
    strip "$run/r/metrics.csv" >"$dir/$name.metrics.csv"
    cp "$run/r/eval.jsonl" "$dir/$name.eval.jsonl"
    echo "$name: reference written (say in $dir/MADE_WITH which commit's binary made it)"
  else
    if cmp -s <(strip "$run/r/metrics.csv") "$dir/$name.metrics.csv" && cmp -s "$run/r/eval.jsonl" "$dir/$name.eval.jsonl"; then
      echo "$name: identical"
    else
      echo "$name: DIFFERS"; fail=1
    fi
  fi
  rm -rf "$run"
done
exit $fail
