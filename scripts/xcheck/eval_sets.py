#!/usr/bin/env python3
"""Does the fixed evaluation set explain srsv's lead over the original? srsv evaluates every
checkpoint of every seed on the same episodes (`eval.seed`, default 1000: the same spawn jitter
each time); the originals play fresh episodes at each evaluation. This reads runs of one recipe
trained with the same seeds and evaluated on different fixed sets (the training is the same:
evaluation draws from its own stream, checked here on metrics.csv), and prints each run's
normalised area under its win-rate curve (trapezoid over [0, budget], held before the first and
after the last evaluation: `measure = "area"` of the claim files) per evaluation set.

    python3 scripts/xcheck/eval_sets.py --budget 1001600 SET=RUN_DIR ...
"""
import argparse
import csv
import json
import statistics

TIME = {"wall_s", "env_steps_per_s", "env_s", "decode_s", "update_s"}


def area(points, budget):
    pts = sorted(points)
    xs = [0.0] + [x for x, _ in pts] + [budget]
    ys = [pts[0][1]] + [y for _, y in pts] + [pts[-1][1]]
    return sum((xs[i + 1] - xs[i]) * (ys[i] + ys[i + 1]) / 2 for i in range(len(xs) - 1)) / budget


def curve(run):
    return [(r["env_steps"], r["metrics"]["win_rate"]["mean"]) for r in map(json.loads, open(f"{run}/eval.jsonl"))]


def training(run):
    rows = list(csv.reader(open(f"{run}/metrics.csv")))
    keep = [i for i, h in enumerate(rows[0]) if h not in TIME]
    return [[r[i] for i in keep] for r in rows]


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--budget", type=float, required=True, help="env steps per run")
    p.add_argument("runs", nargs="+", metavar="SET=RUN_DIR", help="a run and the label of its evaluation set")
    a = p.parse_args()
    by_set = {}
    for item in a.runs:
        label, run = item.split("=", 1)
        by_set.setdefault(label, []).append((run, area(curve(run), a.budget)))
    print("| evaluation set | per-run area | mean |")
    print("|---|---|---:|")
    for label, runs in by_set.items():
        vals = [v for _, v in runs]
        print(f"| {label} | {', '.join(f'{v:.3f}' for v in vals)} | {statistics.mean(vals):.3f} |")
    # The same training whatever the evaluation set: run i of every set trained identically.
    sets = list(by_set.values())
    for i in range(min(len(s) for s in sets)):
        same = all(training(s[i][0]) == training(sets[0][i][0]) for s in sets)
        print(f"run {i + 1}: training metrics identical across the sets: {same}")


if __name__ == "__main__":
    main()
