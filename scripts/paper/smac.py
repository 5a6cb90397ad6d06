"""SMAC-like comparisons of the paper scripts: `srsv report` over the run folders of several
sweeps (SrSv/MAT with MAT's hyperparameters, MAPPO/A2PO with their own), in Markdown and LaTeX,
with the win-rate and dead-ratio curves."""
import json
import os

from common import ordering


def last_eval(ctx, sweeps, metric):
    """{group: mean over seeds of the last periodic evaluation's metric}."""
    groups = {}
    for s in sweeps:
        for _, group, run in ctx.runs(s):
            lines = open(os.path.join(run, "eval.jsonl")).read().split("\n")
            last = json.loads([l for l in lines if l.strip()][-1])
            groups.setdefault(group, []).append(last["metrics"][metric]["mean"])
    return {g: sum(v) / len(v) for g, v in groups.items()}


def smac_report(ctx, sweeps, stem, srt=True, curves=True):
    """The tables of `srsv report` (final evaluation of each best checkpoint; SRT/ATT of the
    periodic evaluations) as Markdown (returned) and LaTeX (STEM.tex), curves in curves_STEM/."""
    table = "all" if srt else "population"
    md = ctx.report_runs(sweeps, "--metric", "win_rate", "--table", table)
    ctx.report_runs(sweeps, "--metric", "win_rate", "--table", table, "--format", "latex", output=f"{stem}.tex")
    if curves:
        ctx.report_runs(sweeps, "--metric", "win_rate", "--table", "population", "--curves",
                        os.path.join(ctx.results, f"curves_{stem}"), "--curve-metrics", "win_rate,dead_ratio",
                        "--band", "std")
        md += (f"\n![win rate](curves_{stem}/win_rate.png)\n![dead ratio](curves_{stem}/dead_ratio.png)\n")
    win = ctx.final_means(sweeps, "win_rate")
    dead = last_eval(ctx, sweeps, "dead_ratio")
    md += (f"\nOrdering (best first), win rate of the best checkpoints' final evaluation: {ordering(win, values=True)}; "
           f"dead ratio of the last periodic evaluation (lower is better): {ordering(dead, True, values=True)}\n")
    return md
