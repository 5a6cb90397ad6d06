#!/usr/bin/env bash
# Copies a sweep folder without its checkpoints and lock files: what `srsv report` and
# `srsv sweep status` read (index, sweep file, configs, logs, each run's config, metrics,
# evaluations and final evaluation), small enough to commit or to bring back from a cluster.
#
#   scripts/archive-sweep.sh sweeps/smac3m_srsv_mat docs/results/sweeps/smac3m_srsv_mat
set -euo pipefail
src=${1:?usage: archive-sweep.sh SWEEP_DIR DEST}
dest=${2:?usage: archive-sweep.sh SWEEP_DIR DEST}
[[ -f "$src/index.json" ]] || { echo "error: $src is not a sweep folder (no index.json)" >&2; exit 2; }
mkdir -p "$dest"
cp "$src/index.json" "$src/sweep.toml" "$dest/"
cp -r "$src/configs" "$src/logs" "$dest/"
for run in "$src"/runs/*/; do
    name=$(basename "$run")
    mkdir -p "$dest/runs/$name"
    for f in config.toml metrics.csv eval.jsonl final_eval.json train.log; do
        [[ -f "$run/$f" ]] && cp "$run/$f" "$dest/runs/$name/"
    done
done
echo "archived $src -> $dest ($(du -sh "$dest" | cut -f1))"
