#!/usr/bin/env python3
"""The paper's Table 3: training efficiency on SMAC 3s5z as SRT (env steps to the first greedy
evaluation at or above 25 / 50 / 75 / 100% win rate) and ATT (training wall time to it), for
SrSv / MAT (MAT's hyperparameters) and MAPPO / A2PO (their own code's). The laptop budget runs
the easy 3m, whose thresholds a short run reaches (3s5z's lowest takes the paper's algorithms
0.82-1.44 M steps; 2s3z's were not reached either: SrSv's greedy win rate stayed at or below
0.12 for 150 k steps); its wall times are this machine's.

    scripts/paper/table3.py --budget laptop          # here: 10 min on 2 cores
    scripts/paper/table3.py --budget paper --slurm --partition P --time 12:00:00
"""
from common import Experiment, main, md_table
from smac import smac_report

PAPER = [["MAPPO", "0.98M (45m)", "1.30M (1h)", "4.34M (3h18m)", "-", "5M (3h49m)"],
         ["A2PO", "0.82M (45m)", "1.62M (1h28m)", "2.74M (2h29m)", "-", "5M (4h32m)"],
         ["MAT", "1.44M (1h13m)", "2.00M (1h42m)", "2.88M (2h26m)", "4.92M (4h12m)", "5M (4h15m)"],
         ["SrSv", "0.96M (50m)", "1.12M (59m)", "1.52M (1h20m)", "3.56M (3h7m)", "5M (4h23m)"]]


def report(ctx):
    sweeps = [f"table3_{ctx.budget}_mat", f"table3_{ctx.budget}_onpolicy"]
    mp = "3m" if ctx.budget == "laptop" else "3s5z"
    body = [f"**Ours, {mp}** (`srsv report` over the runs of both sweeps; the final evaluation is each "
            f"run's best checkpoint on 100 episodes of seed 5000):\n",
            smac_report(ctx, sweeps, "table3"),
            "\n**The paper's Table 3, 3s5z, 4 seeds, 5 M steps** (its machine; SRT (ATT)):\n",
            md_table(["algo", "25%", "50%", "75%", "100%", "total"], PAPER)]
    if ctx.budget == "laptop":
        body.append("\nThe laptop budget trains 3m (3 marines a side) instead of 3s5z, whose lowest "
                    "threshold the paper's algorithms reach after 0.82-1.44 M steps, out of a short "
                    "run's reach; 2s3z was tried first and was not enough easier (SrSv's greedy win "
                    "rate stayed at or below 0.12 for 150 k steps: "
                    "[the 2s3z attempt](../table3-laptop-2s3z-attempt/README.md)). Its SRT/ATT are "
                    "therefore not comparable to the paper's in size, only in ordering.\n")
    return "\n".join(body)


main(Experiment(
    "table3", "Table 3: SRT / ATT on SMAC",
    {b: [f"table3_{b}_mat.toml", f"table3_{b}_onpolicy.toml"] for b in ("laptop", "paper")},
    report,
    paper_budget="3s5z, 4 algorithms x 4 seeds x 1,563 epochs of 3,200 steps (5.0 M), evaluation every 10 epochs",
    laptop_budget="3m (the easy map), 4 algorithms x 2 seeds x 60 epochs of 3,200 steps (192 k), "
                  "evaluation every 3 epochs (9.6 k steps)"))
