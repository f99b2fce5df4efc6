#!/usr/bin/env bash
# The label-efficiency study's Charger and Key runs again with the members' LSTMs started from
# a forget-gate bias of 2 (the models' own: 1), docs/guide/label-efficiency.md's section
# "Forget-gate bias 2". Two runs at a time (one torch thread each), resumable: a finished
# budget of a run is skipped. Records in runs/label_efficiency_forget_bias2/, logs in
# runs/logs/label_efficiency_forget_bias2/. Then: python -m experiments.label_efficiency report
#
# Usage: experiments/scripts/label_efficiency_forget_bias.sh [JOBS_FILE]
# JOBS_FILE: one run per line, "task kind strategy seed budgets..." (default: the list below,
# in the order it was run).
set -euo pipefail
cd "$(dirname "$0")/../.."
for task in key charger; do
    [ -f "data/le/$task.npz" ] || spectator data generate "$task" -n 6000 -s 21 -o "data/le/$task.npz" -q
done
mkdir -p runs/logs/label_efficiency_forget_bias2
R="50 100 200 400 1000 2000"  # random returns, queried preferences
Q="50 100 200 400 1000"       # queried returns
jobs() {
    if [ $# -gt 0 ]; then cat "$1"; return; fi
    for seed in 0 1 2; do echo "charger preference queried $seed $R"; done
    for seed in 0 1 2; do
        echo "charger return random $seed $R"
        echo "charger return queried $seed $Q"
    done
    echo "charger preference random 0 $R"
    echo "charger preference random 1 2000"
    for seed in 0 1 2; do echo "key preference queried $seed $R"; done
    for seed in 0 1 2; do
        echo "key return random $seed $R"
        echo "key return queried $seed $Q"
    done
}
jobs "$@" | xargs -P 2 -L 1 bash -c '
    log="runs/logs/label_efficiency_forget_bias2/$0-$1-$2-s$3.log"
    python -m experiments.label_efficiency run --task "$0" --kind "$1" --strategy "$2" \
        --seed "$3" --budgets "${@:4}" --forget-bias 2 --out runs/label_efficiency_forget_bias2 \
        >> "$log" 2>&1 && echo "done: $0 $1 $2 s$3" || echo "FAILED: $0 $1 $2 s$3 (see $log)"'
