#!/usr/bin/env python3
"""Issue 15's learning check: per-run and per-group final evaluations of the value-branch sweeps.

Reads each sweep folder's runs/POINT/final_eval.json (the best checkpoint on fresh episodes)
and metrics.csv, and prints a Markdown table per sweep: every run's metric (mean over the
episodes), its best epoch, its training wall time, then each group's mean over seeds and seed
spread (max - min of the run means), and the acceptance test of the issue: the K group's mean
within the larger of the two groups' seed spreads of the "all" group's mean.

    python3 scripts/value_branches_table.py sweeps/value_branches_dubins8:success_ratio \
        sweeps/value_branches_smac3m:win_rate
"""
import csv
import json
import os
import re
import sys


def run_row(run_dir, metric):
    with open(os.path.join(run_dir, "final_eval.json")) as f:
        ev = json.load(f)
    pop = ev["populations"][0]
    m = pop["metrics"][metric]
    epoch = re.search(r"epoch (\d+)", ev["policy"])
    wall = None
    with open(os.path.join(run_dir, "metrics.csv")) as f:
        rows = list(csv.DictReader(f))
    if rows and "wall_s" in rows[-1]:
        wall = float(rows[-1]["wall_s"])
    return {
        "mean": m["mean"],
        "std": m["std"],
        "episodes": m["n"],
        "best_epoch": int(epoch.group(1)) if epoch else None,
        "epochs": len(rows),
        "wall_s": wall,
        "seeds": ev["seeds"],
    }


def main(args):
    if not args:
        print(__doc__)
        return 2
    for arg in args:
        sweep, metric = arg.rsplit(":", 1)
        runs_dir = os.path.join(sweep, "runs")
        groups = {}
        print(f"### {os.path.basename(os.path.normpath(sweep))}: `{metric}` of the best checkpoint on fresh episodes\n")
        print("| run | mean | std (episodes) | episodes | eval seed | best epoch | epochs | train wall s |")
        print("|---|---:|---:|---:|---|---:|---:|---:|")
        for name in sorted(os.listdir(runs_dir)):
            r = run_row(os.path.join(runs_dir, name), metric)
            groups.setdefault(name.split("_seed-")[0], []).append(r["mean"])
            wall = f"{r['wall_s']:.0f}" if r["wall_s"] is not None else "-"
            print(
                f"| {name} | {r['mean']:.3f} | {r['std']:.3f} | {r['episodes']} | {r['seeds'][0]} | "
                f"{r['best_epoch']} | {r['epochs']} | {wall} |"
            )
        print("\n| group | seeds | mean over seeds | seed spread (max - min) |")
        print("|---|---:|---:|---:|")
        for g, v in groups.items():
            print(f"| {g} | {len(v)} | {sum(v) / len(v):.3f} | {max(v) - min(v):.3f} |")
        if "all" in groups and len(groups) == 2:
            (k,) = [g for g in groups if g != "all"]
            mean = {g: sum(v) / len(v) for g, v in groups.items()}
            tol = max(max(v) - min(v) for v in groups.values())
            diff = mean[k] - mean["all"]
            verdict = "acceptable" if abs(diff) <= tol else ("better" if diff > 0 else "NOT acceptable")
            print(
                f"\n{k} - all = {diff:+.3f}; larger seed spread {tol:.3f}: **{verdict}** "
                f"(|difference| {'<=' if abs(diff) <= tol else '>'} spread)\n"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
