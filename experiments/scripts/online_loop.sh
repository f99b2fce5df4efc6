#!/usr/bin/env bash
# The online-loop study of issue 22 (docs/guide/loop.md): DoubleDQN agents trained while
# their CSC reward model learns from an oracle labeller's labels (spectator loop), on Key,
# Charger and Timer, return labels and preferences, three seeds, 80,000 steps each; then the
# relabelling measurement on Key (return labels) and Timer (preferences), with and without
# relabelling the replay buffer when a version lands. About 15 minutes a loop on one free core.
# Resumable: a run with runs/online_loop/<task>/<kind>/sNN/summary.json is skipped.
# Working files (agents, buffers, label stores, models) in data/online_loop/ (git-ignored);
# logs in runs/logs/online_loop/. One loop at a time: each uses two processes (the agent
# and, while it retrains, the reward model), one torch thread each.
#
# Usage: experiments/scripts/online_loop.sh [SEEDS]     (default 3)
# Afterwards: python -m experiments.online_loop report  (needs runs/rl/ for the baselines)
set -euo pipefail
cd "$(dirname "$0")/../.."
seeds=${1:-3}
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 SPECTATOR_TORCH_THREADS=1
mkdir -p runs/logs/online_loop
stamp=$(date -u +%Y%m%dT%H%M%SZ)
python -m experiments.online_loop run --seeds "$seeds" --quiet \
    2>&1 | tee -a "runs/logs/online_loop/study-$stamp.log"
python -m experiments.online_loop.relabel_effect --task key --seeds "$seeds" --quiet \
    2>&1 | tee -a "runs/logs/online_loop/relabel-$stamp.log"
# ... and on Timer with preferences, where the loop learns (two seeds were run)
python -m experiments.online_loop.relabel_effect --task timer --kind preference --seeds 2 \
    --quiet 2>&1 | tee -a "runs/logs/online_loop/relabel-timer-$stamp.log"
python -m experiments.online_loop report --page docs/guide/loop.md \
    --plot docs/guide/loop-study.png --readme README.md | tee -a "runs/logs/online_loop/report-$stamp.log"
