#!/usr/bin/env python3
"""Reads a run's TensorBoard event files with TensorBoard's own reader (EventAccumulator) and
checks them against the run's metrics.csv and eval.jsonl: every tag srsv writes, every step, every
value (as the float32 the event holds). Exit 0 and one summary line, or 1 naming the first
difference.

    python3 scripts/tensorboard_check.py RUN_DIR
"""
import csv
import json
import math
import sys
from pathlib import Path

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
import numpy as np

TIME = {"wall_s", "env_steps_per_s", "env_s", "decode_s", "update_s"}


def expected(run):
    want = {}
    with open(run / "metrics.csv", newline="") as f:
        for row in csv.DictReader(f):
            step = int(row["env_steps"])
            for col, cell in row.items():
                if col in ("epoch", "env_steps") or cell == "":
                    continue
                tag = ("time/" if col in TIME else "train/") + col
                want.setdefault(tag, []).append((step, float(cell)))
    for line in (run / "eval.jsonl").read_text().splitlines():
        e = json.loads(line)
        for name, m in e["metrics"].items():
            want.setdefault(f"eval/{name}", []).append((e["env_steps"], m["mean"]))
            want.setdefault(f"eval/{name}_std", []).append((e["env_steps"], m["std"]))
    return want


def main():
    run = Path(sys.argv[1])
    acc = EventAccumulator(str(run / "tensorboard"), size_guidance={"scalars": 0})
    acc.Reload()
    got_tags = set(acc.Tags()["scalars"])
    want = expected(run)
    if got_tags != set(want):
        sys.exit(f"tags differ: missing {sorted(set(want) - got_tags)}, extra {sorted(got_tags - set(want))}")
    n = 0
    for tag, points in want.items():
        events = acc.Scalars(tag)
        got = [(e.step, e.value) for e in events]
        if [s for s, _ in got] != [s for s, _ in points]:
            sys.exit(f"{tag}: steps {[s for s, _ in got]} in the events, {[s for s, _ in points]} in the run")
        for (step, v), (_, w) in zip(got, points):
            w32 = float(np.float32(w))
            if not (v == w32 or (math.isnan(v) and math.isnan(w32))):
                sys.exit(f"{tag} at step {step}: {v} in the events, {w} in the run")
            n += 1
    print(f"tensorboard check passed: {len(want)} tags, {n} scalars equal to metrics.csv and eval.jsonl")


if __name__ == "__main__":
    main()
