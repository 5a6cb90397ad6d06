#!/usr/bin/env python3
"""The paper's architecture ablation (its Figure: win rate on 3s5z over 4 seeds): SrSv's
transformer against SrSv-mlp and SrSv-gnn (no attention) and SrSv-enc and SrSv-dec (encoder
only: MAT's value, no autoregression; decoder only: each agent sees only its observation).

The laptop budget trains the easy 3m: a short run learns too little on 3s5z to compare anything
(SrSv won at most 12% of 2s3z's greedy evaluations in 150 k steps:
docs/results/paper/table3-laptop-2s3z-attempt).

    scripts/paper/arch_ablation.py --budget laptop   # here: 8 min on 2 cores
    scripts/paper/arch_ablation.py --budget paper --slurm --partition P --time 12:00:00
"""
from common import Experiment, main
from smac import smac_report


def report(ctx):
    return ("The paper: mlp and gnn eventually reach SrSv's win rate with more variance and slower "
            "early learning; enc and dec lose win rate, dec more than enc.\n\n"
            + ("The laptop budget trains 3m, not 3s5z: a short run learns too little on 3s5z to compare "
               "architectures (SrSv won at most 12% of 2s3z's greedy evaluations in 150 k steps: "
               "[the 2s3z attempt](../table3-laptop-2s3z-attempt/README.md)).\n\n"
               if ctx.budget == "laptop" else "")
            + smac_report(ctx, [f"arch_ablation_{ctx.budget}"], "arch_ablation"))


main(Experiment(
    "arch_ablation", "Architecture ablation on SMAC",
    {b: [f"arch_ablation_{b}.toml"] for b in ("laptop", "paper")},
    report,
    paper_budget="3s5z, 5 architectures x 5 seeds x 937 epochs of 3,200 steps (3.0 M, MAT's 3s5z budget)",
    laptop_budget="3m (the easy map), 5 architectures x 2 seeds x 40 epochs of 3,200 steps (128 k), evaluation every 4 epochs"))
