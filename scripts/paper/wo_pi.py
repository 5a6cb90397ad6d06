#!/usr/bin/env python3
"""The paper's Discussion figure: SrSv against SrSv (w/o pi) (`model.value = "srsv-prefix"`: the
value of agent i reads the predecessors' actions only, no successor policy) and MAT. The paper
does not name the figure's task; we run Table 3's (3s5z at the paper budget, 3m at the
laptop's), and SrSv's and MAT's runs *are* Table 3's sweep (run here only if not done yet).

    scripts/paper/wo_pi.py --budget laptop           # here: 3 min on 2 cores after Table 3
    scripts/paper/wo_pi.py --budget paper --slurm --partition P --time 12:00:00
"""
from common import Experiment, main
from smac import smac_report


def report(ctx):
    sweeps = [f"table3_{ctx.budget}_mat", f"wo_pi_{ctx.budget}"]
    return ("The paper: SrSv (w/o pi)'s training efficiency lies between SrSv's and MAT's.\n\n"
            + smac_report(ctx, sweeps, "wo_pi"))


main(Experiment(
    "wo_pi", "SrSv vs SrSv (w/o pi) vs MAT",
    {b: [f"table3_{b}_mat.toml", f"wo_pi_{b}.toml"] for b in ("laptop", "paper")},
    report,
    paper_budget="3s5z, SrSv / SrSv (w/o pi) / MAT x 4 seeds x 5.0 M steps (Table 3's budget)",
    laptop_budget="3m, SrSv / SrSv (w/o pi) / MAT x 2 seeds x 60 epochs of 3,200 steps (Table 3's laptop budget)"))
