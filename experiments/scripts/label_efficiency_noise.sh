#!/usr/bin/env bash
# Noise or number (docs/guide/label-efficiency.md's section of that name): the label-efficiency
# study's return-label runs with the Huber loss (--huber 0.5), all on one machine, in three
# arms: the Huber arm again (the control), the labeller without its noise (--flip 0), and
# the noisy labeller with the suspect labels left out (--clean 3: each budget trained twice,
# the second time without the labels whose residual under the first ensemble is beyond three
# robust scales). experiments/scripts/label_efficiency.sh with these lists, records in
# runs/label_efficiency_{huber_rerun,clean,clean3}/ (two runs at a time, resumable). Last,
# where the noiseless labels' models go wrong, step by step (experiments/label_efficiency/
# where.py; records in runs/label_efficiency_where/), and how many wrong labels a ranking by
# residual puts first (experiments/label_efficiency/recheck.py; runs/label_efficiency_recheck/).
# Then:
# python -m experiments.label_efficiency report
#
# Usage: experiments/scripts/label_efficiency_noise.sh
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
cd "$here/../.."
Q="50 100 200 400"  # queried: up to the target's 400
list() {  # queried to 400, random at 400 and at the bar's 2,000, for each task and seed
    for task in key charger timer; do
        for seed in 0 1 2; do
            echo "$task return queried $seed $Q"
            echo "$task return random $seed 400 2000"
        done
    done
}
for arm in huber_rerun clean clean3; do
    case "$arm" in
        huber_rerun) args="--huber 0.5" ;;
        clean) args="--huber 0.5 --flip 0" ;;
        clean3) args="--huber 0.5 --clean 3" ;;
    esac
    list | LE_OUT="runs/label_efficiency_$arm" LE_ARGS="$args" "$here/label_efficiency.sh" /dev/stdin
done
each() {  # python -m experiments.label_efficiency $1 for every task and seed, two at a time
    mkdir -p "runs/logs/label_efficiency_$1"
    for task in key charger timer; do
        for seed in 0 1 2; do echo "$1 $task $seed"; done
    done | xargs -P 2 -L 1 bash -c '
        log="runs/logs/label_efficiency_$0/$1-s$2.log"
        python -m experiments.label_efficiency "$0" --task "$1" --seed "$2" >> "$log" 2>&1 \
            && echo "done: $0 $1 s$2" || echo "FAILED: $0 $1 s$2 (see $log)"'
}
each where
each recheck
