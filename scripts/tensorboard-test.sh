#!/usr/bin/env bash
# TensorBoard on our event files: installs TensorBoard (scripts/requirements-tensorboard.txt)
# into .venv-tensorboard when absent, then runs the test that trains and resumes a tiny run and
# reads its event file back with TensorBoard's EventAccumulator (scripts/tensorboard_check.py),
# comparing every scalar with metrics.csv and eval.jsonl (tests/cli_train.rs,
# tensorboard_reads_the_run_back).
#
#   scripts/tensorboard-test.sh
set -euo pipefail
cd "$(dirname "$0")/.."

venv=.venv-tensorboard
if ! "$venv/bin/python" -c "import tensorboard.backend.event_processing.event_accumulator" 2>/dev/null; then
    echo "== installing TensorBoard into $venv"
    if ! python3 -m venv "$venv" 2>/dev/null; then
        # Debian's python3 keeps venv in its own package.
        if [[ $(id -u) -eq 0 ]]; then sudo=""; else sudo="sudo"; fi
        $sudo apt-get update -qq
        DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq python3-venv >/dev/null
        rm -rf "$venv"
        python3 -m venv "$venv"
    fi
    "$venv/bin/pip" install -q -r scripts/requirements-tensorboard.txt
fi
# `--workspace`: the feature set of README's test command, so its build is reused.
SRSV_TB_PYTHON="$PWD/$venv/bin/python" cargo test --release --workspace --test cli_train -- --ignored tensorboard_reads_the_run_back
