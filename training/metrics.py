"""The paper's evaluation metrics.

Holds :func:`evaluate_bags` and :class:`BagMetrics`. Return MSE is the mean over bags of
the squared return error; reward MSE is pooled over every valid step of every bag (as the
paper computes it). Both are in *label-scaled* units: for Lunar Lander, returns and rewards
÷100 (the paper then quotes reward MSE in units of 1e-5).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch

from spectator.models import MILRewardModel
from spectator.training.bags import Bags

__all__ = ["BagMetrics", "evaluate_bags", "predict_bags"]


@dataclass(frozen=True)
class BagMetrics:
    return_mse: float
    reward_mse: float | None
    bags: int
    steps: int

    def as_dict(self) -> dict[str, float | int | None]:
        return asdict(self)


def predict_bags(
    model: MILRewardModel, bags: Bags, *, batch_size: int = 256
) -> tuple[np.ndarray, np.ndarray]:
    """Predicted returns (N,) and rewards (N, T) in task units, eval mode, no gradients."""
    was_training = model.training
    model.eval()
    returns = np.zeros(len(bags), np.float32)
    rewards = np.zeros(bags.observations.shape[:2], np.float32)
    try:
        with torch.inference_mode():
            for start in range(0, len(bags), batch_size):
                index = np.arange(start, min(start + batch_size, len(bags)))
                x, lengths, _ = bags.batch(index)
                out = model(x, lengths)
                returns[index] = out.returns.numpy()
                rewards[index, : x.shape[1]] = out.rewards.numpy()
    finally:
        model.train(was_training)
    return returns, rewards


def evaluate_bags(model: MILRewardModel, bags: Bags) -> BagMetrics:
    """Return MSE and (when the bags carry true rewards) pooled reward MSE, label-scaled."""
    scale = model.config.label_scale
    pred_returns, pred_rewards = predict_bags(model, bags)
    return_mse = float(np.mean(((pred_returns - bags.returns) / scale) ** 2))
    steps = int(bags.lengths.sum())
    reward_mse = None
    if bags.rewards is not None:
        mask = np.arange(bags.observations.shape[1])[None, :] < bags.lengths[:, None]
        err = (pred_rewards - bags.rewards)[mask] / scale
        reward_mse = float(np.mean(err.astype(np.float64) ** 2))
    return BagMetrics(return_mse, reward_mse, len(bags), steps)
