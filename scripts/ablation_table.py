#!/usr/bin/env python3
"""The architecture-ablation table of docs/results.md from finished run folders (DubinsCar or SMAC-like).

For each run: its `model.arch` and `model.value`, the epoch of `best` (chosen on the selection
episodes of eval.seed during training), `best` on fresh episodes of another seed (`srsv eval
--checkpoint RUN --episodes N --seed S`: success ratio on DubinsCar, win rate (dead ratio) on
SMAC), the last selection evaluation, and the training throughput (env steps / `wall_s`,
evaluations excluded).

    scripts/ablation_table.py [--episodes 100] [--seed 5000] RUN_DIR...
"""
import argparse
import csv
import json
import os
import subprocess
import sys
import tomllib


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=5000)
    ap.add_argument("--bin", default=os.environ.get("SRSV", "target/release/srsv"))
    ap.add_argument("runs", nargs="+")
    a = ap.parse_args()
    print("| run | arch | value | best epoch | best, %d episodes of seed %d | last selection eval | env-steps/s | training wall |"
          % (a.episodes, a.seed))
    print("|---|---|---|---:|---|---|---:|---:|")
    for run in a.runs:
        with open(os.path.join(run, "config.toml"), "rb") as f:
            cfg = tomllib.load(f)
        out = subprocess.run([a.bin, "eval", "--checkpoint", run, "--episodes", str(a.episodes), "--seed",
                              str(a.seed), "--json"], check=True, capture_output=True, text=True).stdout
        m = json.loads(out)["populations"][0]["metrics"]
        best = json.load(open(os.path.join(run, "checkpoints", "best", "state.json")))["epoch"]
        with open(os.path.join(run, "metrics.csv")) as f:
            last = list(csv.DictReader(f))[-1]
        with open(os.path.join(run, "eval.jsonl")) as f:
            final = json.loads(f.read().splitlines()[-1])["metrics"]
        if "win_rate" in m:
            fresh = "win %.2f (dead %.2f)" % (m["win_rate"]["mean"], m["dead_ratio"]["mean"])
            sel = "win %.2f" % final["win_rate"]["mean"]
        else:
            fresh = "success %.3f (reach %.3f)" % (m["success_ratio"]["mean"], m["reach_ratio"]["mean"])
            sel = "success %.3f" % final["success_ratio"]["mean"]
        wall = float(last["wall_s"])
        print("| %s | `%s` | `%s` | %d | %s | %s | %.0f | %.0f s |" % (
            os.path.basename(run.rstrip("/")), cfg["model"]["arch"], cfg["model"]["value"], best, fresh, sel,
            int(last["env_steps"]) / wall, wall))


if __name__ == "__main__":
    sys.exit(main())
