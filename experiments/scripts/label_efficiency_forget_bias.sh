#!/usr/bin/env bash
# The label-efficiency study's Charger and Key runs again with the members' LSTMs started from
# a forget-gate bias of 2 (the models' own: 1), docs/guide/label-efficiency.md's section
# "Forget-gate bias 2": experiments/scripts/label_efficiency.sh with this list, records in
# runs/label_efficiency_forget_bias2/ (two runs at a time, resumable). Then:
# python -m experiments.label_efficiency report
#
# Usage: experiments/scripts/label_efficiency_forget_bias.sh
set -euo pipefail
here="$(dirname "$0")"
R="50 100 200 400 1000 2000"  # random returns, queried preferences
Q="50 100 200 400 1000"       # queried returns
jobs() {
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
jobs | LE_OUT=runs/label_efficiency_forget_bias2 LE_ARGS="--forget-bias 2" \
    "$here/label_efficiency.sh" /dev/stdin
