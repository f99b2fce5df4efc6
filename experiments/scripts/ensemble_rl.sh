#!/usr/bin/env bash
# What an ensemble should give an agent as its hidden state (issue 20): DoubleDQN on the
# ensemble's reward (the members' mean) with every member's h appended (as served) or
# member 0's alone, and, as a baseline, on member 0's own reward and h (its run's model). Resumable (finished
# seeds are skipped); in-process (LocalReward), one torch thread.
#
#   experiments/scripts/ensemble_rl.sh [TASK ...]     (default: key charger)
#
# Needs the shipped ensembles (experiments/scripts/ensembles.sh). Runs go to
# runs/rl-ensemble/<task>/csc-local{,-first}/sNN and runs/rl-ensemble/member0/<task>/...;
# the table: python -m experiments.rl.ensemble_hidden
set -euo pipefail
main() {
    cd "$(dirname "$0")/../.."
    tasks=("$@")
    [ ${#tasks[@]} -gt 0 ] || tasks=(key charger)
    for task in "${tasks[@]}"; do
        ens=$(ls models/checkpoints/"$task"-ens-csc/v*.safetensors | sort -V | tail -1)
        for hidden in all first; do
            python -m experiments.rl --task "$task" --reward csc --via local \
                --checkpoint "$ens" --hidden "$hidden" --seeds 3 --out runs/rl-ensemble --quiet
        done
        # Member 0's own run (the ensemble's record names it).
        first=$(python -c "import json, sys; print(json.load(open(sys.argv[1]))['member_metrics'][0]['run'])" "${ens%.safetensors}.json")
        python -m experiments.rl --task "$task" --reward csc --via local \
            --checkpoint "$first/model.safetensors" --seeds 3 \
            --out runs/rl-ensemble/member0 --quiet
    done
}
main "$@"
