#!/usr/bin/env bash
# The retraining demonstration of docs/guide/retraining.md: the shipped key-csc faces a changed
# oracle (a second treasure room), labels from that world go in through the API, `spectator
# retrain` publishes v2 through the gate, the served reward MSE against the new oracle falls;
# then labels from a world where the treasure moved are refused by the gate.
#
# Needs data/key.npz (spectator data generate key); the model is key-csc v1, kept in
# runs/rl/served-models/key-csc/v1.safetensors (the shipped key-csc is a later version).
# Writes data/retrain-demo/ (results.json, models, labels, logs; git-ignored).
# About 12 minutes on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/../.."
exec python -m experiments.retrain_demo "$@"
