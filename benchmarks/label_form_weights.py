"""The weights of the preference and rating losses beside returns: a small measurement.

Run: ``python -m benchmarks.label_form_weights [--weights 0 0.3 1 3] [--seeds 0 1 2]``.
Prints, for each kind (preferences, ratings) and weight, the mean over seeds of the held-out
per-step rank correlation with the true rewards, the per-step MSE after the best affine map and
the plain reward MSE (:func:`spectator.training.metrics.evaluate_fit`, ``evaluate_bags``).

The task: the counting task of the tests (D = 2: a flag on a step with probability 0.2 and a
noise feature; the reward is 1 on every step after the first flag; 4 to 12 steps), 200
training bags of which 30 carry their return, 40 validation bags (all with returns) and 100
test bags. Preferences: 300 random training pairs (60 validation pairs) labelled by their true
returns without noise (ties ½). Ratings: every training (and validation) bag rated on three
levels by its true return (< 2.5, < 6.5, above). CSC, toy preset, lr 1e-2, batch 16, at most
30 epochs, patience 10; weight 0 is the 30 returns alone. Torch uses one thread.

Measured (2 cores shared, seeds 0–2), per-step Spearman / affine MSE / reward MSE:

=========  ========================  ========================
weight     preferences               ratings
=========  ========================  ========================
0          0.45 / 0.22 / 0.31        0.45 / 0.22 / 0.31
0.3        0.86 / 0.039 / 0.040      0.85 / 0.049 / 0.051
1          0.86 / 0.026 / 0.026      0.85 / 0.055 / 0.056
3          0.62 / 0.16 / 0.26        0.85 / 0.054 / 0.057
=========  ========================  ========================

So the default weights are 1.0 for both (preferences: the best of the three; ratings: flat
from 0.3 to 3). One toy task and three seeds: a starting point, not a tuned value.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from spectator.models import ModelConfig, build_model, fit_zscore
from spectator.training.bags import Bags
from spectator.training.label_forms import (
    FormLabels,
    LabelForms,
    Ratings,
    noiseless_preferences,
)
from spectator.training.metrics import evaluate_bags, evaluate_fit
from spectator.training.mil_training import TrainConfig, train_model


def counting(n: int, seed: int, t_max: int = 12) -> Bags:
    """The counting task's bags, with true per-step rewards."""
    rng = np.random.default_rng(seed)
    lengths = rng.integers(4, t_max + 1, n)
    x = np.zeros((n, t_max, 2), np.float32)
    rewards = np.zeros((n, t_max), np.float32)
    for i, t in enumerate(lengths):
        x[i, :t, 0] = rng.random(t) < 0.2
        x[i, :t, 1] = rng.normal(size=t)
        rewards[i, 1:t] = (np.cumsum(x[i, :t, 0]) > 0)[:-1]
    return Bags(x, lengths.astype(np.int64), rewards.sum(1), rewards)


def ratings(bags: Bags) -> Ratings:
    return Ratings.of(np.arange(len(bags)), np.digitize(bags.returns, [2.5, 6.5]))


def measure(kind: str, weight: float, seed: int) -> tuple[float, float, float]:
    train, val, test = counting(200, 10 + seed), counting(40, 20 + seed), counting(100, 30 + seed)
    rng = np.random.default_rng(seed)
    if kind == "preferences":
        forms = LabelForms(
            FormLabels(noiseless_preferences(train.returns, 300, rng)),
            FormLabels(noiseless_preferences(val.returns, 60, rng)),
        )
    else:
        forms = LabelForms(FormLabels(ratings=ratings(train)), FormLabels(ratings=ratings(val)))
    has = np.arange(len(train)) < 30
    labelled = Bags(
        train.observations, train.lengths, np.where(has, train.returns, np.nan).astype(np.float32),
        train.rewards, has,
    )  # fmt: skip
    config = ModelConfig.from_preset("csc", "toy", normaliser=fit_zscore(train.valid_steps()))
    torch.manual_seed(seed)
    model = build_model(config)
    field = "preference_weight" if kind == "preferences" else "rating_weight"
    recipe = TrainConfig(lr=1e-2, batch_size=16, max_epochs=30, patience=10, **{field: weight})
    train_model(model, labelled, val, recipe, forms=forms if weight else None)
    fit, scored = evaluate_fit(model, test), evaluate_bags(model, test)
    assert fit.reward_affine_mse is not None and scored.reward_mse is not None
    return fit.reward_spearman or 0.0, fit.reward_affine_mse, scored.reward_mse


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", type=float, nargs="+", default=[0.0, 0.3, 1.0, 3.0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = parser.parse_args()
    torch.set_num_threads(1)
    print("| kind | weight | per-step Spearman | affine MSE | reward MSE |")
    print("|---|---|---|---|---|")
    for kind in ("preferences", "ratings"):
        for weight in args.weights:
            rows = np.array([measure(kind, weight, s) for s in args.seeds])
            spearman, affine, mse = rows.mean(0)
            print(f"| {kind} | {weight:g} | {spearman:.3f} | {affine:.4f} | {mse:.4f} |")


if __name__ == "__main__":
    main()
