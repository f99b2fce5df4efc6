#!/usr/bin/env bash
# The label-efficiency study's preference runs on Charger and Key again at forget-gate bias 2,
# with every budget's batch capped at 16 pairs (--max-batch 16: the user-task rule gives 32 at
# 2,000 pairs and 16 or fewer below, so only the last budget changes), queried to 2,000
# pairs; records in runs/label_efficiency_batch16/. Then Charger's queried runs
# once more without the cap (the rule's 32 at 2,000), on the same machine, records in
# runs/label_efficiency_batch32/: on one machine a run repeats exactly, so below 2,000 these
# repeat the capped runs (the same models, the same pairs asked) and the 2,000-pair budget
# differs in its batch size alone (docs/guide/label-efficiency.md's section "Preference
# batches of 16"). experiments/scripts/label_efficiency.sh with these lists (two runs at
# a time, resumable). Then:
# python -m experiments.label_efficiency report
#
# Usage: experiments/scripts/label_efficiency_batch.sh
set -euo pipefail
here="$(dirname "$0")"
R="50 100 200 400 1000 2000"
capped() {
    for task in charger key; do
        for seed in 0 1 2; do echo "$task preference queried $seed $R"; done
    done
}
control() {
    for seed in 0 1 2; do echo "charger preference queried $seed $R"; done
}
capped | LE_OUT=runs/label_efficiency_batch16 LE_ARGS="--forget-bias 2 --max-batch 16" \
    "$here/label_efficiency.sh" /dev/stdin
control | LE_OUT=runs/label_efficiency_batch32 LE_ARGS="--forget-bias 2" \
    "$here/label_efficiency.sh" /dev/stdin
