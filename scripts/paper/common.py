"""What every paper script shares: run its sweeps (here or on Slurm), check they finished, and
write the report folder (Markdown + LaTeX + PNG curves, the archived sweeps, the command and the
commit that produced it).

A paper script defines an `Experiment` (its sweep files per budget and a `report` function) and
calls `main(exp)`. Usage of every script:

    scripts/paper/<script>.py --budget laptop|paper [--jobs K] [--sweeps DIR] [--results DIR]
    scripts/paper/<script>.py --budget paper --slurm [--partition P] [--time T] [--cpus-per-task C]
                                             [--mem M] [--array-limit K] [--dry-run]
    scripts/paper/<script>.py --budget paper --report-only      # after the Slurm jobs are done

Without --slurm the sweeps run here (`srsv sweep run`, resumable: run the same command again
after a kill) and the report is written; with --slurm they are submitted (`srsv sweep slurm`)
and the report is written by running the script again with --report-only once they are done.
"""
import argparse
import csv
import datetime
import json
import os
import shlex
import shutil
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
# The sweep files; SRSV_PAPER_SWEEP_FILES points elsewhere (the tests run the drivers on tiny ones).
SWEEP_FILES = os.environ.get("SRSV_PAPER_SWEEP_FILES", os.path.join(ROOT, "scripts", "paper", "sweeps"))


class Experiment:
    """One table or figure: `sweeps[budget]` lists sweep file names (in scripts/paper/sweeps),
    `report(ctx)` returns the report's Markdown body and writes its LaTeX and PNGs into
    ctx.results."""

    def __init__(self, name, title, sweeps, report, paper_budget, laptop_budget):
        self.name, self.title, self.sweeps, self.report = name, title, sweeps, report
        self.budgets = {"paper": paper_budget, "laptop": laptop_budget}


class Context:
    def __init__(self, args):
        self.args, self.budget = args, args.budget
        self.bin = args.bin
        self.results = args.results
        self.sweep_dirs = {}

    def srsv(self, *argv):
        """Runs srsv and returns its stdout; a failure stops the script with srsv's own error line."""
        cmd = [self.bin, *map(str, argv)]
        out = subprocess.run(cmd, capture_output=True, text=True)
        if out.returncode != 0:
            err = (out.stderr or "").strip().splitlines()
            sys.exit(f"error: {shlex.join(cmd)} exited {out.returncode}: {err[-1] if err else ''}")
        return out.stdout

    def eval_json(self, checkpoint, agents, episodes, seeds, seed):
        """`srsv eval --json` of one checkpoint: {population: {metric: {mean, std}}}."""
        out = self.srsv("eval", "--checkpoint", checkpoint, "--agents", ",".join(map(str, agents)),
                        "--episodes", episodes, "--seeds", seeds, "--seed", seed, "--greedy", "--json")
        return {p["agents"]: p["metrics"] for p in json.loads(out)["populations"]}

    def _report(self, inputs, argv, output):
        extra = ["-o", os.path.join(self.results, output)] if output else []
        return self.srsv("report", *inputs, *argv, *extra)

    def report(self, sweep, *argv, output=None):
        """`srsv report SWEEP ...`, into ctx.results/OUTPUT when given."""
        return self._report([self.sweep_dirs[sweep]], argv, output)

    def report_runs(self, sweeps, *argv, output=None):
        """`srsv report` over the run folders of several sweeps (runs whose configs differ only in
        the seed form a group), into ctx.results/OUTPUT when given."""
        return self._report([r for s in sweeps for _, _, r in self.runs(s)], argv, output)

    def final_means(self, sweeps, metric):
        """{group: mean over its runs of `metric` in the final evaluation of each best checkpoint
        (final_eval.json, the training population)}."""
        groups = {}
        for s in sweeps:
            for _, group, run in self.runs(s):
                fe = json.load(open(os.path.join(run, "final_eval.json")))
                groups.setdefault(group, []).append(fe["populations"][0]["metrics"][metric]["mean"])
        return {g: sum(v) / len(v) for g, v in groups.items()}

    def runs(self, sweep):
        """(point name, group, run folder) of every point of a finished sweep, in index order."""
        index = json.load(open(os.path.join(self.sweep_dirs[sweep], "index.json")))
        return [(p["name"], p["group"], os.path.join(self.sweep_dirs[sweep], "runs", p["name"]))
                for p in index["points"]]


