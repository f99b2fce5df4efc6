"""Batched MIL training: padded bags, bag-return MSE, Adam, early stopping.

Holds :class:`TrainConfig`, :class:`TrainResult` and :func:`train_model`. The only supervision
is each bag's return (no per-step reward ever reaches the model). The loss is the MSE of
predicted against labelled returns in label-scaled units (Lunar Lander ÷100, Early et al. 2022,
appendix E.4). Early stopping watches the validation return MSE and restores the best epoch.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch

from spectator.models import MILRewardModel
from spectator.training.bags import Bags, length_bucketed_batches
from spectator.training.metrics import evaluate_bags
from spectator.training.relu_init import calibrate_encoder

__all__ = ["EpochLog", "TrainConfig", "TrainResult", "train_model"]


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings; recorded in every checkpoint's metadata."""

    lr: float = 1e-3
    batch_size: int = 64
    max_epochs: int = 250
    patience: int = 50
    weight_decay: float = 0.0
    # Cosine decay to lr * min_lr_ratio over max_epochs; 1.0 keeps lr constant.
    min_lr_ratio: float = 1.0
    grad_clip: float | None = 1.0
    # Start every encoder ReLU unit active on this fraction of training steps
    # (spectator.training.relu_init); None keeps torch's default initialisation.
    encoder_active: float | None = None
    # Independent starts per run (spectator.training.runs.train_run): each trains from its own
    # initialisation and the one with the lowest validation return MSE is kept.
    restarts: int = 1
    seed: int = 0
    threads: int = 1

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class EpochLog:
    epoch: int
    train_loss: float
    val_return_mse: float
    seconds: float


@dataclass
class TrainResult:
    best_epoch: int
    best_val_return_mse: float
    epochs_run: int
    seconds: float
    history: list[EpochLog] = field(default_factory=list)


def _lr_at(config: TrainConfig, epoch: int) -> float:
    if config.min_lr_ratio >= 1.0:
        return config.lr
    progress = min(epoch / max(config.max_epochs - 1, 1), 1.0)
    ratio = config.min_lr_ratio + (1 - config.min_lr_ratio) * 0.5 * (
        1 + math.cos(math.pi * progress)
    )
    return config.lr * ratio


def train_model(
    model: MILRewardModel,
    train: Bags,
    val: Bags,
    config: TrainConfig,
    *,
    on_epoch: Callable[[EpochLog, TrainResult], None] | None = None,
) -> TrainResult:
    """Trains ``model`` in place and leaves it holding the best validation epoch's weights.

    ``model`` must already carry the training split's normaliser and the task's label scale.
    """
    torch.manual_seed(config.seed)
    torch.set_num_threads(config.threads)
    rng = np.random.default_rng(config.seed)
    if config.encoder_active is not None:
        sample = train.valid_steps()
        pick = rng.choice(len(sample), size=min(len(sample), 50_000), replace=False)
        calibrate_encoder(model, torch.from_numpy(sample[np.sort(pick)]), config.encoder_active)
    optimiser = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    scale = model.config.label_scale
    result = TrainResult(best_epoch=-1, best_val_return_mse=math.inf, epochs_run=0, seconds=0.0)
    best_state = copy.deepcopy(model.state_dict())
    start = time.perf_counter()
    for epoch in range(config.max_epochs):
        t0 = time.perf_counter()
        for group in optimiser.param_groups:
            group["lr"] = _lr_at(config, epoch)
        model.train()
        total, count = 0.0, 0
        for index in length_bucketed_batches(train.lengths, config.batch_size, rng):
            x, lengths, y = train.batch(index)
            out = model(x, lengths)
            loss = torch.mean(((out.returns - y) / scale) ** 2)
            optimiser.zero_grad(set_to_none=True)
            loss.backward()  # type: ignore[no-untyped-call]
            if config.grad_clip is not None:
                torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
            optimiser.step()
            total += float(loss.detach()) * len(index)
            count += len(index)
        val_mse = evaluate_bags(model, val).return_mse
        log = EpochLog(epoch, total / max(count, 1), val_mse, time.perf_counter() - t0)
        result.history.append(log)
        result.epochs_run = epoch + 1
        if val_mse < result.best_val_return_mse:
            result.best_val_return_mse = val_mse
            result.best_epoch = epoch
            best_state = copy.deepcopy(model.state_dict())
        if on_epoch is not None:
            on_epoch(log, result)
        if not math.isfinite(log.train_loss) or epoch - result.best_epoch >= config.patience:
            break
    model.load_state_dict(best_state)
    model.eval()
    result.seconds = time.perf_counter() - start
    return result
