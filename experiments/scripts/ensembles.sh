#!/usr/bin/env bash
# The ensembles that ship beside the single CSC models, and the runs the uncertainty study
# reads (docs/guide/uncertainty.md), resumable.
#
#   experiments/scripts/ensembles.sh [TASK ...]     (default: the four 2D tasks)
#
# For each task: CSC members at the task's recipe, trained together as one batched model
# (`spectator train --repeats N`) on one shared split (--split-seed 0, so no member saw the
# test split), into runs/ensembles/<task>/csc/rNN; then the five with the lowest validation
# return MSE shipped as the next version of models/checkpoints/<task>-ens-csc (`spectator
# models ensemble --best 5`; a version holding the same members already is kept). Five
# candidates a task, eight for Charger, two of whose first five stalled on a plateau
# (validation return MSE 0.14 and 0.33 against 0.02-0.04; docs/guide/uncertainty.md).
# Finished members are skipped. Two tasks train at once, one torch thread each; logs in
# runs/logs/ensembles-<task>.log.
set -euo pipefail
main() {
    cd "$(dirname "$0")/../.."
    tasks=("$@")
    [ ${#tasks[@]} -gt 0 ] || tasks=(moving key charger timer)
    mkdir -p runs/logs
    one() {
        local task=$1
        [ -f "data/$task.npz" ] || spectator data generate "$task" --out "data/$task.npz"
        local candidates=5
        [ "$task" = charger ] && candidates=8
        spectator train --task "$task" --model csc --repeats "$candidates" --split-seed 0 \
            --out runs/ensembles --quiet
        spectator models ensemble --runs "runs/ensembles/$task/csc" --best 5 \
            --out models/checkpoints
    }
    export -f one
    printf '%s\n' "${tasks[@]}" | xargs -P 2 -I{} bash -c 'one {} > runs/logs/ensembles-{}.log 2>&1'
}
main "$@"
