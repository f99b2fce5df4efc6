"""Retraining from stored labels, published only through a no-regression gate.

Holds :func:`retrain` (→ :class:`RetrainReport` with its :class:`Gate`) and re-exports what
every retrain shares (:mod:`spectator.training.retrain_parts`): :class:`RetrainSpec`,
:func:`retrain_config`, :func:`fine_tune_config`, :func:`latest_checkpoint`,
:func:`labels_to_bags`, :func:`concat_bags` and :class:`RetrainError`.

A **user task** (not built-in: defined in the label store, or known only from its labels) has
no base data: its retrain is :func:`spectator.training.task_retrain.retrain_user_task`, gated
on the test split of its own labels (by a hash of each ``episode_id``, so it stays put as
labels grow). One retrain of a **built-in task**'s ``<task>-<arch>``:

1. the current checkpoint is the highest version of that name under the models directory
   (the layout the service serves, ``<dir>/<task>-<arch>/v<version>.safetensors``);
2. the base dataset (``data/<task>.npz`` by default) is split 80/10/10 with the current
   checkpoint's own split seed, so its test split is data that model never trained on; the
   task's labels, of either form (:func:`spectator.labelstore.read_task_labels`: labels of its
   models and of its stored episodes), are split 80/10/10 with their own seed;
3. a candidate is fine-tuned from the current weights (its normaliser kept) or, with
   ``from_scratch``, trained afresh (normaliser fitted on the new training split), on base
   train + label train, early-stopped on base val + label val (:func:`train_model`);
4. **the gate**: current and candidate are scored on the base test split; the candidate is
   published only if its return MSE there is not above the current one's
   (× (1 + ``tolerance``), 0 by default). Both also report reward MSE on the base test split
   and return MSE on the held-out labels;
5. a candidate that passes becomes version max + 1, written atomically beside the others,
   never over an existing file; the gate and its numbers go into its metadata
   (``metadata["gate"]``, ``metadata["retrain"]``). The service finds it at its next poll
   (or ``POST /v1/admin/reload``): new sessions get it, running ones finish on theirs.

Everything that stops a retrain raises :class:`RetrainError` (or ``ValueError`` for a name
that is not ``<task>-<arch>``) with a message that says what to do; a refusal by the gate is
not an error, it is the report's ``gate.passed``.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from spectator.labelstore import redact_url
from spectator.models import (
    Checkpoint,
    MILRewardModel,
    ModelConfig,
    build_model,
    fit_minmax,
    fit_zscore,
)
from spectator.tasks.registry import TASKS, get_task
from spectator.training.bags import Bags
from spectator.training.datasets import split_indices
from spectator.training.label_export import LabelSet
from spectator.training.metrics import evaluate_bags
from spectator.training.mil_training import EpochLog, TrainConfig, TrainResult, train_model
from spectator.training.retrain_parts import (
    GATE_METRIC,
    Gate,
    RetrainError,
    RetrainReport,
    RetrainSpec,
    concat_bags,
    conclude,
    find_current,
    fine_tune_config,
    judge,
    labels_to_bags,
    latest_checkpoint,
    publish_version,
    read_labels_of_task,
    retrain_config,
    task_and_arch,
)
from spectator.training.runs import dataset_bags
from spectator.training.task_retrain import retrain_user_task

__all__ = [
    "Gate",
    "RetrainError",
    "RetrainReport",
    "RetrainSpec",
    "concat_bags",
    "fine_tune_config",
    "labels_to_bags",
    "latest_checkpoint",
    "retrain",
    "retrain_config",
]

_publish = publish_version  # the name the tests know


def _scores(model: MILRewardModel, base_test: Bags, label_test: Bags) -> dict[str, float | None]:
    base = evaluate_bags(model, base_test)
    labels = evaluate_bags(model, label_test)
    return {
        "base_test_return_mse": base.return_mse,
        "base_test_reward_mse": base.reward_mse,
        "label_test_return_mse": labels.return_mse,
    }


def _subsample(bags: Bags, limit: int | None, rng: np.random.Generator) -> Bags:
    if limit is None or len(bags) <= limit:
        return bags
    return bags.subset(np.sort(rng.choice(len(bags), size=limit, replace=False)))


def _fresh_model(task: str, arch: str, train: Bags, seed: int) -> MILRewardModel:
    spec = get_task(task)
    fit = fit_minmax if spec.normaliser == "minmax" else fit_zscore
    config = ModelConfig.from_preset(
        arch,  # type: ignore[arg-type]
        spec.preset,
        obs_dim=spec.obs_dim,
        obs_names=spec.obs_names,
        normaliser=fit(train.valid_steps()),
        label_scale=spec.label_scale,
    )
    torch.manual_seed(seed)
    return build_model(config)


@dataclass(frozen=True)
class _Inputs:
    """What one retrain starts from: the model, its current version, the base data, the labels."""

    task: str
    arch: str
    current: Checkpoint | None
    versions: list[int]
    base_path: Path
    base: Bags
    base_meta: dict[str, Any]
    labels: LabelSet

    @property
    def current_version(self) -> int | None:
        return None if self.current is None else self.current.version


@dataclass(frozen=True)
class _Splits:
    """The base and label splits of one retrain, and the training and validation bags."""

    seed: int  # the base split's
    base_train: Bags
    base_val: Bags
    base_test: Bags
    label_train: Bags
    label_val: Bags
    label_test: Bags
    train: Bags  # base train + label train × label_repeat
    val: Bags  # base val + label val

    def sizes(self) -> dict[str, int]:
        return {
            "base_train": len(self.base_train),
            "base_val": len(self.base_val),
            "base_test": len(self.base_test),
            "label_train": len(self.label_train),
            "label_val": len(self.label_val),
            "label_test": len(self.label_test),
        }


def _load_base(spec: RetrainSpec, task: str) -> tuple[Path, Bags, dict[str, Any]]:
    """The base dataset's path, bags and metadata; it must exist and hold ``task``."""
    base_path = spec.base_dataset or Path("data") / f"{task}.npz"
    if not base_path.exists():
        raise RetrainError(
            f"no base dataset at {base_path}: create it with `spectator data generate {task}` "
            "or pass --base-dataset"
        )
    base, base_meta = dataset_bags(base_path)
    if base_meta.get("task") != task:
        raise RetrainError(f"{base_path} holds task {base_meta.get('task')!r}, not {task!r}")
    return base_path, base, base_meta


