#!/usr/bin/env bash
# The ensembles that ship beside the single CSC models, and the runs the uncertainty study
# reads (docs/guide/uncertainty.md), resumable.
#
#   experiments/scripts/ensembles.sh [TASK ...]     (default: the four 2D tasks and Lunar Lander)
#
# For each task: CSC members at the task's recipe on one shared split (--split-seed 0, so no
# member saw the test split), into runs/ensembles/<task>/csc/rNN; then the five with the
# lowest validation return MSE (Lunar Lander: three) shipped as the next version of
# models/checkpoints/<task>-ens-csc (`spectator models ensemble --best 5`; a version holding
# the same members already is kept). A 2D task's candidates train together as one batched
# model (`spectator train --repeats N`): five a task, eight for Charger, two of whose first
# five stalled on a plateau (validation return MSE 0.14 and 0.33 against 0.02-0.04;
# docs/guide/uncertainty.md). Lunar Lander's CSC is bimodal: two of the paper sweep's five
# repeats (runs/lunar_lander/csc) and two of the first four candidates here (r00, r03) stalled
# on a plateau (validation return MSE 1.6-1.8 against 0.02-0.15), so it ships the three best
# of five candidates. They train one per job (`--first-repeat k --repeats 1`), as two of them
# batched on one thread took longer an epoch than two jobs side by side: 30-40 min a member
# with both cores busy.
# Finished members are skipped. Two jobs run at once, one torch thread each; logs in
# runs/logs/ensembles-<task>[-rK].log.
set -euo pipefail
main() {
    cd "$(dirname "$0")/../.."
    tasks=("$@")
    [ ${#tasks[@]} -gt 0 ] || tasks=(moving key charger timer lunar_lander)
    mkdir -p runs/logs
    data() {
        [ -f "data/$1.npz" ] || spectator data generate "$1" --out "data/$1.npz"
    }
    train() {  # TASK FIRST COUNT
        spectator train --task "$1" --model csc --first-repeat "$2" --repeats "$3" \
            --split-seed 0 --out runs/ensembles --quiet
    }
    export -f data train
    printf '%s\n' "${tasks[@]}" | xargs -P 2 -I{} bash -c 'data {} > runs/logs/data-{}.log 2>&1'
    jobs=()
    for task in "${tasks[@]}"; do
        case "$task" in
            lunar_lander) for k in 0 1 2 3 4; do jobs+=("$task $k 1 -r$k"); done ;;
            charger) jobs+=("$task 0 8 ''") ;;
            *) jobs+=("$task 0 5 ''") ;;
        esac
    done
    printf '%s\n' "${jobs[@]}" | xargs -P 2 -L 1 bash -c \
        'train "$0" "$1" "$2" > "runs/logs/ensembles-$0$3.log" 2>&1'
    for task in "${tasks[@]}"; do
        best=5
        [ "$task" = lunar_lander ] && best=3
        spectator models ensemble --runs "runs/ensembles/$task/csc" --best "$best" \
            --out models/checkpoints
    done
}
main "$@"
