#!/usr/bin/env python3
"""The paper's Table 2: DubinsCar trained with 16 and with 32 cars (SrSv / MAT / MAPPO / A2PO), the
policy at the end of training evaluated greedily, zero-shot, with 8 to 1024 cars; reach ratio
with direct actions in the paper's scenario (as Table 1's reach part), success ratio beside it.

    scripts/paper/table2.py --budget laptop          # here: 17 min on 2 cores
    scripts/paper/table2.py --budget paper --slurm --partition P --time 8:00:00
"""
import os

from common import Experiment, main
from dubins import ALGOS, PAPER_NAMES, evaluate_checkpoints, ordering_lines, write_tables

AGENTS = [8, 64, 256, 512, 1024]
BUDGET = {"laptop": {"epochs": 20, "episodes": 4, "seeds": 1},
          "paper": {"epochs": 100, "episodes": 10, "seeds": 1}}
# Table 2 of the paper: reach ratio after 100 epochs with 16 / 32 training cars.
PAPER = {
    (16, "mappo"): {8: 0.18, 64: 0.07, 256: 0.07, 512: 0.04, 1024: 0.04},
    (16, "a2po"): {8: 0.11, 64: 0.03, 256: 0.03, 512: 0.02, 1024: 0.02},
    (16, "mat"): {8: 0.79, 64: 0.49, 256: 0.47, 512: 0.16, 1024: 0.16},
    (16, "srsv"): {8: 0.76, 64: 0.48, 256: 0.50, 512: 0.30, 1024: 0.30},
    (32, "mappo"): {8: 0.18, 64: 0.07, 256: 0.07, 512: 0.04, 1024: 0.04},
    (32, "a2po"): {8: 0.30, 64: 0.11, 256: 0.10, 512: 0.04, 1024: 0.04},
    (32, "mat"): {8: 0.85, 64: 0.78, 256: 0.48, 512: 0.22, 1024: 0.21},
    (32, "srsv"): {8: 0.80, 64: 0.80, 256: 0.62, 512: 0.24, 1024: 0.22},
}


def report(ctx):
    b = BUDGET[ctx.budget]
    sweep = f"table2_{ctx.budget}"
    pooled = evaluate_checkpoints(ctx, sweep, b["epochs"], AGENTS, b["episodes"], b["seeds"])
    # groups are "<algo>_agents-<n>": split them into (n, algo)
    res = {}
    for group, cells in pooled.items():
        algo, _, n = group.partition("_agents-")
        res.setdefault(int(n), {})[algo] = cells
    cols = [(f"{PAPER_NAMES[g]}, {n} cars", n, g) for n in (16, 32) for g in ALGOS]
    body = [f"Greedy, zero-shot; the checkpoint after epoch {b['epochs']} (the paper: 100); "
            f"{b['episodes']} episodes x {b['seeds']} seed(s) from seed 5000 per population, pooled "
            f"over each algorithm's training seeds (mean ± std over episodes).\n"]
    body.append(write_tables(ctx, res, cols, AGENTS, "reach_ratio", "Reach ratio, trained with 16 / 32 cars",
                             "table2_reach", PAPER))
    body.append("Ordering by mean reach ratio (ours; the paper's):\n")
    body.append(ordering_lines(res, [(16, "16 training cars"), (32, "32 training cars")], AGENTS, "reach_ratio", PAPER))
    body.append(write_tables(ctx, res, cols, AGENTS, "success_ratio", "Success ratio, trained with 16 / 32 cars",
                             "table2_success"))
    ctx.report(sweep, "--table", "population", "--metric", "reach_ratio", "--curves",
               os.path.join(ctx.results, "curves"), "--curve-metrics", "reach_ratio,success_ratio",
               output="final_eval.md")
    body.append("Learning curves (periodic greedy evaluations on the selection episodes, at the training "
                "population; one group per algorithm and population): ![reach ratio](curves/reach_ratio.png) "
                "![success ratio](curves/success_ratio.png); the sweep's final evaluation of each run's "
                "best checkpoint at its training population: [final_eval.md](final_eval.md).\n")
    return "\n".join(body)


main(Experiment(
    "table2", "Table 2: DubinsCar trained with 16 and 32 cars",
    {b: [f"table2_{b}.toml"] for b in ("laptop", "paper")},
    report,
    paper_budget="4 algorithms x 2 training populations x 10 seeds x 100 epochs (16 envs x 256 steps), "
                 "10 episodes per population",
    laptop_budget="4 algorithms x 2 training populations x 1 seed x 20 epochs, 4 episodes per population"))
