#!/usr/bin/env python3
"""The paper's Table 1: DubinsCar scalability. SrSv / MAT / MAPPO / A2PO trained with 8 cars; the
policies after the short and the long budget (numbered checkpoints of one run: the paper's
"Train 100 / 300 epoch") evaluated greedily, zero-shot, with 8, 64, 256, 512 and 1024 cars.
Two sweeps: reach ratio with direct actions in the paper's scenario (where reach is not
saturated; the paper's metric) and success ratio (reached without a collision) with residual
actions in our default scenario.

    scripts/paper/table1.py --budget laptop          # here: 24 min on 2 cores (two sweeps, then 16 evaluations)
    scripts/paper/table1.py --budget paper --slurm --partition P --time 8:00:00
"""
import os

from common import Experiment, main
from dubins import ALGOS, PAPER_NAMES, evaluate_checkpoints, ordering_lines, write_tables

AGENTS = [8, 64, 256, 512, 1024]
# (sweep part, epochs) of each budget; eval episodes x seeds per checkpoint and population
BUDGET = {"laptop": {"epochs": (20, 60), "episodes": 4, "seeds": 1},
          "paper": {"epochs": (100, 300), "episodes": 10, "seeds": 1}}
# Table 1 of the paper: reach ratio after 100 ("short") and 300 ("long") epochs; it has no 1024 row.
PAPER = {
    ("short", "mappo"): {8: 0.33, 64: 0.06, 256: 0.06, 512: 0.03},
    ("short", "a2po"): {8: 0.25, 64: 0.08, 256: 0.06, 512: 0.02},
    ("short", "mat"): {8: 0.78, 64: 0.56, 256: 0.57, 512: 0.25},
    ("short", "srsv"): {8: 0.82, 64: 0.63, 256: 0.66, 512: 0.34},
    ("long", "mappo"): {8: 0.38, 64: 0.07, 256: 0.07, 512: 0.02},
    ("long", "a2po"): {8: 0.16, 64: 0.04, 256: 0.04, 512: 0.03},
    ("long", "mat"): {8: 0.93, 64: 0.86, 256: 0.87, 512: 0.68},
    ("long", "srsv"): {8: 0.93, 64: 0.91, 256: 0.92, 512: 0.81},
}


def report(ctx):
    b = BUDGET[ctx.budget]
    short, long_ = b["epochs"]
    body = [f"Greedy, zero-shot from 8 training cars; {b['episodes']} episodes x {b['seeds']} seed(s) "
            f"from seed 5000 per checkpoint and population, pooled over each algorithm's training "
            f"seeds (mean ± std over episodes). Columns: the policy after {short} and after "
            f"{long_} epochs of the same run (the paper: 100 and 300). The paper's numbers are "
            f"after 100 / 300 epochs of its own DubinsCar; it has no 1024 row.\n"]
    for part, sweep, metric, title in (
            ("reach", f"table1_reach_{ctx.budget}", "reach_ratio", "Reach ratio, direct actions, paper scenario"),
            ("success", f"table1_success_{ctx.budget}", "success_ratio", "Success ratio, residual actions, default scenario")):
        res = {"short": evaluate_checkpoints(ctx, sweep, short, AGENTS, b["episodes"], b["seeds"]),
               "long": evaluate_checkpoints(ctx, sweep, long_, AGENTS, b["episodes"], b["seeds"])}
        cols = [(f"{PAPER_NAMES[g]}, {e} ep", k, g) for k, e in (("short", short), ("long", long_)) for g in ALGOS]
        paper = PAPER if part == "reach" else None
        body.append(write_tables(ctx, res, cols, AGENTS, metric, title, f"table1_{part}", paper))
        body.append(f"Ordering by mean {metric} (ours; the paper's where it has the cell):\n")
        body.append(ordering_lines(res, [("short", f"{short} epochs"), ("long", f"{long_} epochs")], AGENTS, metric, paper))
        other = "success_ratio" if part == "reach" else "reach_ratio"
        body.append(write_tables(ctx, res, cols, AGENTS, other, f"{title}: {other}", f"table1_{part}_{other}"))
        ctx.report(sweep, "--table", "population", "--metric", metric, "--curves",
                   os.path.join(ctx.results, f"curves_{part}"), "--curve-metrics", "reach_ratio,success_ratio",
                   output=f"final_eval_{part}.md")
        body.append(f"Learning curves (periodic greedy evaluations, selection episodes): "
                    f"![{metric}](curves_{part}/{metric}.png); the sweep's final evaluation of each "
                    f"run's best checkpoint at 8 cars: [final_eval_{part}.md](final_eval_{part}.md).\n")
    return "\n".join(body)


main(Experiment(
    "table1", "Table 1: DubinsCar, trained with 8 cars, evaluated with 8 to 1024",
    {b: [f"table1_reach_{b}.toml", f"table1_success_{b}.toml"] for b in ("laptop", "paper")},
    report,
    paper_budget="4 algorithms x 10 seeds x 300 epochs (16 envs x 256 steps), two action settings; "
                 "checkpoints after 100 and 300 epochs, 10 episodes per population",
    laptop_budget="4 algorithms x 1 seed x 60 epochs, two action settings; checkpoints after 20 and "
                  "60 epochs (the paper's 1:3), 4 episodes per population"))