def _load_labels(spec: RetrainSpec, task: str, obs_dim: int) -> LabelSet:
    """The task's stored labels, of either form: at least 3 (train, validation, test), of
    ``obs_dim``."""
    labels = read_labels_of_task(spec.labels, spec.model, task, spec.sources)
    if len(labels) < 3:
        raise RetrainError(
            f"{len(labels)} labels of task {task!r} in the store (need at least 3 to hold out "
            "validation and test labels): submit labels with POST /v1/labels first"
        )
    if labels.obs_dim != obs_dim:
        raise RetrainError(
            f"the labels observe {labels.obs_dim} features; {spec.model} observes {obs_dim}"
        )
    return labels


def _gather_inputs(spec: RetrainSpec) -> _Inputs:
    task, arch = task_and_arch(spec.model)
    task_spec = get_task(task)
    current, versions = find_current(spec)
    base_path, base, base_meta = _load_base(spec, task)
    labels = _load_labels(spec, task, task_spec.obs_dim)
    return _Inputs(task, arch, current, versions, base_path, base, base_meta, labels)


def _base_split_seed(spec: RetrainSpec, current: Checkpoint | None) -> int:
    """``spec.split_seed``, else the current checkpoint's, else 0."""
    if spec.split_seed is not None:
        return spec.split_seed
    trained = {} if current is None else current.metadata.get("training", {})
    return int(trained.get("split_seed", 0) or 0)


