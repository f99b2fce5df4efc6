#!/usr/bin/env bash
# The label-efficiency study of issue 21 (docs/guide/label-efficiency.md), two runs at a time
# (one torch thread each), resumable: a finished budget of a run is skipped. Records in
# $LE_OUT (default runs/label_efficiency/), logs in runs/logs/<its name>/. Then:
# python -m experiments.label_efficiency report
#
# Usage: [LE_OUT=DIR] [LE_ARGS="--forget-bias 2"] experiments/scripts/label_efficiency.sh [JOBS_FILE]
# JOBS_FILE: one run per line, "task kind strategy seed budgets..." (default: the study's own
# list below, in the order it was run); LE_ARGS: more options of every run.
set -euo pipefail
cd "$(dirname "$0")/../.."
for task in key charger timer; do
    [ -f "data/le/$task.npz" ] || spectator data generate "$task" -n 6000 -s 21 -o "data/le/$task.npz" -q
done
export LE_OUT="${LE_OUT:-runs/label_efficiency}" LE_ARGS="${LE_ARGS:-}"
export LE_LOGS="runs/logs/$(basename "$LE_OUT")"
mkdir -p "$LE_LOGS"
R="50 100 200 400 1000 2000"  # random returns, queried preferences
Q="50 100 200 400 1000"       # queried returns, random preferences
S="50 100 200 400"            # ratings
jobs() {
    if [ $# -gt 0 ]; then cat "$1"; return; fi
    for seed in 0 1; do
        for task in key charger timer; do
            echo "$task return queried $seed $Q"
            echo "$task return random $seed $R"
        done
        for task in key charger; do
            echo "$task preference queried $seed $R"
            [ "$seed" = 1 ] || echo "$task preference random $seed $Q"
        done
    done
    echo "key rating queried 0 $S"
    echo "key rating random 0 $S"
    # later additions: a third seed of Charger's queried pairs, random pairs at 2,000
    echo "charger preference queried 2 $R"
    echo "charger preference random 0 2000"
    echo "charger preference random 1 2000"
    # a third seed of the return-label runs (added 2026-12-18), so that every return-label
    # cell the target reads has three seeds
    for task in charger key timer; do
        echo "$task return random 2 $R"
        echo "$task return queried 2 $Q"
    done
    # a third seed of Key's queried pairs (added 2026-12-18): the preference target's Key
    # cell had two
    echo "key preference queried 2 $R"
    # seeds 1 and 2 of Key's ratings (added 2026-12-18): one seed could not tell the two apart
    for seed in 1 2; do
        echo "key rating queried $seed $S"
        echo "key rating random $seed $S"
    done
}
jobs "$@" | xargs -P 2 -L 1 bash -c '
    log="$LE_LOGS/$0-$1-$2-s$3.log"
    # shellcheck disable=SC2086  # LE_ARGS: several options
    python -m experiments.label_efficiency run --task "$0" --kind "$1" --strategy "$2" \
        --seed "$3" --budgets "${@:4}" --out "$LE_OUT" $LE_ARGS >> "$log" 2>&1 \
        && echo "done: $0 $1 $2 s$3" || echo "FAILED: $0 $1 $2 s$3 (see $log)"'
