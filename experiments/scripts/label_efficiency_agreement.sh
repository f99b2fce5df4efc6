#!/usr/bin/env bash
# The label-efficiency study's queried runs on Charger and Key again (pairs to 2,000, return
# labels to 400), at forget-gate bias 2, with three spare members at each budget: six members
# train together and the three that agree most on the pool are the ensemble
# (docs/guide/label-efficiency.md's section "Members picked by agreement"):
# experiments/scripts/label_efficiency.sh with this list,
# records in runs/label_efficiency_agreement/ (two runs at a time, resumable). Then:
# python -m experiments.label_efficiency report
#
# Usage: experiments/scripts/label_efficiency_agreement.sh
set -euo pipefail
here="$(dirname "$0")"
R="50 100 200 400 1000 2000"  # queried pairs: the preference target reads up to 2,000
Q="50 100 200 400"            # queried returns: the return-label target reads 400
jobs() {
    for seed in 0 1 2; do echo "charger preference queried $seed $R"; done
    for task in key charger; do
        for seed in 0 1 2; do echo "$task return queried $seed $Q"; done
    done
    for seed in 0 1 2; do echo "key preference queried $seed $R"; done
}
jobs | LE_OUT=runs/label_efficiency_agreement LE_ARGS="--forget-bias 2 --spare 3" \
    "$here/label_efficiency.sh" /dev/stdin