def _split(spec: RetrainSpec, inputs: _Inputs) -> _Splits:
    """80/10/10 of the base data (``max_base_bags`` applied) and of the labels."""
    seed = _base_split_seed(spec, inputs.current)
    b_train, b_val, b_test = split_indices(len(inputs.base), seed=seed)
    rng = np.random.default_rng([seed, 7])
    base_train = _subsample(inputs.base.subset(b_train), spec.max_base_bags, rng)
    val_limit = None if spec.max_base_bags is None else max(1, spec.max_base_bags // 8)
    base_val = _subsample(inputs.base.subset(b_val), val_limit, rng)
    label_bags = labels_to_bags(inputs.labels)
    l_train, l_val, l_test = split_indices(len(label_bags), seed=spec.label_split_seed)
    label_train, label_val = label_bags.subset(l_train), label_bags.subset(l_val)
    return _Splits(
        seed=seed,
        base_train=base_train,
        base_val=base_val,
        base_test=inputs.base.subset(b_test),
        label_train=label_train,
        label_val=label_val,
        label_test=label_bags.subset(l_test),
        train=concat_bags([base_train, *([label_train] * max(1, spec.label_repeat))]),
        val=concat_bags([base_val, label_val]),
    )


def _candidate(
    spec: RetrainSpec, inputs: _Inputs, train: Bags, config: TrainConfig
) -> tuple[MILRewardModel, str]:
    """The model to train, and what is done with it (fine-tuning v3, training afresh)."""
    current = inputs.current
    if spec.from_scratch or current is None:
        what = "training afresh" + ("" if current is None else f" (current: v{current.version})")
        return _fresh_model(inputs.task, inputs.arch, train, config.seed), what
    return copy.deepcopy(current.model), f"fine-tuning v{current.version}"


def _plan(spec: RetrainSpec, what: str, splits: _Splits) -> str:
    return (
        f"{spec.model}: {what} on {len(splits.base_train)} base + "
        f"{len(splits.label_train)} label bags (× {max(1, spec.label_repeat)}), validating on "
        f"{len(splits.val)}, testing on {len(splits.base_test)} base + "
        f"{len(splits.label_test)} label bags"
    )


def _data_record(spec: RetrainSpec, inputs: _Inputs, splits: _Splits) -> dict[str, Any]:
    """Which data the retrain used (the report's ``data``, ``metadata["retrain"]``)."""
    return {
        "base_dataset": str(inputs.base_path),
        "split_seed": splits.seed,
        "label_split_seed": spec.label_split_seed,
        "label_store": redact_url(spec.labels),
        "labels": len(inputs.labels),
        "label_sources": inputs.labels.source_counts(),
        "bags": splits.sizes(),
    }


def _training_record(
    spec: RetrainSpec, inputs: _Inputs, config: TrainConfig, result: TrainResult
) -> dict[str, Any]:
    """How the candidate was trained (the report's ``training``)."""
    return {
        **config.as_dict(),
        "from_scratch": spec.from_scratch or inputs.current is None,
        "label_repeat": spec.label_repeat,
        "best_epoch": result.best_epoch,
        "epochs_run": result.epochs_run,
        "train_seconds": round(result.seconds, 2),
    }


def _publish_candidate(
    candidate: MILRewardModel,
    spec: RetrainSpec,
    inputs: _Inputs,
    config: TrainConfig,
    report: RetrainReport,
) -> tuple[int, Path]:
    """Writes the candidate as the next version, with the report's numbers in its metadata."""
    version = max(inputs.versions, default=0) + 1
    scores = report.metrics["candidate"]
    path = publish_version(
        candidate,
        spec.models_dir,
        spec.model,
        version,
        task=inputs.task,
        training={
            **report.training,
            "dataset": str(inputs.base_path),
            "dataset_config": inputs.base_meta.get("generator"),
            "split_seed": report.data["split_seed"],
        },
        seed=config.seed,
        metrics={
            "test_return_mse": scores["base_test_return_mse"],
            "test_reward_mse": scores["base_test_reward_mse"],
            **scores,
        },
        extra={
            "gate": report.gate.as_dict(),
            "retrain": {"parent_version": inputs.current_version, **report.data},
        },
    )
    return version, path


def retrain(
    spec: RetrainSpec,
    *,
    on_epoch: Callable[[EpochLog, TrainResult], None] | None = None,
    echo: Callable[[str], None] = print,
) -> RetrainReport:
    """Runs one retrain (module docstring) and returns what it did; publishes if it passes.

    Raises:
        RetrainError: it cannot start (no checkpoint, base dataset or labels) or publish.
        ValueError: ``spec.model`` is not ``<task>-<arch>``.
    """
    task, _ = task_and_arch(spec.model)
    if task not in TASKS:
        return retrain_user_task(spec, on_epoch=on_epoch, echo=echo)
    inputs = _gather_inputs(spec)
    splits = _split(spec, inputs)
    config = spec.train
    if config is None:
        config = retrain_config(spec.model, from_scratch=spec.from_scratch, **spec.train_overrides)
    metrics: dict[str, dict[str, float | None]] = {}
    if inputs.current is not None:
        metrics["current"] = _scores(inputs.current.model, splits.base_test, splits.label_test)
    candidate, what = _candidate(spec, inputs, splits.train, config)
    echo(_plan(spec, what, splits))
    result = train_model(candidate, splits.train, splits.val, config, on_epoch=on_epoch)
    metrics["candidate"] = _scores(candidate, splits.base_test, splits.label_test)
    gate = judge(
        metrics, GATE_METRIC, inputs.current_version, len(splits.base_test), spec.tolerance
    )
    report = RetrainReport(
        spec.model,
        gate,
        False,
        None,
        None,
        inputs.current_version,
        metrics,
        _data_record(spec, inputs, splits),
        _training_record(spec, inputs, config, result),
    )
    return conclude(
        report, spec, echo, lambda: _publish_candidate(candidate, spec, inputs, config, report)
    )