def git(*argv):
    out = subprocess.run(["git", "-C", ROOT, *argv], capture_output=True, text=True)
    return out.stdout.strip() if out.returncode == 0 else "unknown"


def parse(exp):
    ap = argparse.ArgumentParser(description=exp.title)
    ap.add_argument("--budget", choices=["paper", "laptop"], required=True,
                    help="paper: the paper's budgets and seeds (meant for --slurm); "
                         "laptop: the same shape, fewer seeds and steps")
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1),
                    help="points trained at once here (sweep run --jobs)")
    ap.add_argument("--sweeps", default=os.path.join(ROOT, "sweeps", "paper"),
                    help="where the sweep folders go (default: sweeps/paper)")
    ap.add_argument("--results", help="the report folder (default: docs/results/paper/NAME-BUDGET)")
    ap.add_argument("--report-only", action="store_true",
                    help="write the report from finished sweeps (after --slurm)")
    ap.add_argument("--bin", default=os.environ.get("SRSV", os.path.join(ROOT, "target", "release", "srsv")),
                    help="the srsv binary (default: $SRSV or target/release/srsv)")
    ap.add_argument("--slurm", action="store_true", help="submit the sweeps with `srsv sweep slurm`")
    for flag in ("--partition", "--time", "--cpus-per-task", "--mem", "--array-limit"):
        ap.add_argument(flag, help="passed to srsv sweep slurm")
    ap.add_argument("--dry-run", action="store_true", help="with --slurm: write the scripts, submit nothing")
    args = ap.parse_args()
    if args.results is None:
        args.results = os.path.join(ROOT, "docs", "results", "paper", f"{exp.name}-{args.budget}")
    if not os.access(args.bin, os.X_OK):
        sys.exit(f"error: {args.bin}: no srsv binary (cargo build --release, or set SRSV)")
    return args


