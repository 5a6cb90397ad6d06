#!/usr/bin/env python3
"""Aggregate an `srsv report --marl-eval` export with marl-eval itself (no re-implementation of
rliable): its data check, IQM / median / mean / optimality gap with 95% stratified bootstrap
confidence intervals, probabilities of improvement, and IQM sample-efficiency curves.

    scripts/marl_eval.py EXPORT.json --metric win_rate --out DIR
    scripts/marl_eval.py EXPORT.json --check          # marl-eval's data check only

Needs marl-eval: scripts/marl-eval-test.sh sets up .venv-marl-eval with it.
"""
import argparse
import itertools
import json
import os
import sys

# This file is named like the package it drives: keep its own folder off the import path.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]

import matplotlib  # noqa: E402

matplotlib.use("Agg")


def save(fig, path: str) -> None:
    # marl-eval documents Figures; with current rliable some of its plots return Axes.
    getattr(fig, "figure", fig).savefig(path, bbox_inches="tight")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("export", help="JSON written by srsv report --marl-eval")
    ap.add_argument("--metric", help="metric to aggregate (default: win_rate, reach_ratio, ... whichever the export has)")
    ap.add_argument("--out", default=".", help="folder for the figures and tables")
    ap.add_argument("--check", action="store_true", help="run marl-eval's data check and stop")
    a = ap.parse_args()

    from marl_eval.utils.diagnose_data_errors import DiagnoseData

    with open(a.export) as f:
        raw = json.load(f)
    checks = DiagnoseData(raw).check_data()
    bad = {env: c for env, c in checks.items() if not all(c.values())}
    if bad:
        print(f"error: {a.export}: marl-eval's data check failed: {bad}", file=sys.stderr)
        return 1
    if a.check:
        print(f"{a.export}: marl-eval's data check passed ({', '.join(checks)})")
        return 0

    from marl_eval.plotting_tools.plotting import aggregate_scores, probability_of_improvement, sample_efficiency_curves
    from marl_eval.utils.data_processing_utils import create_matrices_for_rliable, data_process_pipeline

    os.makedirs(a.out, exist_ok=True)
    processed = data_process_pipeline(raw_data=raw, metrics_to_normalize=[])
    for env in raw:
        first_run = next(iter(next(iter(next(iter(raw[env].values())).values())).values()))
        metrics = list(first_run["absolute_metrics"])
        metric = a.metric or next((m for m in ("win_rate", "reach_ratio", "success_ratio", "avg_step_reward") if m in metrics), metrics[0])
        matrices, sample_eff = create_matrices_for_rliable(data_dictionary=processed, environment_name=env, metrics_to_normalize=[])
        stem = os.path.join(a.out, f"{env}_{metric}")
        fig, scores, cis = aggregate_scores(matrices, metric, [], tabular_results_file_path=stem + "_aggregate")
        save(fig, stem + "_aggregate.png")
        algos = sorted(matrices[f"mean_{metric}"])
        if len(algos) > 1:
            pairs = [list(p) for p in itertools.combinations(algos, 2)]
            save(probability_of_improvement(matrices, metric, [], pairs), stem + "_improvement.png")
        fig, _, _ = sample_efficiency_curves(sample_eff, metric, [])
        save(fig, stem + "_curves.png")
        print(f"{env}: {metric}, 95% bootstrap CIs (marl-eval / rliable):")
        for algo, s in scores.items():
            # marl-eval has already turned each score into "value [ci low, ci high]".
            row = ", ".join(f"{k} {v}" for k, v in s.items())
            print(f"  {algo}: {row}")
        print(f"  figures: {stem}_aggregate.png, {stem}_curves.png" + (f", {stem}_improvement.png" if len(algos) > 1 else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
