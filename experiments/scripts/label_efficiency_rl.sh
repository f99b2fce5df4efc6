#!/usr/bin/env bash
# The label-efficiency study's RL result (docs/guide/label-efficiency.md): DoubleDQN on Key
# with the reward and hidden state of the ensemble trained from 400 queried return labels
# (seed 0 of the study, retrained here, deterministically, and saved to
# runs/label_efficiency_models/), three seeds, in-process. Resumable (finished seeds are
# skipped). Then: python -m experiments.label_efficiency report
set -euo pipefail
cd "$(dirname "$0")/../.."
strategy=${1:-queried}
python -m experiments.label_efficiency run --task key --kind return --strategy "$strategy" \
    --seed 0 --budgets 50 100 200 400 --out runs/label_efficiency_models --save 400
python -m experiments.rl --task key --reward csc --via local \
    --checkpoint "runs/label_efficiency_models/key/models/return-$strategy-s0-n400/model.safetensors" \
    --seeds 3 --out "runs/rl-label-efficiency/$strategy-400" --quiet
