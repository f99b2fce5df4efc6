#!/usr/bin/env bash
# Other rules for picking return labels (experiments/label_efficiency/variants.py), beside the
# served rule and random labels rerun with the same code: the section "Other rules tried for
# return labels" of docs/guide/label-efficiency.md (the rule half is GET /v1/queries'
# strategy=hedged). Two runs at a time (one torch thread each), resumable; logs in
# runs/logs/label_efficiency_variants/. Then:
# python -m experiments.label_efficiency report --readme README.md
#
# Usage: experiments/scripts/label_efficiency_variants.sh [JOBS_FILE]
# JOBS_FILE: one run per line, "rule task seed" (default: the list below, in the order it ran).
set -euo pipefail
main() {  # read whole before it runs: editing the file meanwhile changes nothing
    cd "$(dirname "$0")/../.."
    for task in key charger timer; do
        [ -f "data/le/$task.npz" ] ||
            spectator data generate "$task" -n 6000 -s 21 -o "data/le/$task.npz" -q
    done
    mkdir -p runs/logs/label_efficiency_variants
    jobs "$@" | xargs -P 2 -L 1 bash -c '
        log="runs/logs/label_efficiency_variants/$0-$1-s$2.log"
        python -m experiments.label_efficiency variant --rule "$0" --task "$1" --seed "$2" \
            >> "$log" 2>&1 && echo "done: $0 $1 s$2" || echo "FAILED: $0 $1 s$2 (see $log)"'
}
jobs() {
    if [ $# -gt 0 ]; then cat "$1"; return; fi
    local rule seed
    for rule in cover mix half base random; do
        for seed in 0 1; do echo "$rule key $seed"; done
    done
    for seed in 0 1; do
        for rule in half base random; do echo "$rule charger $seed"; done
    done
    for rule in half base random; do
        for seed in 0 1; do echo "$rule timer $seed"; done
    done
    for rule in half base random; do echo "$rule charger 2"; done
    for task in key timer; do
        for rule in half base random; do echo "$rule $task 2"; done
    done
}
main "$@"
