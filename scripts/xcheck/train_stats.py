#!/usr/bin/env python3
"""The original's training statistics beside ours, update by update: an original run folder
written by ``run_original.py --out`` (its ``their_summary.json``: on-policy's logged
``dist_entropy``, ``value_loss``, ``actor_grad_norm``, ``policy_loss``, ``incre_win_rate``) and
an srsv run folder of the same recipe and seed (its ``metrics.csv``), at the env steps where
both logged.

    python3 scripts/xcheck/train_stats.py ORIGINAL_RUN SRSV_RUN [--every 64000]
"""
import argparse
import csv
import json


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("original")
    p.add_argument("ours")
    p.add_argument("--every", type=int, default=64000, help="print every this many env steps (about)")
    a = p.parse_args()
    theirs = json.load(open(f"{a.original}/their_summary.json"))

    def series(name):
        keys = [k for k in theirs if k.endswith("/" + name)]
        if len(keys) != 1:
            raise SystemExit(f"{a.original}/their_summary.json: expected one {name} series, found {keys}")
        return {int(step): v for _, step, v in theirs[keys[0]]}

    cols = [("entropy", "dist_entropy", "entropy"), ("value loss", "value_loss", "value_loss"),
            ("actor grad norm", "actor_grad_norm", "grad_norm"), ("training win rate", "incre_win_rate", "win_rate")]
    orig = {c: series(k) for c, k, _ in cols}
    ours = {int(r["env_steps"]): r for r in csv.DictReader(open(f"{a.ours}/metrics.csv"))}
    steps = sorted(set(orig["entropy"]) & set(ours))
    shown, last = [], -a.every
    for s in steps:
        if s - last >= a.every:
            shown.append(s)
            last = s
    print("| env steps | " + " | ".join(f"{c}: original / ours" for c, _, _ in cols) + " |")
    print("|---:|" + "---|" * len(cols))
    for s in shown:
        cells = [f"{orig[c][s]:.3f} / {float(ours[s][m]):.3f}" for c, _, m in cols]
        print(f"| {s} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
