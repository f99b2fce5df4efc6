#!/usr/bin/env bash
# The RL sweep behind docs/paper/rl.md, resumable: finished runs (summary.json present) are skipped.
#
#   scripts/rl_all.sh [JOBS]        (default: 2 jobs at once, one torch thread each)
#
# Environment (all optional):
#   TASKS="timer moving key charger"   REWARDS="oracle oracle-no-hidden csc"   SEEDS=3
#   VIA=http     learnt rewards over HTTP (a server is started on PORT unless URL is set)
#                or local (in-process); without shipped checkpoints (models/checkpoints/
#                <task>-<arch>/) a learnt reward falls back to --via local on
#                runs/<task>/<arch>/r00/model.safetensors (train it first:
#                docs/paper/reproduce.md).
#   OBSERVE=h    what a learnt reward appends: h (as the paper), hc (h and the LSTM cell
#                state c) or htc (h and tanh(c)); with hc or htc runs go to
#                OUT/<task>/<reward>-<observe>-<via>/
#   URL=http://127.0.0.1:8000   use a server that is already running
#   PORT=8791  MODELS=models/checkpoints
#   EPISODES=    (default: the task's, from Early et al. 2022, appendix F: 400 on 2D tasks)
#   OUT=runs/rl
# Logs: OUT/logs/<task>-<source>-sNN.log. Afterwards: python -m experiments.rl.curves
set -euo pipefail
# The whole script is one function, read before it runs: editing this file while a sweep
# runs does not change (or break) the running sweep.
main() {
    cd "$(dirname "$0")/../.."
    jobs=${1:-2}
    read -r -a tasks <<< "${TASKS:-timer moving key charger}"
    read -r -a rewards <<< "${REWARDS:-oracle oracle-no-hidden csc}"
    seeds=${SEEDS:-3}
    via=${VIA:-http}
    observe=${OBSERVE:-h}
    port=${PORT:-8791}
    models=${MODELS:-models/checkpoints}
    out=${OUT:-runs/rl}
    export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 SPECTATOR_TORCH_THREADS=1
    mkdir -p "$out/logs"

    learnt() { case "$1" in csc | ins | emb | isnn) return 0 ;; *) return 1 ;; esac; }
    shipped() { compgen -G "$models/$1-$2/v*.safetensors" > /dev/null; }

    # One line per run: task reward seed via checkpoint ("-" for none).
    queue() {
        for ((s = 0; s < seeds; s++)); do
            for reward in "${rewards[@]}"; do
                for task in "${tasks[@]}"; do
                    if ! learnt "$reward"; then
                        echo "$task $reward $s - -"
                    elif [ "$via" = http ] && shipped "$task" "$reward"; then
                        echo "$task $reward $s http -"
                    elif shipped "$task" "$reward"; then
                        echo "$task $reward $s local -"
                    else
                        echo "$task $reward $s local runs/$task/$reward/r00/model.safetensors"
                    fi
                done
            done
        done
    }

    server_pid=
    # (Not `queue | grep -q`: with pipefail, grep's early exit would fail the pipeline.)
    if [ -z "${URL:-}" ] && [[ "$(queue)" == *" http "* ]]; then
        URL="http://127.0.0.1:$port"
        spectator serve --models "$models" --port "$port" --log-level warning \
            > "$out/logs/server.log" 2>&1 &
        server_pid=$!
        trap 'kill "$server_pid" 2> /dev/null || true' EXIT
        for _ in $(seq 60); do
            curl -fs "$URL/readyz" > /dev/null 2>&1 && break
            sleep 1
        done
        curl -fs "$URL/readyz" > /dev/null || { echo "server did not start: see $out/logs/server.log"; exit 1; }
    fi
    export URL

    queue | OUT="$out" EPISODES="${EPISODES:-}" OBSERVE="$observe" xargs -P "$jobs" -L 1 bash -c '
        task=$0 reward=$1 seed=$2 via=$3 ckpt=$4
        case "$reward" in
            oracle | oracle-no-hidden) source=$reward ;;
            *) [ "$OBSERVE" = h ] && source=$reward-$via || source=$reward-$OBSERVE-$via ;;
        esac
        dir="$OUT/$task/$source/s$(printf %02d "$seed")"
        [ -f "$dir/summary.json" ] && exit 0
        args=(--task "$task" --reward "$reward" --seeds 1 --first-seed "$seed" --out "$OUT")
        [ "$via" != - ] && args+=(--via "$via" --observe "$OBSERVE")
        [ "$via" = http ] && args+=(--url "$URL")
        [ "$ckpt" != - ] && args+=(--checkpoint "$ckpt")
        [ -n "$EPISODES" ] && args+=(--episodes "$EPISODES")
        log="$OUT/logs/$task-$source-s$(printf %02d "$seed").log"
        python -m experiments.rl "${args[@]}" > "$log" 2>&1 && tail -n 2 "$log" | head -n 1 || echo "FAILED $task $source s$seed (see $log)"
    '
}
main "$@"; exit  # one line: bash has read it all before main runs
