"""A gated retrain from preferences and ratings, for loops whose labeller gives no returns.

The existing retrain (:func:`spectator.training.task_retrain.retrain_user_task`) gates on a
return MSE, which a store of preferences or ratings cannot give. This one reads every label
kind of the task (:func:`spectator.training.label_runs.load_label_data`: the split by
``sha256(episode_id)``; a pair is a test pair when one of its episodes is a test episode),
trains afresh or fine-tunes the current version with the Bradley–Terry and ordinal losses
(:func:`spectator.training.mil_training.train_model` with the labels' forms), and gates on
the **order accuracy of the test split** (:data:`FORM_GATE_METRIC`): the fraction of the
test split's strict preferences, and of its pairs of episodes rated at different levels,
that the model's predicted returns order as the labels do. It is scale-free (a model trained
on preferences serves log-odds, not returns), higher is better, and the candidate is
published only if its accuracy is not below the current version's minus ``tolerance``
(absolute). Publishing is :func:`spectator.training.retrain_parts.publish_version`, with the
gate in the metadata, as every retrain.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from spectator.models import Checkpoint, MILRewardModel, build_model, fit_zscore
from spectator.training.bags import Bags
from spectator.training.label_forms import FormLabels, Preferences, pair_accuracy
from spectator.training.label_runs import (
    PAIR_SPLIT_RULE,
    SPLIT_RULE,
    LabelData,
    label_model_config,
    load_label_data,
)
from spectator.training.metrics import predict_bags
from spectator.training.mil_training import train_model
from spectator.training.retrain_parts import (
    RetrainSpec,
    latest_checkpoint,
    publish_version,
    retrain_config,
    task_and_arch,
)

__all__ = ["FORM_GATE_METRIC", "MAX_RATING_PAIRS", "order_accuracy", "retrain_from_forms"]

FORM_GATE_METRIC = "label_test_order_accuracy"
#: Pairs of differently rated test episodes scored at most (drawn with a fixed seed).
MAX_RATING_PAIRS = 20_000


def _test_pairs(labels: FormLabels) -> Preferences:
    """The test split's strict preferences and its pairs of differently rated episodes, as
    preferences over the split's bags (1: a above b)."""
    strict = labels.preferences.outcome != 0.5
    a = [labels.preferences.a[strict]]
    b = [labels.preferences.b[strict]]
    outcome = [labels.preferences.outcome[strict]]
    bag, level = labels.ratings.bag, labels.ratings.level
    if len(bag) > 1:
        i, j = np.triu_indices(len(bag), k=1)
        keep = level[i] != level[j]
        i, j = i[keep], j[keep]
        if len(i) > MAX_RATING_PAIRS:
            pick = np.random.default_rng(0).choice(len(i), MAX_RATING_PAIRS, replace=False)
            i, j = i[pick], j[pick]
        a.append(bag[i])
        b.append(bag[j])
        outcome.append((level[i] > level[j]).astype(np.float64))
    return Preferences.of(np.concatenate(a), np.concatenate(b), np.concatenate(outcome))


def order_accuracy(model: MILRewardModel, bags: Bags, labels: FormLabels) -> float | None:
    """The fraction of ``labels``' strict orderings (preferences, differently rated pairs)
    that ``model``'s predicted returns on ``bags`` agree with; ``None`` without any."""
    pairs = _test_pairs(labels)
    if not len(pairs):
        return None
    returns, _ = predict_bags(model, bags)
    return pair_accuracy(returns, pairs)


def _fresh(data: LabelData, arch: str, current: Checkpoint | None, seed: int) -> MILRewardModel:
    if current is not None:
        config = replace(current.model.config, normaliser=fit_zscore(data.train.valid_steps()))
    else:
        config = label_model_config(data.task, arch, data.train)  # type: ignore[arg-type]
    torch.manual_seed(seed)
    return build_model(config)


def retrain_from_forms(spec: RetrainSpec, *, echo: Callable[[str], None] = print) -> dict[str, Any]:
    """One gated retrain from the task's labels of every kind (module docstring).

    Returns:
        ``{"published", "version", "path", "gate", "metrics", "data"}``.

    Raises:
        LabelTrainingError: too few labels, or a split without any (wait for more).
        RetrainError: the name is not ``<task>-<arch>``, or publishing failed.
    """
    task, arch = task_and_arch(spec.model)
    current, versions = latest_checkpoint(spec.models_dir, spec.model)
    data = load_label_data(spec.labels, task, sources=spec.sources)
    if data.forms is None:
        raise ValueError(
            f"task {task!r} has return labels only: retrain it with the return gate "
            "(spectator retrain)"
        )
    afresh = spec.from_scratch or current is None
    config = spec.train or retrain_config(
        spec.model, from_scratch=afresh, labels=data.training_labels(), **spec.train_overrides
    )
    if afresh:
        candidate = _fresh(data, arch, current, config.seed)
    else:
        assert current is not None
        candidate = copy.deepcopy(current.model)
    echo(f"{spec.model}: {'training afresh' if afresh else 'fine-tuning'} on {data.describe()}")
    result = train_model(candidate, data.train, data.val, config, forms=data.forms)
    test_labels = data.forms.test
    scores: dict[str, float | None] = {
        "candidate": order_accuracy(candidate, data.test, test_labels)
    }
    if current is not None:
        scores["current"] = order_accuracy(current.model, data.test, test_labels)
    cand, cur = scores["candidate"], scores.get("current")
    if cand is None:
        from spectator.training.label_runs import LabelTrainingError

        raise LabelTrainingError(
            f"the test split of task {task!r} holds no strict preference nor two episodes "
            "rated differently: add labels"
        )
    threshold = None if cur is None else cur - spec.tolerance
    gate = {
        "metric": FORM_GATE_METRIC,
        "higher_is_better": True,
        "bags": len(data.test),
        "current_version": None if current is None else current.version,
        "current": cur,
        "candidate": cand,
        "tolerance": spec.tolerance,
        "threshold": threshold,
        "passed": threshold is None or cand >= threshold,
        "split": f"the labels' test split ({SPLIT_RULE}; pairs: {PAIR_SPLIT_RULE})",
    }
    record = {**data.record(), "label_forms": result.label_forms}
    out: dict[str, Any] = {
        "published": False,
        "version": None,
        "path": None,
        "gate": gate,
        "metrics": scores,
        "data": data.record(),
    }
    shown = "none" if cur is None else f"{cur:.4f}"
    echo(f"gate ({FORM_GATE_METRIC}): candidate {cand:.4f}, current {shown}")
    if not gate["passed"] or spec.dry_run:
        return out
    version = max(versions, default=0) + 1
    path: Path = publish_version(
        candidate,
        spec.models_dir,
        spec.model,
        version,
        task=task,
        training={
            **config.as_dict(),
            "from_scratch": afresh,
            "best_epoch": result.best_epoch,
            "epochs_run": result.epochs_run,
            "dataset": data.store,
            "split_seed": None,
            "data": data.record(),
            **({} if result.label_forms is None else {"label_forms": result.label_forms}),
        },
        seed=config.seed,
        metrics={FORM_GATE_METRIC: cand},
        extra={"gate": gate, "retrain": {"parent_version": gate["current_version"], **record}},
    )
    out.update(published=True, version=version, path=str(path))
    return out
