"""Retraining a user task's model from its stored labels, gated on its labels' own test split.

Holds :func:`retrain_user_task` and :data:`LABEL_GATE_METRIC`. A user task (defined in the
label store, or known only from its labels) has no base dataset, so one retrain of
``<task>-<arch>`` is:

1. the current checkpoint is the highest version of that name under the models directory;
2. the task's return labels, of either form (:func:`spectator.training.label_runs.load_label_data`;
   its preferences and ratings are not read: the gate is a return MSE),
   split by a hash of each ``episode_id`` (the split of ``spectator train --labels``: an
   episode never changes split as labels grow, so the test split only grows and no version
   was trained on it);
3. a candidate is fine-tuned from the current weights (normaliser kept) or, with
   ``from_scratch``, trained afresh (the current version's sizes, or the sizing rule of
   :mod:`~spectator.training.label_runs` without one; normaliser fitted on the training split)
   on the training split, early-stopped on the validation split;
4. **the gate**: current and candidate are scored on the test split
   (:data:`LABEL_GATE_METRIC`); the candidate is published only if its return MSE there is not
   above the current one's (× (1 + ``tolerance``));
5. a candidate that passes becomes version max + 1, as for a built-in task.

The base options of a retrain (``base_dataset``, ``split_seed``, ``label_split_seed``,
``max_base_bags``) do not apply and are refused.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import torch

from spectator.models import Checkpoint, MILRewardModel, build_model, fit_zscore
from spectator.training.label_runs import (
    SPLIT_RULE,
    LabelData,
    LabelTrainingError,
    label_model_config,
    load_label_data,
)
from spectator.training.metrics import evaluate_bags
from spectator.training.mil_training import EpochLog, TrainResult, train_model
from spectator.training.retrain_parts import (
    RetrainError,
    RetrainReport,
    RetrainSpec,
    concat_bags,
    conclude,
    find_current,
    judge,
    publish_version,
    retrain_config,
    task_and_arch,
)

__all__ = ["LABEL_GATE_METRIC", "LABEL_TEST_SPLIT", "retrain_user_task"]

LABEL_GATE_METRIC = "label_test_return_mse"
#: What a user task's gate is computed on (:attr:`~spectator.training.retrain_parts.Gate.split`).
LABEL_TEST_SPLIT = f"bags of the labels' test split ({SPLIT_RULE})"


def _refuse_base_options(spec: RetrainSpec, task: str) -> None:
    given = [
        flag
        for flag, value in (
            ("--base-dataset", spec.base_dataset),
            ("--split-seed", spec.split_seed),
            ("--max-base-bags", spec.max_base_bags),
            ("--label-split-seed", spec.label_split_seed or None),
        )
        if value is not None
    ]
    if given:
        raise RetrainError(
            f"{', '.join(given)}: task {task!r} is not built-in, so it has no base data; its "
            f"labels split by {SPLIT_RULE}"
        )


def _fresh(data: LabelData, arch: str, current: Checkpoint | None, seed: int) -> MILRewardModel:
    """A new model: the current version's sizes (normaliser refitted), else the sizing rule."""
    if current is not None:
        config = replace(current.model.config, normaliser=fit_zscore(data.train.valid_steps()))
    else:
        config = label_model_config(data.task, arch, data.train)  # type: ignore[arg-type]
    torch.manual_seed(seed)
    return build_model(config)


def _scores(model: MILRewardModel, data: LabelData) -> dict[str, float | None]:
    return {
        "label_val_return_mse": evaluate_bags(model, data.val).return_mse,
        LABEL_GATE_METRIC: evaluate_bags(model, data.test).return_mse,
    }


def _inputs(spec: RetrainSpec) -> tuple[str, str, Checkpoint | None, list[int], LabelData]:
    task, arch = task_and_arch(spec.model)
    _refuse_base_options(spec, task)
    current, versions = find_current(spec)
    try:
        # The gate is a return MSE, so a retrain reads return labels only.
        data = load_label_data(spec.labels, task, sources=spec.sources, kinds=("return",))
    except LabelTrainingError as exc:
        raise RetrainError(str(exc)) from None
    if current is not None and current.model.config.obs_dim != data.task.obs_dim:
        raise RetrainError(
            f"{spec.model} v{current.version} observes {current.model.config.obs_dim} "
            f"features; task {task!r} observes {data.task.obs_dim}"
        )
    return task, arch, current, versions, data


def retrain_user_task(
    spec: RetrainSpec,
    *,
    on_epoch: Callable[[EpochLog, TrainResult], None] | None = None,
    echo: Callable[[str], None] = print,
) -> RetrainReport:
    """Runs one retrain of a user task's model (module docstring); publishes if it passes.

    Raises:
        RetrainError: it cannot start (no checkpoint, too few labels, a base option) or publish.
    """
    task, arch, current, versions, data = _inputs(spec)
    train = concat_bags([data.train] * max(1, spec.label_repeat))
    afresh = spec.from_scratch or current is None
    config = spec.train or retrain_config(
        spec.model, from_scratch=afresh, labels=data.training_labels(), **spec.train_overrides
    )
    metrics: dict[str, dict[str, float | None]] = {}
    if current is not None:
        metrics["current"] = _scores(current.model, data)
    if afresh:
        candidate = _fresh(data, arch, current, config.seed)
        what = "training afresh" + ("" if current is None else f" (current: v{current.version})")
    else:
        assert current is not None
        candidate, what = copy.deepcopy(current.model), f"fine-tuning v{current.version}"
    sizes = data.sizes()
    echo(
        f"{spec.model}: {what} on {sizes['train']} label bags (× {max(1, spec.label_repeat)}), "
        f"validating on {sizes['val']}, gating on the {sizes['test']} of the test split "
        f"({data.describe()})"
    )
    result = train_model(candidate, train, data.val, config, on_epoch=on_epoch)
    metrics["candidate"] = _scores(candidate, data)
    current_version = None if current is None else current.version
    gate = judge(
        metrics, LABEL_GATE_METRIC, current_version, len(data.test), spec.tolerance,
        LABEL_TEST_SPLIT,
    )  # fmt: skip
    record = {**data.record(), "label_repeat": spec.label_repeat}
    training = {
        **config.as_dict(),
        "from_scratch": afresh,
        "label_repeat": spec.label_repeat,
        "best_epoch": result.best_epoch,
        "epochs_run": result.epochs_run,
        "train_seconds": round(result.seconds, 2),
    }
    report = RetrainReport(
        spec.model, gate, False, None, None, current_version, metrics, record, training
    )

    def publish() -> tuple[int, Path]:
        version = max(versions, default=0) + 1
        scores = metrics["candidate"]
        extra: dict[str, Any] = {
            "gate": gate.as_dict(),
            "retrain": {"parent_version": current_version, **record},
        }
        path = publish_version(
            candidate,
            spec.models_dir,
            spec.model,
            version,
            task=task,
            training={**training, "dataset": data.store, "split_seed": None, "data": record},
            seed=config.seed,
            metrics={"test_return_mse": scores[LABEL_GATE_METRIC], **scores},
            extra=extra,
        )
        return version, path

    return conclude(report, spec, echo, publish)
