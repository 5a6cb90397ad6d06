#!/usr/bin/env bash
# marl-eval on our exports: installs marl-eval (PyPI id-marl-eval, pinned with the versions of
# scripts/requirements-marl-eval.txt) into .venv-marl-eval when absent, then runs the test that
# feeds an `srsv report --marl-eval` export of a real sweep to marl-eval's own data check and
# aggregation (tests/sweep.rs, marl_eval_accepts_the_export).
#
#   scripts/marl-eval-test.sh
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=lib/venv.sh
source scripts/lib/venv.sh

venv=.venv-marl-eval
if ! "$venv/bin/python" -c "import marl_eval.utils.diagnose_data_errors, marl_eval.plotting_tools.plotting" 2>/dev/null; then
    echo "== installing marl-eval into $venv"
    make_venv "$venv"
    "$venv/bin/pip" install -q -r scripts/requirements-marl-eval.txt
    # Its own pins (pandas==1.4.4, jax, neptune) do not build on Python 3.11 and are not
    # needed here: see scripts/requirements-marl-eval.txt.
    "$venv/bin/pip" install -q --no-deps id-marl-eval==0.0.4
fi
# `--workspace`: the feature set of README's test command, so its build is reused (without it
# cargo resolves the root package's features alone and compiles Burn again).
SRSV_MARL_EVAL_PYTHON="$PWD/$venv/bin/python" cargo test --release --workspace --test sweep -- --ignored marl_eval_accepts_the_export
