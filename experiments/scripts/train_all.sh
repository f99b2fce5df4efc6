#!/usr/bin/env bash
# The full training sweep behind docs/paper/results.md and models/checkpoints/, resumable.
#
#   scripts/train_all.sh [JOBS] [TASK ...]     (default: 2 jobs, every task)
#
# Runs `spectator train` once per (task, architecture, repeat), JOBS at a time with one
# torch thread each (two jobs on two cores was as fast as one job with two threads).
# Finished repeats are skipped, so rerunning after an interruption resumes (a repeat with
# fewer starts than its recipe now asks trains only the missing ones). Datasets are
# generated first if missing. Repeats: 10 for CSC and 5 for the others on the toy and 2D
# tasks; 5 for CSC and 2 for the others on Lunar Lander.
# Afterwards: spectator evaluate --runs runs --ship models/checkpoints
set -euo pipefail
# The whole script is one function, read before it runs: editing this file while a sweep
# runs does not change (or break) the running sweep.
main() {
    cd "$(dirname "$0")/../.."
    jobs=${1:-2}
    shift || true
    tasks=("$@")
    [ ${#tasks[@]} -gt 0 ] || tasks=(timer key charger moving toggle_switch push_switch dial lunar_lander)
    mkdir -p runs/logs

    for task in "${tasks[@]}"; do
        [ -f "data/$task.npz" ] || spectator data generate "$task" --out "data/$task.npz"
    done

    # Repeat-major order, CSC first, then the three baselines round by round: every task gets a
    # first model of each architecture early, so a sweep cut short still leaves something to
    # ship and evaluate everywhere.
    repeats() {  # task arch -> number of repeats
        if [ "$1" = lunar_lander ]; then [ "$2" = csc ] && echo 5 || echo 2
        else [ "$2" = csc ] && echo 10 || echo 5; fi
    }
    queue() {
        for ((r = 0; r < 10; r++)); do
            for task in "${tasks[@]}"; do
                [ "$r" -lt "$(repeats "$task" csc)" ] && echo "$task csc $r"
            done
        done
        for ((r = 0; r < 5; r++)); do
            for arch in ins emb isnn; do
                for task in "${tasks[@]}"; do
                    [ "$r" -lt "$(repeats "$task" "$arch")" ] && echo "$task $arch $r"
                done
            done
        done
    }

    # `spectator pending` drops the finished runs (those with as many starts as their recipe
    # asks; a run with fewer is pending and `spectator train` adds the missing starts). A run
    # holds runs/logs/<task>-<arch>-rN.lock (flock) while it trains, so two sweeps started
    # side by side never train the same run; the lock goes with the process.
    queue | spectator pending --out runs | xargs -P "$jobs" -L 1 bash -c '
        log="runs/logs/$0-$1-r$2.log"
        exec 9> "runs/logs/$0-$1-r$2.lock"  # held until this run ends, by the trainer too
        flock -n 9 || { echo "running elsewhere: $0 $1 r$2"; exit 0; }
        [ -n "$(echo "$0 $1 $2" | spectator pending --out runs)" ] || exit 0  # finished while we looked
        spectator train --task "$0" --model "$1" --repeats 1 --first-repeat "$2" --out runs --quiet > "$log" 2>&1 \
            && tail -n 1 "$log" || echo "FAILED $0 $1 r$2 (see $log)"
    '
}
main "$@"; exit  # one line: bash has read it all before main runs
