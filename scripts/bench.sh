#!/usr/bin/env bash
# Every figure of docs/performance.md (and README's performance table), in one run on an idle machine.
#
#   scripts/bench.sh [OUT_DIR]        # default: bench-results/
#
# Prints the tables and keeps each under OUT_DIR/<name>.txt (add --json to any `srsv bench`
# command for machine-readable lines). The PyTorch
# yardstick runs side by side when `.venv-torch` exists:
#   python3 -m venv .venv-torch && .venv-torch/bin/pip install torch
# The MuJoCo row runs when srsv was set up with scripts/setup-mujoco.sh.
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-bench-results}"
mkdir -p "$out"

cargo build --release --quiet
srsv=target/release/srsv
torch=.venv-torch/bin/python
yardstick=../shared/bench/mat_torch.py

run() { # name, command...: print the table and keep it
    local name="$1"; shift
    echo "== srsv $*"
    "$srsv" "$@" | tee "$out/$name.txt"
}

run env-dubins bench env --env dubins --agents 8,64,256,1024
run env-smac bench env --env smac --map 3m,2s3z,27m_vs_30m --policy random
run decode bench decode --agents 8,16,32,64,256,1024
run train-step-1t bench train-step --threads 1 --value-branches all,1,2,4
run train-step-2t bench train-step --shapes 3200x8 --threads 2 --engines fused --value-branches all,1
run train-dubins8 bench train --config configs/dubins8.toml --value-branches 1,all
# The paper's Table 2 populations: DubinsCar trained with 16 and 32 cars.
run train-dubins16 bench train --config configs/dubins8.toml --set env.agents=16 --epochs 2 --algos srsv,mat --value-branches 1,all
run train-dubins32 bench train --config configs/dubins8.toml --set env.agents=32 --epochs 2 --algos srsv,mat --value-branches 1,all
run train-smac3m bench train --config configs/smac_3m.toml --epochs 2 --archs all
run init bench init --threads 2

if [[ -x "$torch" && -f "$yardstick" ]]; then
    echo "== PyTorch yardstick (same machine, same run)"
    for t in 1 2; do
        "$torch" "$yardstick" train --batch 3200 --agents 8 --threads "$t" | tee -a "$out/torch.txt"
    done
    "$torch" "$yardstick" decode --agents 8,64,256,1024 --threads 2 | tee -a "$out/torch.txt"
fi

if [[ -f target/mujoco/env.sh ]]; then
    # shellcheck disable=SC1091
    source target/mujoco/env.sh
    cargo build --release --quiet --features mujoco
    run env-mujoco bench env --env mujoco-halfcheetah
    run env-mujoco-2x3 bench env --env mujoco-halfcheetah --set 'env.partition="2x3"'
    run train-halfcheetah6x1 bench train --config configs/halfcheetah_6x1.toml --epochs 2
fi
