"""The paper's evaluation metrics, and the scale-free ones of a model trained on other forms.

Holds :func:`evaluate_bags` and :class:`BagMetrics`. Return MSE is the mean over bags of
the squared return error (over the bags whose return is a label: ``Bags.has_return``; NaN when
none is); reward MSE is pooled over every valid step of every bag (as the paper computes it).
Both are in *label-scaled* units: for Lunar Lander, returns and rewards ÷100 (the paper then
quotes reward MSE in units of 1e-5).

A model trained on preferences or ratings alone predicts rewards on a scale of its own
(:mod:`spectator.training.label_forms`), so plain MSE says little about it: :func:`evaluate_fit`
(→ :class:`RewardFit`) gives, over the valid steps of the bags, the rank (Spearman, average
ranks for ties) and linear (Pearson) correlation of predicted with true per-step rewards, the
per-step MSE after the best affine map (least squares ``a·r̂ + b`` against ``r``, label-scaled),
and the rank correlation of predicted with labelled returns over the bags. A correlation is
``None`` where it is undefined (a constant prediction or truth, or fewer than two values).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import torch

from spectator.models import MILRewardModel
from spectator.training.bags import Bags

__all__ = [
    "BagMetrics",
    "RewardFit",
    "affine_mse",
    "evaluate_bags",
    "evaluate_fit",
    "linear_correlation",
    "predict_bags",
    "rank_correlation",
]


@dataclass(frozen=True)
class BagMetrics:
    return_mse: float  # NaN when no bag's return is a label
    reward_mse: float | None
    bags: int
    steps: int
    return_bags: int | None = None  # bags whose return is a label (None: all of them)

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
    return_bags = None
    if bags.has_return is None:
        return_mse = float(np.mean(((pred_returns - bags.returns) / scale) ** 2))
    else:
        have = bags.has_return
        return_bags = int(have.sum())
        err = (pred_returns[have] - bags.returns[have]) / scale
        return_mse = float(np.mean(err**2)) if return_bags else math.nan
    steps = int(bags.lengths.sum())
    reward_mse = None
    if bags.rewards is not None:
        mask = np.arange(bags.observations.shape[1])[None, :] < bags.lengths[:, None]
        err = (pred_rewards - bags.rewards)[mask] / scale
        reward_mse = float(np.mean(err.astype(np.float64) ** 2))
    return BagMetrics(return_mse, reward_mse, len(bags), steps, return_bags)


def _ranks(x: np.ndarray) -> np.ndarray:
    """Ranks 0..n-1 of ``x``, ties sharing their average rank."""
    order = np.argsort(x, kind="mergesort")
    sorted_x = x[order]
    starts = np.r_[0, np.flatnonzero(np.diff(sorted_x) != 0) + 1]
    ends = np.r_[starts[1:], len(x)]
    ranks = np.empty(len(x), np.float64)
    ranks[order] = np.repeat((starts + ends - 1) / 2.0, ends - starts)
    return ranks


def linear_correlation(x: np.ndarray, y: np.ndarray) -> float | None:
    """Pearson's r of ``x`` and ``y`` (float64); ``None`` when either is constant."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    if len(x) < 2:
        return None
    dx, dy = x - x.mean(), y - y.mean()
    den = math.sqrt(float(dx @ dx) * float(dy @ dy))
    if den <= 1e-300 or not math.isfinite(den):
        return None
    return float(np.clip((dx @ dy) / den, -1.0, 1.0))


def rank_correlation(x: np.ndarray, y: np.ndarray) -> float | None:
    """Spearman's ρ of ``x`` and ``y`` (Pearson's r of their average ranks)."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    if len(x) < 2:
        return None
    return linear_correlation(_ranks(x), _ranks(y))


def affine_mse(pred: np.ndarray, true: np.ndarray) -> float:
    """Mean squared error of ``a·pred + b`` against ``true`` for the least-squares (a, b)."""
    p, t = np.asarray(pred, np.float64), np.asarray(true, np.float64)
    dp = p - p.mean()
    var = float(dp @ dp)
    a = float(dp @ (t - t.mean())) / var if var > 1e-300 else 0.0
    residual = t - t.mean() - a * dp
    return float(np.mean(residual**2))


@dataclass(frozen=True)
class RewardFit:
    """Scale-free fit of a model's per-step rewards (module docstring); ``None``: undefined
    (the per-step ones without true rewards in the bags)."""

    reward_spearman: float | None
    reward_pearson: float | None
    reward_affine_mse: float | None  # label-scaled
    return_spearman: float | None
    steps: int

    def as_dict(self) -> dict[str, float | int | None]:
        return asdict(self)


def evaluate_fit(model: MILRewardModel, bags: Bags) -> RewardFit:
    """Per-step rank and linear correlation with the true rewards, the per-step MSE after the
    best affine map, and the rank correlation of predicted with labelled returns."""
    scale = model.config.label_scale
    pred_returns, pred_rewards = predict_bags(model, bags)
    have = bags.return_index()
    return_spearman = rank_correlation(pred_returns[have], bags.returns[have])
    steps = int(bags.lengths.sum())
    if bags.rewards is None or not len(bags):
        return RewardFit(None, None, None, return_spearman, steps)
    mask = np.arange(bags.observations.shape[1])[None, :] < bags.lengths[:, None]
    pred, true = pred_rewards[mask] / scale, bags.rewards[mask] / scale
    return RewardFit(
        rank_correlation(pred, true),
        linear_correlation(pred, true),
        affine_mse(pred, true),
        return_spearman,
        steps,
    )
