"""One training run end to end, and where its files go.

Holds :class:`RunSpec`, :func:`run_dir` and :func:`train_run`. A run is (task, architecture,
repeat): repeat ``k`` uses split seed ``k`` (80/10/10) and torch/numpy seed ``seed + k``,
so a rerun reproduces it. A recipe with ``restarts`` > 1 trains that many independent starts
per run (start j with seed ``seed + k + j ·`` :data:`RESTART_SEED_STRIDE`, on the same split)
and keeps the one with the lowest validation return MSE. Its directory holds
``model.safetensors`` (metrics in the metadata), ``metrics.json`` (written last,
atomically: a run is finished exactly when it exists, so reruns skip it) and
``history.json`` (loss per epoch).
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from models import (
    MILRewardModel,
    ModelConfig,
    build_model,
    fit_minmax,
    fit_zscore,
    save_checkpoint,
)
from models.config import Architecture
from tasks.registry import get_task
from training.bags import Bags
from training.datasets import code_revision, load_dataset, split_indices
from training.metrics import evaluate_bags
from training.mil_training import EpochLog, TrainConfig, TrainResult, train_model

__all__ = ["RunSpec", "dataset_bags", "permute_labels", "run_dir", "train_run", "write_json"]


@dataclass(frozen=True)
class RunSpec:
    task: str
    arch: Architecture
    repeat: int
    data: Path
    out: Path
    train: TrainConfig
    label_noise: float = 0.0


def run_dir(out: Path, task: str, arch: str, repeat: int, label_noise: float = 0.0) -> Path:
    leaf = f"r{repeat:02d}" if label_noise == 0 else f"noise{label_noise:g}/r{repeat:02d}"
    return out / task / arch / leaf


def permute_labels(returns: np.ndarray, fraction: float, rng: np.random.Generator) -> np.ndarray:
    """Label noise of the paper's §4.4: a ``fraction`` of the bags swap labels among themselves.

    The chosen bags' returns are shuffled (a derangement is not enforced, as in a random
    permutation); the rest keep theirs.
    """
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"label noise must be a fraction in [0, 1], got {fraction}")
    noisy = returns.copy()
    chosen = rng.choice(len(returns), size=round(fraction * len(returns)), replace=False)
    noisy[chosen] = returns[rng.permutation(chosen)]
    return noisy


def write_json(path: Path, data: Any) -> None:
    """Writes JSON atomically (temp file + rename), so a reader never sees half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(data, f, indent=2, sort_keys=True)
        f.write("\n")
    os.replace(tmp, path)


def dataset_bags(path: Path) -> tuple[Bags, dict[str, Any]]:
    """The dataset at ``path`` as :class:`Bags`, with its sidecar metadata."""
    ds = load_dataset(path)
    bags = Bags(
        np.asarray(ds.observations, np.float32),
        np.asarray(ds.lengths, np.int64),
        np.asarray(ds.returns, np.float32),
        np.asarray(ds.rewards, np.float32),
    )
    return bags, dict(ds.metadata)


