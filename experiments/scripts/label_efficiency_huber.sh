#!/usr/bin/env bash
# The label-efficiency study's return-label runs with a Huber return loss (--huber 0.5) and
# their control, the same runs with the squared error on the same machine; then, with the
# Huber loss, Key's and Charger's queried runs trained for up to 300 epochs, and every task's
# asked 50 labels at a time (docs/guide/label-efficiency.md's section "Return labels with a
# Huber loss"):
# experiments/scripts/label_efficiency.sh with these lists, records in
# runs/label_efficiency_{squared,huber,huber_ep300,huber_fine}/ (two runs at a time,
# resumable). Then: python -m experiments.label_efficiency report
#
# Usage: experiments/scripts/label_efficiency_huber.sh
set -euo pipefail
here="$(dirname "$0")"
Q="50 100 200 400"  # queried: up to the target's 400
F="50 100 150 200 250 300 350 400"
both() {  # queried to 400 and random at the bar's 2,000, for each task
    for task in $1; do
        for seed in 0 1 2; do
            echo "$task return queried $seed $Q"
            echo "$task return random $seed 2000"
        done
    done
}
for arm in squared huber; do
    args=""
    [ "$arm" = squared ] || args="--huber 0.5"
    both "key charger timer" | LE_OUT="runs/label_efficiency_$arm" LE_ARGS="$args" \
        "$here/label_efficiency.sh" /dev/stdin
done
for task in key charger; do
    for seed in 0 1 2; do echo "$task return queried $seed $Q"; done
done | LE_OUT=runs/label_efficiency_huber_ep300 LE_ARGS="--huber 0.5 --max-epochs 300" \
    "$here/label_efficiency.sh" /dev/stdin
for task in key charger timer; do
    for seed in 0 1 2; do echo "$task return queried $seed $F"; done
done | LE_OUT=runs/label_efficiency_huber_fine LE_ARGS="--huber 0.5" \
    "$here/label_efficiency.sh" /dev/stdin
