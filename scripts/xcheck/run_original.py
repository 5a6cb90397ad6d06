#!/usr/bin/env python3
"""Run the original MAT or MAPPO training script on srsv's sim, their code unchanged.

    run_original.py --impl mat      --src DIR -- --algorithm_name mat   --map_name 3m --seed 1 ...
    run_original.py --impl onpolicy --src DIR -- --algorithm_name mappo --map_name 3m --seed 1 ...

``--src`` is a checkout of PKU-MARL/Multi-Agent-Transformer (be3ff49) or marlbenchmark/on-policy
(de66d7a), fetched for the run and never committed. Before their ``train_smac.py`` is imported,
this puts ``srsv_sc2_adapter.StarCraft2Env`` in place of their env module (``StarCraft2_Env``,
and ``Random_StarCraft2_Env`` for MAT, which imports it unused) and stubs what they import but
never call on this path: pysc2 and s2clientprotocol (StarCraft II's client; their map table
subclasses ``pysc2.maps.lib.Map``) and wandb (imported unconditionally; pass on-policy's
``--use_wandb`` to turn it off, MAT's is off already). Everything after the ``--`` goes to their
``main`` as their command line. Their run folder (``<src>/<pkg>/scripts/results/...``) gets their
tensorboardX logs and, at the end, ``summary.json``; ``--log FILE`` also tees their output.

``--out RUN`` then writes the run in the form a claim file's ``external`` groups read
(``crates/srsv-lab/src/claims.rs``): ``RUN/eval.jsonl`` (their greedy evaluations' win rate at
each logged step, a format change only), ``RUN/config.toml`` (``srsv config show`` of
``--srsv-config`` with ``--srsv-set``: the srsv recipe with the same settings, so the budget and
the seed are the run's), ``RUN/metrics.csv`` (one row: the run's wall time),
``RUN/their_summary.json`` (their ``summary.json`` as written: their losses, entropy, grad norms
and training win rate) and ``RUN/external.json`` (what ran: repository, commit, command line,
wall time).
"""

import argparse
import glob
import importlib
import importlib.util
import json
import os
import re
import subprocess
import sys
import time
import types

HERE = os.path.dirname(os.path.abspath(__file__))


class _Anything(types.ModuleType):
    """A module whose every public attribute is a harmless callable class (never a dunder)."""

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        value = type(name, (), {"__init__": lambda self, *a, **k: None})
        setattr(self, name, value)
        return value


def _stub(name, module=None):
    m = module if module is not None else _Anything(name)
    sys.modules[name] = m
    parent, _, child = name.rpartition(".")
    if parent:
        setattr(sys.modules[parent], child, m)
    return m


def install_stubs():
    for name in ["pysc2", "pysc2.maps", "pysc2.lib", "pysc2.env", "pysc2.run_configs", "pysc2.lib.protocol"]:
        _stub(name)
    lib = _stub("pysc2.maps.lib")
    lib.Map = type("Map", (), {})
    for name in ["s2clientprotocol", "s2clientprotocol.common_pb2", "s2clientprotocol.sc2api_pb2",
                 "s2clientprotocol.raw_pb2", "s2clientprotocol.debug_pb2"]:
        _stub(name)
    if importlib.util.find_spec("wandb") is None:
        wandb = _Anything("wandb")
        wandb.init = lambda *a, **k: (_ for _ in ()).throw(RuntimeError("wandb is stubbed: pass --use_wandb (on-policy)"))
        _stub("wandb", wandb)


def install_env(pkg):
    sys.path.insert(0, HERE)
    import srsv_sc2_adapter

    importlib.import_module(f"{pkg}.envs")
    sc2 = importlib.import_module(f"{pkg}.envs.starcraft2")
    for mod in ["StarCraft2_Env", "Random_StarCraft2_Env"]:
        m = types.ModuleType(f"{pkg}.envs.starcraft2.{mod}")
        m.StarCraft2Env = srsv_sc2_adapter.StarCraft2Env
        m.RandomStarCraft2Env = srsv_sc2_adapter.StarCraft2Env
        sys.modules[m.__name__] = m
        setattr(sc2, mod, m)


class _Tee:
    def __init__(self, stream, path):
        self.stream, self.file = stream, open(path, "a", buffering=1)

    def write(self, s):
        self.stream.write(s)
        self.file.write(s)

    def flush(self):
        self.stream.flush()
        self.file.flush()

    def __getattr__(self, name):  # fileno, isatty, encoding, ...: the wrapped stream's
        return getattr(self.stream, name)


