"""DubinsCar population tables (the paper's Tables 1 and 2): numbered checkpoints of every run
evaluated greedily, zero-shot, at 8..1024 cars; cells pooled over a group's seeds."""
import hashlib
import json
import os
import sys

from common import latex_table, md_table, ordering

PAPER_NAMES = {"srsv": "SrSv", "mat": "MAT", "mappo": "MAPPO", "a2po": "A2PO"}
ALGOS = ["mappo", "a2po", "mat", "srsv"]  # the paper's column order


def evaluate_checkpoints(ctx, sweep, epoch, agents, episodes, seeds):
    """{group: {population: {metric: (mean, std)}}} of `epoch-NNNN` of every run, pooled over
    the group's runs (means of equal-size samples average; the pooled variance adds the spread
    of the run means)."""
    per_group = {}
    for name, group, run in ctx.runs(sweep):
        ckpt = os.path.join(run, "checkpoints", f"epoch-{epoch:04d}")
        if not os.path.isdir(ckpt):
            sys.exit(f"error: {ckpt}: no such checkpoint (train.checkpoint_every must divide {epoch})")
        res = cached_eval(ctx, sweep, name, epoch, ckpt, agents, episodes, seeds)
        per_group.setdefault(group, []).append(res)
    pooled = {}
    for group, results in per_group.items():
        pooled[group] = {}
        for pop in agents:
            pooled[group][pop] = {}
            for metric in results[0][pop]:
                ms = [r[pop][metric]["mean"] for r in results]
                vs = [r[pop][metric]["std"] ** 2 for r in results]
                mean = sum(ms) / len(ms)
                var = sum(v + (m - mean) ** 2 for v, m in zip(vs, ms)) / len(ms)
                pooled[group][pop][metric] = (mean, var ** 0.5)
    return pooled


def cached_eval(ctx, sweep, name, epoch, ckpt, agents, episodes, seeds):
    """`srsv eval` of one checkpoint, kept in the report folder (evals/SWEEP/POINT-epoch-NNNN.json:
    the raw per-population metrics, for checking the tables) and reused when its settings and
    the checkpoint's weights match, so that --report-only and a run stopped during the
    evaluations do not evaluate again."""
    path = os.path.join(ctx.results, "evals", sweep, f"{name}-epoch-{epoch:04d}.json")
    with open(os.path.join(ckpt, "model.bpk"), "rb") as f:
        weights = hashlib.sha256(f.read()).hexdigest()  # a retrained run is evaluated again
    settings = {"checkpoint": os.path.relpath(ckpt, ctx.sweep_dirs[sweep]), "model_sha256": weights,
                "agents": agents, "episodes": episodes, "seeds": seeds, "seed": 5000, "greedy": True}
    if os.path.exists(path):
        kept = json.load(open(path))
        if kept["settings"] == settings:
            return {p["agents"]: p["metrics"] for p in kept["populations"]}
    print(f"   eval {name} epoch {epoch} at {agents}", flush=True)
    res = ctx.eval_json(ckpt, agents, episodes, seeds, 5000)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path + ".tmp", "w") as f:
        json.dump({"settings": settings,
                   "populations": [{"agents": p, "metrics": m} for p, m in res.items()]}, f, indent=1)
    os.replace(path + ".tmp", path)
    return res


def population_table(res, columns, agents, metric, paper=None):
    """Rows = populations, columns = (label, result key, group); in each row the best mean of
    each result key's columns bold (as the paper bolds within each budget); 'ours / paper' when
    the paper has the cell. Returns (header, rows)."""
    header = ["eval cars"] + [label for label, _, _ in columns]
    rows = []
    for pop in agents:
        cells, best = {}, {}
        for label, key, group in columns:
            cells[label] = res[key][group][pop][metric]
            best[key] = max(best.get(key, float("-inf")), cells[label][0])
        row = [str(pop)]
        for label, key, group in columns:
            m, s = cells[label]
            cell = f"{m:.3f} ± {s:.3f}"
            if m == best[key]:
                cell = f"**{cell}**"
            if paper is not None:
                p = paper.get((key, group), {}).get(pop)
                cell += f" / {p:.2f}" if p is not None else " / —"
            row.append(cell)
        rows.append(row)
    return header, rows


def ordering_lines(res, keys, agents, metric, paper=None):
    """One line per (key, population): our ordering of the algorithms and the paper's."""
    lines = []
    for key, title in keys:
        for pop in agents:
            ours = {PAPER_NAMES[g]: res[key][g][pop][metric][0] for g in ALGOS if g in res[key]}
            line = f"- {title}, {pop} cars: ours {ordering(ours)}"
            if paper is not None:
                theirs = {PAPER_NAMES[g]: paper[(key, g)][pop] for g in ALGOS if pop in paper.get((key, g), {})}
                if theirs:
                    line += f"; paper {ordering(theirs)}"
                    if max(ours, key=ours.get) != max(theirs, key=theirs.get):
                        line += " — **the best algorithm differs**"
            lines.append(line)
    return "\n".join(lines) + "\n"


def write_tables(ctx, res, columns, agents, metric, title, stem, paper=None):
    header, rows = population_table(res, columns, agents, metric, paper)
    md = f"**{title}**" + (" (ours / the paper's)" if paper else "") + "\n\n" + md_table(header, rows)
    header_tex, rows_tex = population_table(res, columns, agents, metric, None)
    with open(os.path.join(ctx.results, stem + ".tex"), "w") as f:
        f.write(latex_table(header_tex, rows_tex, title))
    return md
