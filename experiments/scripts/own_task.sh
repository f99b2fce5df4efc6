#!/usr/bin/env bash
# The walkthrough of docs/your-own-task.md, end to end, as its figures were made: a server with
# an empty models folder, the task created, 1,000 scripted episodes labelled over HTTP,
# training from the labels with publish and reload, the served model scored, PPO agents on the
# true reward (with and without the hidden bit) and on the served reward, the served agent's
# own episodes recorded and labelled by id, retraining through the gate, reload, and the
# figures written into docs/your-own-task.md and docs/benchmarks.md.
#
# Resumable: each step that has its output is skipped (delete runs/own_task/lake/ to redo it;
# the RL runs skip per seed). Work files (labels, models, logs) go to data/own_task/
# (git-ignored); the figures to runs/own_task/lake/ (kept in git).
# About 25 minutes on 2 cores. PORT (default 8765) is the server's port.
set -euo pipefail
cd "$(dirname "$0")/../.."
PORT=${PORT:-8765}
WORK=data/own_task
OUT=runs/own_task/lake
SEEDS=${SEEDS:-5}
export SPECTATOR_URL=http://127.0.0.1:$PORT
LABELS=sqlite:///$WORK/labels.sqlite
mkdir -p "$WORK/models" "$OUT"

SPECTATOR_LABEL_STORE=$LABELS spectator serve --models "$WORK/models" --port "$PORT" \
    > "$WORK/server.log" 2>&1 &
SERVER=$!
trap 'kill $SERVER 2>/dev/null || true; wait $SERVER 2>/dev/null || true' EXIT
for _ in $(seq 60); do
    curl -sf "$SPECTATOR_URL/healthz" > /dev/null && break
    sleep 1
done

# 1. the task, and labelled episodes of a simple policy
spectator tasks show lake > /dev/null 2>&1 || spectator tasks create lake --obs-dim 2 \
    --obs-names row,col --description "FrozenLake-v1 4x4, not slippery: home pays once the key is fetched"
if [ ! -f "$OUT/collect.log" ] || [ ! -f "$WORK/labels.sqlite" ]; then  # the labels are not in git
    python -m experiments.own_task.collect --episodes 1000 2>&1 | tail -1 | tee "$OUT/collect.log"
fi

# 2. train from the labels alone, publish v1 and reload the server
if [ ! -f "$WORK/models/lake-csc/v1.safetensors" ]; then
    { time spectator train --task lake --model csc --labels "$LABELS" --out "$OUT/train" \
        --publish "$WORK/models" --server "$SPECTATOR_URL" --quiet ; } 2>&1 | tee "$OUT/train.log"
fi
[ -f "$OUT/score-v1.json" ] || python -m experiments.own_task.served score --version 1 \
    --out "$OUT/score-v1.json" > /dev/null

# 3. agents: on the true reward with and without the hidden bit, and on the served reward
python -m experiments.own_task.agent --reward oracle-h --seeds "$SEEDS" --out "$OUT/rl"
python -m experiments.own_task.agent --reward oracle --seeds "$SEEDS" --out "$OUT/rl"
python -m experiments.own_task.agent --reward served --version 1 --seeds "$SEEDS" --out "$OUT/rl"

# 4. the served agent's own episodes, recorded and labelled by id; retrain; reload
[ -f "$OUT/agent-episodes.json" ] || python -m experiments.own_task.served agent-episodes \
    --agent "$OUT/rl/served/s00/agent.zip" --version 1 --episodes 300 \
    --out "$OUT/agent-episodes.json" > /dev/null
if [ ! -f "$OUT/retrain.json" ]; then
    spectator retrain --model lake-csc --labels "$LABELS" --models "$WORK/models" \
        --reload "$SPECTATOR_URL" --report "$OUT/retrain.json" --quiet | tee "$OUT/retrain.log"
fi
for v in 1 2; do  # both versions on the held-out episodes and on the agent's labelled ones
    if [ -f "$WORK/models/lake-csc/v$v.safetensors" ] && [ ! -f "$OUT/agent-score-v$v.json" ]; then
        python -m experiments.own_task.served score --version $v --agent-labels "$LABELS" \
            --out "$OUT/agent-score-v$v.json" > /dev/null
    fi
done

# 5. the figures
python -m experiments.own_task.report --runs "$OUT" --doc docs/your-own-task.md \
    --benchmarks docs/benchmarks.md --readme README.md
