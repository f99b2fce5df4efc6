#!/usr/bin/env bash
# The label-efficiency study's queried preference runs on Charger and Key again at forget-gate
# bias 2 with five members a budget instead of three (--members 5; the served ensembles that
# `spectator models ensemble` and the shipped models make have five), to 2,000 pairs
# (docs/guide/label-efficiency.md's section "Five members"):
# experiments/scripts/label_efficiency.sh with this list, records in
# runs/label_efficiency_members5/ (two runs at a time, resumable). Then:
# python -m experiments.label_efficiency report
#
# Usage: experiments/scripts/label_efficiency_members.sh
set -euo pipefail
here="$(dirname "$0")"
R="50 100 200 400 1000 2000"
jobs() {
    for task in charger key; do
        for seed in 0 1 2; do echo "$task preference queried $seed $R"; done
    done
}
jobs | LE_OUT=runs/label_efficiency_members5 LE_ARGS="--forget-bias 2 --members 5" \
    "$here/label_efficiency.sh" /dev/stdin
