#!/usr/bin/env python3
"""The SMAC learning table of docs/results.md from finished run folders.

For each run: the first greedy evaluation (eval.jsonl, the selection episodes of eval.seed) whose
win rate reaches 50% and 90% (env steps and the run's training wall time at that epoch, from
metrics.csv), and the `best` checkpoint on fresh episodes of another seed
(`srsv eval --checkpoint RUN --episodes N --seed S`).

    scripts/smac_table.py [--episodes 100] [--seed 5000] RUN_DIR...
"""
import argparse
import csv
import json
import os
import subprocess
import sys


def first_reaching(run, level):
    wall = {}
    with open(os.path.join(run, "metrics.csv")) as f:
        for row in csv.DictReader(f):
            wall[int(row["epoch"])] = float(row["wall_s"])
    with open(os.path.join(run, "eval.jsonl")) as f:
        for line in f:
            e = json.loads(line)
            if e["metrics"]["win_rate"]["mean"] >= level:
                return "%d k, %.0f s" % (e["env_steps"] // 1000, wall[e["epoch"]])
    return "not reached"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=5000)
    ap.add_argument("--bin", default=os.environ.get("SRSV", "target/release/srsv"))
    ap.add_argument("runs", nargs="+")
    a = ap.parse_args()
    print("| run | greedy win >= 50%% | greedy win >= 90%% | best epoch | best, %d episodes of seed %d: win (dead ratio) | training wall |"
          % (a.episodes, a.seed))
    print("|---|---|---|---:|---|---:|")
    for run in a.runs:
        out = subprocess.run([a.bin, "eval", "--checkpoint", run, "--episodes", str(a.episodes), "--seed",
                              str(a.seed), "--json"], check=True, capture_output=True, text=True).stdout
        m = json.loads(out)["populations"][0]["metrics"]
        best = json.load(open(os.path.join(run, "checkpoints", "best", "state.json")))["epoch"]
        with open(os.path.join(run, "metrics.csv")) as f:
            last = list(csv.DictReader(f))[-1]
        print("| %s | %s | %s | %d | %.2f (%.2f) | %.0f s |" % (
            os.path.basename(run.rstrip("/")), first_reaching(run, 0.5), first_reaching(run, 0.9), best,
            m["win_rate"]["mean"], m["dead_ratio"]["mean"], float(last["wall_s"])))


if __name__ == "__main__":
    sys.exit(main())