def _git_commit(src):
    try:
        return subprocess.run(["git", "-C", src, "rev-parse", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def write_run(out, a, theirs, src, started, wall_s):
    """Their newest summary.json's eval_win_rate, in srsv's run-folder form (see the docstring)."""
    import tomllib

    summaries = glob.glob(os.path.join(src, a.impl, "scripts", "results", "**", "summary.json"), recursive=True)
    summaries = [p for p in summaries if os.path.getmtime(p) >= started]
    if not summaries:
        sys.exit(f"error: {a.impl} wrote no summary.json under {src}/{a.impl}/scripts/results since the start")
    summary = max(summaries, key=os.path.getmtime)
    with open(summary) as f:
        scalars = json.load(f)
    keys = [k for k in scalars if k.endswith("eval_win_rate/eval_win_rate")]
    if len(keys) != 1:
        sys.exit(f"error: {summary}: expected one eval_win_rate series, found {keys}")
    cmd = [a.srsv, "config", "show", "--config", a.srsv_config] + [x for kv in a.srsv_set for x in ("--set", kv)]
    config = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    cfg = tomllib.loads(config)
    per_epoch = cfg["train"]["envs"] * cfg["train"]["steps"]
    os.makedirs(out, exist_ok=False)
    with open(os.path.join(out, "config.toml"), "w") as f:
        f.write(config)
    # Their own training statistics (losses, entropy, grad norms, training win rate), as logged.
    with open(os.path.join(out, "their_summary.json"), "w") as f:
        json.dump(scalars, f)
        f.write("\n")
    points = sorted((int(step), float(v)) for _, step, v in scalars[keys[0]])
    with open(os.path.join(out, "eval.jsonl"), "w") as f:
        for step, v in points:
            f.write(json.dumps({"epoch": round(step / per_epoch), "env_steps": step, "greedy": True,
                                "metrics": {"win_rate": {"mean": v}}}) + "\n")
    last = points[-1][0] if points else 0
    with open(os.path.join(out, "metrics.csv"), "w") as f:
        f.write("epoch,env_steps,wall_s\n")
        f.write(f"{round(last / per_epoch)},{last},{wall_s:.3f}\n")
    with open(os.path.join(out, "external.json"), "w") as f:
        json.dump({"group": a.group, "implementation": a.impl, "source": src, "commit": a.src_commit or _git_commit(src),
                   "argv": theirs, "srsv_recipe": cmd[1:], "summary_json": summary,
                   "wall_s_including_their_evaluations": round(wall_s, 3)}, f, indent=2)
        f.write("\n")


def main():
    argv = sys.argv[1:]
    theirs = argv[argv.index("--") + 1:] if "--" in argv else []
    ours = argv[: argv.index("--")] if "--" in argv else argv
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--impl", choices=["mat", "onpolicy"], required=True)
    p.add_argument("--src", required=True, help="checkout of the original repository")
    p.add_argument("--log", help="also write their output to this file")
    p.add_argument("--out", help="write the run in srsv's run-folder form here (must not exist)")
    p.add_argument("--group", help="the claim file's group of the run (with --out)")
    p.add_argument("--srsv", default="srsv", help="the srsv binary (with --out)")
    p.add_argument("--srsv-config", help="the srsv recipe with the same settings (with --out)")
    p.add_argument("--srsv-set", action="append", default=[], metavar="KEY=VALUE",
                   help="an override of it, e.g. train.seed=1 (repeatable)")
    p.add_argument("--src-commit", help="the commit of --src (default: git's, if --src is a checkout)")
    a = p.parse_args(ours)
    if a.out and not (a.group and a.srsv_config):
        p.error("--out needs --group and --srsv-config")
    if a.out and os.path.exists(a.out):
        p.error(f"--out {a.out}: exists")
    src = os.path.abspath(a.src)
    if a.src_commit is not None:
        if not re.fullmatch(r"[0-9a-f]{40}", a.src_commit):
            p.error(f"--src-commit {a.src_commit!r}: not a full 40-digit commit hash")
        found = _git_commit(src)
        if found is not None and found != a.src_commit:
            p.error(f"--src-commit {a.src_commit}: --src {src} is at {found}")
    if a.log:
        sys.stdout = _Tee(sys.stdout, a.log)
    sys.path.insert(0, src)
    install_stubs()
    install_env(a.impl)
    train = importlib.import_module(f"{a.impl}.scripts.train.train_smac")
    started = time.time()
    train.main(theirs)
    if a.out:
        write_run(a.out, a, theirs, src, started - 1.0, time.time() - started)


if __name__ == "__main__":
    main()
