#!/usr/bin/env bash
# The quickstart's wall time with two binaries on the same (idle) machine, and whether their
# numbers are the same (metrics.csv without its timing columns, and eval.jsonl):
#
#   scripts/quickstart-time.sh OLD_SRSV NEW_SRSV [OUT_DIR]            # the whole quickstart, once each
#   REPS=4 EPOCHS=10 scripts/quickstart-time.sh OLD_SRSV NEW_SRSV     # short runs, alternating
#
# OLD_SRSV is e.g. an older commit's binary built in a worktree (git worktree add /tmp/old
# <commit> && (cd /tmp/old && cargo build --release)). Each repetition trains
# configs/quickstart.toml once with each binary, old first on odd repetitions and new first on
# even ones, so a change in the machine's speed hits both alike; EPOCHS < 180 stops early and
# evaluates only at the end (train.eval_every = 100, eval.episodes = 1). The whole quickstart
# takes about 5 minutes per run on 2 cores: run nothing else meanwhile.
set -euo pipefail
old=$(realpath "${1:?old srsv binary}"); new=$(realpath "${2:?new srsv binary}")
root="$(cd "$(dirname "$0")/.." && pwd)"
out=$(realpath -m "${3:-$(mktemp -d -t srsv-quickstart-time.XXXXXX)}")
reps=${REPS:-1}; epochs=${EPOCHS:-}
mkdir -p "$out"
extra=()
if [ -n "$epochs" ]; then
    extra=(--set "train.epochs=$epochs" --set train.eval_every=100 --set eval.episodes=1)
fi
status=0
for rep in $(seq "$reps"); do
    order="old new"; [ $((rep % 2)) = 0 ] && order="new old"
    for which in $order; do
        bin=$old; [ "$which" = new ] && bin=$new
        dir="$out/rep$rep-$which"
        if [ -e "$dir" ]; then
            echo "error: $dir exists (give an empty OUT_DIR)" >&2
            exit 2
        fi
        start=$(date +%s.%N)
        "$bin" train --config "$root/configs/quickstart.toml" "${extra[@]}" --out "$dir" > "$dir.log" 2>&1
        end=$(date +%s.%N)
        echo "$start $end" > "$dir.time"
    done
    python3 - "$out" "$rep" <<'PY' || status=1
import csv, sys
out, rep = sys.argv[1], sys.argv[2]
timing = {"wall_s", "env_steps_per_s", "env_s", "decode_s", "update_s"}
def load(which):
    d = f"{out}/rep{rep}-{which}"
    rows = list(csv.DictReader(open(f"{d}/metrics.csv")))
    start, end = map(float, open(f"{d}.time").read().split())
    return d, rows, end - start
cmd = {}
for which in ("old", "new"):
    d, rows, secs = load(which)
    cmd[which] = secs
    tot = lambda c: sum(float(r[c]) for r in rows)
    print(f"rep {rep} {which}: command {secs:.1f} s; training wall_s {float(rows[-1]['wall_s']):.1f} s "
          f"(update {tot('update_s'):.1f} s, decode {tot('decode_s'):.1f} s, env {tot('env_s'):.1f} s)")
strip = lambda rows: [{k: v for k, v in r.items() if k not in timing} for r in rows]
(_, a, _), (_, b, _) = load("old"), load("new")
ev = lambda w: open(f"{out}/rep{rep}-{w}/eval.jsonl").read()
same = strip(a) == strip(b) and ev("old") == ev("new")
print(f"rep {rep}: new / old {cmd['new'] / cmd['old']:.3f}; numbers {'the same' if same else 'DIFFERENT'}")
sys.exit(0 if same else 1)
PY
done
echo "runs in $out"
exit $status