def main(exp):
    args = parse(exp)
    ctx = Context(args)
    files = [os.path.join(SWEEP_FILES, f) for f in exp.sweeps[args.budget]]
    started = time.time()
    for f in files:
        stem = os.path.splitext(os.path.basename(f))[0]
        out = os.path.join(args.sweeps, stem)
        ctx.sweep_dirs[stem] = out
        if args.report_only:
            continue
        if args.slurm:
            cmd = ["sweep", "slurm", f, "--out", out]
            for flag in ("partition", "time", "cpus_per_task", "mem", "array_limit"):
                if getattr(args, flag) is not None:
                    cmd += ["--" + flag.replace("_", "-"), getattr(args, flag)]
            if args.dry_run:
                cmd.append("--dry-run")
        else:
            cmd = ["sweep", "run", f, "--jobs", args.jobs, "--out", out]
        print(f"== srsv {shlex.join(map(str, cmd))}", flush=True)
        if subprocess.run([args.bin, *map(str, cmd)]).returncode != 0:
            sys.exit(f"error: the sweep {f} did not finish; run the same command again to resume it")
    if args.slurm:
        again = shlex.join([sys.argv[0], "--budget", args.budget, "--sweeps", args.sweeps, "--report-only"])
        done = "dry run: nothing submitted" if args.dry_run else "submitted"
        print(f"{done}; once `srsv sweep status` says every point is done: {again}")
        return
    for stem, out in ctx.sweep_dirs.items():
        status = json.loads(ctx.srsv("sweep", "status", out, "--json"))
        left = [p["name"] for p in status["points"] if p["state"] != "done"]
        if left:
            sys.exit(f"error: {out}: {len(left)} points not done ({', '.join(left[:4])}...)")
    os.makedirs(args.results, exist_ok=True)
    body = exp.report(ctx)
    for stem, out in ctx.sweep_dirs.items():
        dest = os.path.join(args.results, "sweeps", stem)
        shutil.rmtree(dest, ignore_errors=True)
        ctx.srsv("sweep", "archive", out, dest)
    commit = git("rev-parse", "--short", "HEAD")
    # uncommitted changes to anything but the reports and README (which do not change a number)
    dirty = git("status", "--porcelain", "--untracked-files=no", "--", ".", ":!README.md", ":!docs")
    dirty = " (with uncommitted changes)" if dirty else ""
    cmd = shlex.join(["scripts/paper/" + os.path.basename(sys.argv[0]), "--budget", args.budget])
    wall = sum(train_wall(r) for stem in ctx.sweep_dirs for _, _, r in ctx.runs(stem))
    head = [
        f"# {exp.title} ({args.budget} budget)",
        "",
        f"- command: `{cmd}` (sweeps in `{os.path.relpath(args.sweeps, ROOT)}`; resumable)",
        f"- commit: `{commit}`{dirty}, {datetime.date.today().isoformat()}, on {os.cpu_count()} cores",
        f"- budget: {exp.budgets[args.budget]}",
        "- sweep files: " + ", ".join(f"`scripts/paper/sweeps/{os.path.basename(f)}`" for f in files),
        f"- training wall time, summed over runs (`metrics.csv` wall_s): {wall / 60:.0f} min"
        + ("" if args.report_only else f"; this invocation: {(time.time() - started) / 60:.0f} min"),
        "- archived sweeps (no checkpoints): `sweeps/`",
        "",
    ]
    with open(os.path.join(args.results, "README.md"), "w") as f:
        f.write("\n".join(head) + "\n" + body.rstrip() + "\n")
    print(f"report: {os.path.relpath(os.path.join(args.results, 'README.md'), os.getcwd())}")


def train_wall(run):
    path = os.path.join(run, "metrics.csv")
    if not os.path.exists(path):
        return 0.0
    rows = list(csv.DictReader(open(path)))
    return float(rows[-1]["wall_s"]) if rows else 0.0


def md_table(header, rows, align=None):
    align = align or ["---"] + ["---:"] * (len(header) - 1)
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(align) + "|"]
    lines += ["| " + " | ".join(map(str, r)) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def latex_table(header, rows, caption):
    """A booktabs table; ± and bold marks translated."""
    def tex(cell):
        s = str(cell)
        bold = s.startswith("**") and "**" in s[2:]
        s = s.replace("**", "").replace("±", r"$\pm$").replace("%", r"\%").replace("_", r"\_")
        s = s.replace("≥", r"$\geq$").replace("—", "--")
        return r"\textbf{" + s + "}" if bold else s
    cols = "l" + "r" * (len(header) - 1)
    out = [r"\begin{table}[t]", r"\centering", r"\begin{tabular}{" + cols + "}", r"\toprule",
           " & ".join(map(tex, header)) + r" \\", r"\midrule"]
    out += [" & ".join(map(tex, r)) + r" \\" for r in rows]
    out += [r"\bottomrule", r"\end{tabular}", r"\caption{" + tex(caption) + "}", r"\end{table}", ""]
    return "\n".join(out)


def ordering(means, lower_is_better=False, values=False):
    """'a > b > c' of {name: mean}, best first ('>' reads 'better than'; ties within 0.005
    written '≈'); with `values`, each name followed by its mean."""
    sign = -1 if lower_is_better else 1
    items = sorted(means.items(), key=lambda kv: -sign * kv[1])
    label = (lambda n, m: f"{n} {m:.2f}") if values else (lambda n, m: n)
    s = label(*items[0])
    for (_, prev), (name, m) in zip(items, items[1:]):
        s += (" ≈ " if abs(prev - m) < 0.005 else " > ") + label(name, m)
    return s
