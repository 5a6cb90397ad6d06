#!/usr/bin/env python3
"""The paper's MA-MuJoCo curves: HalfCheetah 2x3 and 6x1, average step reward of the greedy
evaluations against env steps for SrSv / MAT (MAT's hyperparameters) and MAPPO / A2PO (their own
code's), and each run's best checkpoint on fresh episodes. Needs a binary built with the MuJoCo
feature:

    scripts/setup-mujoco.sh && source target/mujoco/env.sh && cargo build --release --features mujoco
    scripts/paper/halfcheetah.py --budget laptop     # here: 7 min on 2 cores
    scripts/paper/halfcheetah.py --budget paper --slurm --partition P --time 48:00:00
"""
import os

from common import Experiment, main, ordering

PARTS = ["2x3", "6x1"]


def sweeps_of(budget, part):
    return [f"halfcheetah_{budget}_{part}_mat", f"halfcheetah_{budget}_{part}_onpolicy"]


def report(ctx):
    body = ["The paper: SrSv reaches a higher average step reward than the baselines, faster, on both "
            "partitions (figure only, no numbers).\n"]
    for part in PARTS:
        sweeps = sweeps_of(ctx.budget, part)
        stem = f"halfcheetah_{part}"
        body.append(f"## HalfCheetah {part}\n")
        body.append(ctx.report_runs(sweeps, "--metric", "avg_step_reward", "--table", "population"))
        ctx.report_runs(sweeps, "--metric", "avg_step_reward", "--table", "population", "--format", "latex",
                        output=f"{stem}.tex")
        ctx.report_runs(sweeps, "--metric", "avg_step_reward", "--table", "population", "--curves",
                        os.path.join(ctx.results, f"curves_{stem}"), "--curve-metrics", "avg_step_reward")
        body.append(f"\n![average step reward](curves_{stem}/avg_step_reward.png)\n")
        means = ctx.final_means(sweeps, "avg_step_reward")
        body.append(f"Ordering (best first), best checkpoints on fresh episodes: {ordering(means, values=True)}\n")
    return "\n".join(body)


main(Experiment(
    "halfcheetah", "MA-MuJoCo HalfCheetah 2x3 and 6x1",
    {b: [f + ".toml" for p in PARTS for f in sweeps_of(b, p)] for b in ("laptop", "paper")},
    report,
    paper_budget="2x3 and 6x1, 4 algorithms x 4 seeds x 2,500 epochs of 4,000 steps (10 M, MAT's budget), "
                 "evaluation every 25 epochs",
    laptop_budget="2x3 and 6x1, 4 algorithms x 1 seed x 20 epochs of 4,000 steps (80 k), evaluation every 4 epochs"))
