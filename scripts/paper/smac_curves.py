#!/usr/bin/env python3
"""The paper's SMAC figures: win rate (SrSv, MAT, MAPPO, A2PO) and dead ratio (SrSv vs MAT) against
env steps on the maps the paper names: 3s5z, MMM2 and 8m_vs_9m (its other two maps are not named;
"MMM3" in its Figure 1 caption is no SMAC map). At the paper budget, 3s5z's runs are Table 3's.

    scripts/paper/smac_curves.py --budget laptop     # here: ~30 min on 2 cores (3 maps x 2 sweeps, ~10 min a map)
    scripts/paper/smac_curves.py --budget paper --slurm --partition P --time 24:00:00
"""
from common import Experiment, main
from smac import smac_report

MAPS = {"3s5z": "3s5z", "MMM2": "mmm2", "8m_vs_9m": "8m_vs_9m"}


def sweeps_of(budget, key):
    if budget == "paper" and key == "3s5z":
        return ["table3_paper_mat", "table3_paper_onpolicy"]
    return [f"smac_curves_{budget}_{key}_mat", f"smac_curves_{budget}_{key}_onpolicy"]


def report(ctx):
    body = ["The paper: SrSv learns faster than the baselines on every map with a slight gain in win "
            "rate over MAT, and a consistently lower dead ratio than MAT.\n"]
    for name, key in MAPS.items():
        body.append(f"## {name}\n")
        body.append(smac_report(ctx, sweeps_of(ctx.budget, key), f"{key}", srt=False))
    return "\n".join(body)


main(Experiment(
    "smac_curves", "SMAC win-rate and dead-ratio curves",
    {b: [f + ".toml" for key in MAPS.values() for f in sweeps_of(b, key)] for b in ("laptop", "paper")},
    report,
    paper_budget="3s5z (Table 3's runs, 5.0 M steps), MMM2 10 M, 8m_vs_9m 5 M (MAT's budgets); "
                 "4 algorithms x 4 seeds; evaluation every 25 epochs (10 on 3s5z)",
    laptop_budget="3s5z, MMM2, 8m_vs_9m: 4 algorithms x 1 seed x 20 epochs of 3,200 steps (64 k), evaluation every 4 epochs"))
