#!/usr/bin/env bash
# Old-vs-new benchmark for refactors that must not cost speed (the block-library issue's "within
# 3%"): `srsv bench train-step` and `srsv bench decode`, each run by both binaries in alternating
# order (old first on odd repetitions, new first on even ones), REPS times. Each invocation is
# itself the median of its own timed repetitions; the summary gives, per measured row, the median
# over REPS of new / old (from the same repetition) and the spread (smallest and largest ratio).
# Run it on an otherwise idle machine; `uptime` is printed before and after.
#
#   scripts/bench-ab.sh OLD_SRSV NEW_SRSV [OUT_DIR]      # REPS=7 by default
#   REPS=60 BENCHES=decode DEC_ARGS="--agents 1024 --batch-envs 0 --naive-max 0 --reps 5" scripts/bench-ab.sh ...
set -euo pipefail
old=$(realpath "${1:?old srsv binary}"); new=$(realpath "${2:?new srsv binary}")
out=$(realpath -m "${3:-bench-ab}"); reps=${REPS:-7}
mkdir -p "$out"
: > "$out/runs.jsonl"
uptime | tee "$out/uptime-before.txt"
# The arguments of each bench (word-split on purpose); BENCHES picks which run.
ts_args=${TS_ARGS:---shapes 3200x8,320x16 --engines fused --value-branches default}
dec_args=${DEC_ARGS:---agents 8,64,256,1024 --naive-max 0 --values-max 64 --batch-envs 32}
run() { # bench tag binary rep
    local bench=$1 tag=$2 bin=$3 rep=$4 args
    if [ "$bench" = train-step ]; then args=$ts_args; else args=$dec_args; fi
    # shellcheck disable=SC2086
    "$bin" bench "$bench" $args --json 2>/dev/null |
        sed "s/^{/{\"bin\":\"$tag\",\"rep\":$rep,\"bench\":\"$bench\",/" >> "$out/runs.jsonl"
}
for rep in $(seq 1 "$reps"); do
    for bench in ${BENCHES:-train-step decode}; do
        # The two binaries of one repetition run back to back, old first on odd repetitions.
        if [ $((rep % 2)) = 1 ]; then run "$bench" old "$old" "$rep"; run "$bench" new "$new" "$rep"
        else run "$bench" new "$new" "$rep"; run "$bench" old "$old" "$rep"; fi
    done
    echo "repetition $rep of $reps done"
done
uptime | tee "$out/uptime-after.txt"
python3 - "$out/runs.jsonl" <<'EOF' | tee "$out/summary.md"
import json, random, statistics, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
def key(r):
    if r["bench"] == "train-step":
        return ("train-step", f'{r["rows"]}x{r["agents"]} {r["mode"]}', "step_s")
    return ("decode", f'{r["agents"]} agents x {r["envs"]} envs', None)
cells = {}
for r in rows:
    b, name, _ = key(r)
    fields = ["step_s"] if b == "train-step" else ["cached_s", "cached_values_s"]
    for f in fields:
        if r.get(f) is None:
            continue
        label = name if b == "train-step" else f'{name}{" + greedy values" if f == "cached_values_s" else ""}'
        cells.setdefault((b, label), {}).setdefault(r["rep"], {})[r["bin"]] = r[f]
def boot_ci(xs, n=2000):
    # 95% percentile-bootstrap interval of the median ratio (fixed seed, 2,000 resamples).
    rng = random.Random(0)
    meds = sorted(statistics.median(rng.choices(xs, k=len(xs))) for _ in range(n))
    return meds[int(0.025 * n)], meds[int(0.975 * n) - 1]
print("| bench | case | old median | new median | new / old (median over reps) | 95% CI (bootstrap) | spread (min-max) | reps |")
print("|---|---|---:|---:|---:|---:|---:|---:|")
for (b, label), per in cells.items():
    pairs = [(v["old"], v["new"]) for v in per.values() if "old" in v and "new" in v]
    ratios = sorted(n / o for o, n in pairs)
    om = statistics.median(o for o, _ in pairs); nm = statistics.median(n for _, n in pairs)
    lo, hi = boot_ci(ratios)
    unit = (lambda s: f"{s * 1e3:.3f} ms") if om < 1 else (lambda s: f"{s:.3f} s")
    print(f"| {b} | {label} | {unit(om)} | {unit(nm)} | {statistics.median(ratios):.3f} | "
          f"{lo:.3f}-{hi:.3f} | {ratios[0]:.3f}-{ratios[-1]:.3f} | {len(pairs)} |")
EOF
