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
# shellcheck source=lib/venv.sh
source scripts/lib/venv.sh

venv=.venv-tensorboard
if ! "$venv/bin/python" -c "import tensorboard.backend.event_processing.event_accumulator" 2>/dev/null; then
    echo "== installing TensorBoard into $venv"
    make_venv "$venv"
    "$venv/bin/pip" install -q -r scripts/requirements-tensorboard.txt
fi
# `--workspace`: the feature set of README's test command, so its build is reused.
SRSV_TB_PYTHON="$PWD/$venv/bin/python" cargo test --release --workspace --test cli_train -- --ignored tensorboard_reads_the_run_back