def train_run(
    spec: RunSpec,
    *,
    bags: Bags | None = None,
    data_meta: dict[str, Any] | None = None,
    on_epoch: Callable[[EpochLog, TrainResult], None] | None = None,
) -> dict[str, Any]:
    """Trains, evaluates and saves one run; returns its metrics (read back if already done)."""
    folder = run_dir(spec.out, spec.task, spec.arch, spec.repeat, spec.label_noise)
    done = folder / "metrics.json"
    if done.exists():
        metrics: dict[str, Any] = json.loads(done.read_text())
        return metrics
    if bags is None:
        bags, data_meta = dataset_bags(spec.data)
    task = get_task(spec.task)
    train_idx, val_idx, test_idx = split_indices(len(bags), seed=spec.repeat)
    train, val, test = bags.subset(train_idx), bags.subset(val_idx), bags.subset(test_idx)
    if spec.label_noise > 0:
        # Training and validation labels are noisy (all a user would have); the test split
        # is scored against the oracle's true rewards and returns.
        noise_rng = np.random.default_rng([spec.repeat, 1_000_003])
        train = replace(train, returns=permute_labels(train.returns, spec.label_noise, noise_rng))
        val = replace(val, returns=permute_labels(val.returns, spec.label_noise, noise_rng))
    fit = fit_minmax if task.normaliser == "minmax" else fit_zscore
    config = ModelConfig.from_preset(
        spec.arch,
        task.preset,
        obs_dim=len(task.obs_names),
        obs_names=tuple(task.obs_names),
        normaliser=fit(train.valid_steps()),
        label_scale=task.label_scale,
    )
    seed = spec.train.seed + spec.repeat
    revision, dirty = code_revision()
    model, train_config, result, starts = _best_start(
        config, train, val, spec.train, seed, on_epoch
    )
    val_m, test_m = evaluate_bags(model, val), evaluate_bags(model, test)
    metrics = {
        "task": spec.task,
        "arch": spec.arch,
        "repeat": spec.repeat,
        "seed": train_config.seed,
        "split_seed": spec.repeat,
        "label_noise": spec.label_noise,
        "val_return_mse": val_m.return_mse,
        "val_reward_mse": val_m.reward_mse,
        "test_return_mse": test_m.return_mse,
        "test_reward_mse": test_m.reward_mse,
        "best_epoch": result.best_epoch,
        "epochs_run": result.epochs_run,
        "train_seconds": round(sum(start["seconds"] for start in starts), 2),
        "units": f"label-scaled (returns and rewards ÷ {task.label_scale:g})",
        "bags": {"train": len(train), "val": len(val), "test": len(test)},
        "code_revision": revision + ("+dirty" if dirty else ""),
    }
    if len(starts) > 1:
        metrics["starts"] = starts  # the kept one is the start whose seed is metrics' "seed"
    save_checkpoint(
        model,
        folder / "model.safetensors",
        task=spec.task,
        training={
            **train_config.as_dict(),
            "dataset": str(spec.data),
            "dataset_config": (data_meta or {}).get("config"),
            "split_seed": spec.repeat,
            "label_noise": spec.label_noise,
            "code_revision": metrics["code_revision"],
        },
        seed=train_config.seed,
        metrics={k: v for k, v in metrics.items() if k.endswith("_mse")},
    )
    write_json(
        folder / "history.json",
        [
            {"epoch": h.epoch, "train_loss": h.train_loss, "val_return_mse": h.val_return_mse}
            for h in result.history
        ],
    )
    write_json(done, metrics)
    return metrics


#: Start k > 0 of a run trains with seed ``seed + k * RESTART_SEED_STRIDE``, far from the
#: seeds of the other repeats (``seed + repeat``), so no two starts of a sweep share one.
RESTART_SEED_STRIDE = 100_003


def _best_start(
    config: ModelConfig,
    train: Bags,
    val: Bags,
    recipe: TrainConfig,
    seed: int,
    on_epoch: Callable[[EpochLog, TrainResult], None] | None,
) -> tuple[MILRewardModel, TrainConfig, TrainResult, list[dict[str, Any]]]:
    """Trains ``recipe.restarts`` models from independent initialisations and returns the
    one with the lowest validation return MSE (its config and result), with a record of
    every start. One start (the default) is the plain run with ``seed``."""
    best: tuple[MILRewardModel, TrainConfig, TrainResult] | None = None
    starts: list[dict[str, Any]] = []
    for k in range(max(recipe.restarts, 1)):
        start_seed = seed + k * RESTART_SEED_STRIDE
        torch.manual_seed(start_seed)
        model = build_model(config)
        start_config = TrainConfig(**{**recipe.as_dict(), "seed": start_seed})
        result = train_model(model, train, val, start_config, on_epoch=on_epoch)
        starts.append(
            {
                "seed": start_seed,
                "best_val_return_mse": result.best_val_return_mse,
                "best_epoch": result.best_epoch,
                "epochs_run": result.epochs_run,
                "seconds": round(result.seconds, 2),
            }
        )
        if best is None or result.best_val_return_mse < best[2].best_val_return_mse:
            best = (model, start_config, result)
    assert best is not None
    return (*best, starts)
