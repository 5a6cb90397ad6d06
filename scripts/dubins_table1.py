#!/usr/bin/env python3
"""The SrSv paper's Table 1 layout for DubinsCar from finished run folders.

Each run trained with 8 cars; its numbered checkpoints `epoch-0100` and `epoch-0300` (the policy
after 100 and after 300 epochs, as the paper's "Train 100 / 300 epoch") are evaluated greedily,
zero-shot, at every population on fresh episodes of another seed than the one that selected
`best`. Reach ratio next to the paper's (its Table 1, SrSv and MAT columns), then success ratio.

    scripts/dubins_table1.py [--agents 8,64,256,512] [--episodes 10] [--seeds 3] [--seed 5000] \
        LABEL=RUN_DIR...

LABEL is `SrSv` or `MAT` (the paper's columns) or any name (no paper column).
"""
import argparse
import json
import os
import subprocess
import sys

# Table 1 of the paper: reach ratio, mean over 10 episodes x 10 seeds.
PAPER = {
    ("SrSv", 100): {8: 0.82, 64: 0.63, 256: 0.66, 512: 0.34},
    ("MAT", 100): {8: 0.78, 64: 0.56, 256: 0.57, 512: 0.25},
    ("SrSv", 300): {8: 0.93, 64: 0.91, 256: 0.92, 512: 0.81},
    ("MAT", 300): {8: 0.93, 64: 0.86, 256: 0.87, 512: 0.68},
}


def evaluate(bin_, ckpt, agents, episodes, seeds, seed):
    out = subprocess.run(
        [bin_, "eval", "--checkpoint", ckpt, "--agents", agents, "--episodes", str(episodes),
         "--seeds", str(seeds), "--seed", str(seed), "--greedy", "--json"],
        check=True, capture_output=True, text=True).stdout
    return {p["agents"]: p["metrics"] for p in json.loads(out)["populations"]}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--agents", default="8,64,256,512")  # the paper's rows
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--seed", type=int, default=5000)
    ap.add_argument("--epochs", default="100,300")
    ap.add_argument("--bin", default=os.environ.get("SRSV", "target/release/srsv"))
    ap.add_argument("runs", nargs="+", metavar="LABEL=RUN_DIR")
    a = ap.parse_args()
    runs = []
    for r in a.runs:
        label, sep, path = r.partition("=")
        if not sep:
            sys.exit(f"error: expected LABEL=RUN_DIR, got {r!r}")
        runs.append((label, path))
    pops = [int(p) for p in a.agents.split(",")]
    epochs = [int(e) for e in a.epochs.split(",")]
    res = {}
    for label, path in runs:
        for e in epochs:
            ckpt = os.path.join(path, "checkpoints", f"epoch-{e:04d}")
            if not os.path.isdir(ckpt):
                sys.exit(f"error: {ckpt}: no such checkpoint (train.checkpoint_every must divide {e})")
            res[(label, e)] = evaluate(a.bin, ckpt, a.agents, a.episodes, a.seeds, a.seed)
    print(f"Greedy, zero-shot from 8 training cars; {a.episodes} episodes x {a.seeds} seeds from seed {a.seed} "
          f"per population (the paper: 10 x 10). Runs: " + ", ".join(f"{l} `{p}`" for l, p in runs) + ".")
    print()
    for metric, title in (("reach_ratio", "reach ratio (ours / paper)"), ("success_ratio", "success ratio")):
        print(f"**{title}**")
        print()
        cols = [(label, e) for e in epochs for label, _ in runs]
        print("| eval cars | " + " | ".join(f"{l}, {e} epochs" for l, e in cols) + " |")
        print("|---:|" + "---:|" * len(cols))
        for p in pops:
            cells = []
            for key in cols:
                m = res[key][p][metric]
                cell = f"{m['mean']:.3f} ± {m['std']:.3f}"
                if metric == "reach_ratio":
                    paper = PAPER.get(key, {}).get(p)
                    cell += f" / {paper:.2f}" if paper is not None else " / —"
                cells.append(cell)
            print(f"| {p} | " + " | ".join(cells) + " |")
        print()


if __name__ == "__main__":
    main()
