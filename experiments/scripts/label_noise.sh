#!/usr/bin/env bash
# The label-noise sweep (Early et al. 2022, §4.4): CSC, 3 repeats per noise level, resumable.
#   scripts/label_noise.sh [JOBS] [TASK ...]     (default: 2 jobs, timer key)
# Noise 0 is the main sweep (scripts/train_all.sh). Then: python -m experiments.label_noise
set -euo pipefail
# The whole script is one function, read before it runs: editing this file while a sweep
# runs does not change (or break) the running sweep.
main() {
    cd "$(dirname "$0")/../.."
    jobs=${1:-2}
    shift || true
    tasks=("$@")
    [ ${#tasks[@]} -gt 0 ] || tasks=(timer key)
    mkdir -p runs/logs
    for task in "${tasks[@]}"; do
        for noise in 0.1 0.2 0.3 0.5; do
            for r in 0 1 2; do echo "$task $noise $r"; done
        done
    done | xargs -P "$jobs" -L 1 bash -c '
        [ -f "runs/$0/csc/noise$1/r0$2/metrics.json" ] && exit 0
        log="runs/logs/$0-csc-noise$1-r$2.log"
        # Each run holds a lock while it trains (as in train_all.sh): two sweeps side by side
        # never train the same run, nor write to its log.
        exec 9> "runs/logs/$0-csc-noise$1-r$2.lock"
        flock -n 9 || { echo "running elsewhere: $0 noise $1 r$2"; exit 0; }
        [ -f "runs/$0/csc/noise$1/r0$2/metrics.json" ] && exit 0  # finished while we looked
        spectator train --task "$0" --model csc --label-noise "$1" --first-repeat "$2" --out runs --quiet \
            > "$log" 2>&1 && tail -n 1 "$log" || echo "FAILED $0 noise $1 r$2 (see $log)"
    '
}
main "$@"; exit  # one line: bash has read it all before main runs
