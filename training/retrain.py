"""Retraining from stored labels, published only through a no-regression gate.

Holds :class:`RetrainSpec`, :func:`retrain` (→ :class:`RetrainReport` with its
:class:`Gate`), :func:`fine_tune_config`, :func:`latest_checkpoint`, :func:`labels_to_bags`,
:func:`concat_bags` and :class:`RetrainError`.

One retrain of ``<task>-<arch>``:

1. the current checkpoint is the highest version of that name under the models directory
   (the layout the service serves, ``<dir>/<task>-<arch>/v<version>.safetensors``);
2. the base dataset (``data/<task>.npz`` by default) is split 80/10/10 with the current
   checkpoint's own split seed, so its test split is data that model never trained on; the
   labels (``spectator.training.label_export.read_labels``) are split 80/10/10 with their own seed;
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
"""

from __future__ import annotations

import copy
import logging
import os
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from spectator.models import (
    Checkpoint,
    CheckpointError,
    MILRewardModel,
    ModelConfig,
    build_model,
    fit_minmax,
    fit_zscore,
    load_checkpoint,
    read_checkpoint,
    save_checkpoint,
)
from spectator.models.config import ARCHITECTURES
from spectator.tasks.registry import get_task
from spectator.training.bags import Bags
from spectator.training.datasets import split_indices
from spectator.training.label_export import (
    LabelReadError,
    LabelSet,
    read_labels,
    redact_url,
    task_of,
)
from spectator.training.metrics import evaluate_bags
from spectator.training.mil_training import EpochLog, TrainConfig, TrainResult, train_model
from spectator.training.recipes import recipe_for
from spectator.training.runs import dataset_bags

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
]

log = logging.getLogger(__name__)

GATE_METRIC = "base_test_return_mse"


class RetrainError(RuntimeError):
    """Retraining cannot start or publish (the message says what to do)."""


@dataclass(frozen=True)
class RetrainSpec:
    """What to retrain, from which labels and data, and how.

    Attributes:
        model: ``<task>-<arch>``.
        labels: the label store URL.
        models_dir: where the current versions are and the new one goes.
        base_dataset: the base data (default ``data/<task>.npz``).
        from_scratch: train a fresh model instead of fine-tuning the current one.
        train: optimisation settings (default :func:`fine_tune_config`, or the task's recipe
            with ``from_scratch``).
        sources: only labels from these sources (all when empty).
        split_seed: the base split's seed (default: the current checkpoint's, else 0).
        label_split_seed: the seed of the labels' 80/10/10 split.
        label_repeat: each training label appears this many times per epoch (weight).
        max_base_bags: at most this many base training bags (validation: an eighth of it),
            for quick runs; the base test split is always whole.
        tolerance: relative slack of the gate (0: not worse at all).
        dry_run: evaluate and report, never publish.
    """

    model: str
    labels: str
    models_dir: Path
    base_dataset: Path | None = None
    from_scratch: bool = False
    train: TrainConfig | None = None
    sources: tuple[str, ...] = ()
    split_seed: int | None = None
    label_split_seed: int = 0
    label_repeat: int = 1
    max_base_bags: int | None = None
    tolerance: float = 0.0
    dry_run: bool = False


@dataclass(frozen=True)
class Gate:
    """The publication rule and its numbers (stored as ``metadata["gate"]``)."""

    metric: str
    bags: int
    current_version: int | None
    current: float | None
    candidate: float
    tolerance: float
    threshold: float | None
    passed: bool

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def describe(self) -> str:
        verdict = "PASSED" if self.passed else "REFUSED"
        if self.current is None or self.threshold is None:
            return (
                f"gate ({self.metric}, {self.bags} base test bags): no current version; "
                f"candidate {self.candidate:.6g}: {verdict}"
            )
        slack = f" × (1 + {self.tolerance:g}) = {self.threshold:.6g}" if self.tolerance else ""
        relation = "<=" if self.passed else ">"
        return (
            f"gate ({self.metric}, {self.bags} base test bags): candidate {self.candidate:.6g} "
            f"{relation} current v{self.current_version} {self.current:.6g}{slack}: {verdict}"
        )


@dataclass
class RetrainReport:
    """What a retrain did; ``as_dict`` is what ``--report`` writes."""

    model: str
    gate: Gate
    published: bool
    version: int | None
    path: Path | None
    current_version: int | None
    metrics: dict[str, dict[str, float | None]]
    data: dict[str, Any]
    training: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["gate"] = self.gate.as_dict()
        out["path"] = None if self.path is None else str(self.path)
        return out


def fine_tune_config(task: str, **overrides: Any) -> TrainConfig:
    """The task's recipe made gentler for fine-tuning: a third of the learning rate, held
    constant, 30 epochs, patience 10 (the starting point is already a good model)."""
    base = recipe_for(task)
    tuned = replace(base, lr=base.lr / 3, max_epochs=30, patience=10, min_lr_ratio=1.0)
    return replace(tuned, **{k: v for k, v in overrides.items() if v is not None})


def _name_of(meta: dict[str, Any]) -> str:
    return f"{meta.get('task')}-{meta.get('model', {}).get('arch')}"


def latest_checkpoint(models_dir: Path, name: str) -> tuple[Checkpoint | None, list[int]]:
    """The highest version of ``name`` under ``models_dir`` and every version found.

    Names and versions come from each file's verified metadata, as the service reads them;
    hidden files are skipped and unreadable ones ignored.
    """
    found: dict[int, Path] = {}
    if models_dir.is_dir():
        for path in sorted(models_dir.rglob("*.safetensors")):
            if any(part.startswith(".") for part in path.relative_to(models_dir).parts):
                continue
            try:
                meta = read_checkpoint(path).metadata
            except (CheckpointError, OSError, ValueError) as exc:
                log.warning("skipping %s: %s", path, exc)
                continue
            if _name_of(meta) == name:
                found.setdefault(int(meta["version"]), path)
    if not found:
        return None, []
    return load_checkpoint(found[max(found)]), sorted(found)


def labels_to_bags(labels: LabelSet) -> Bags:
    """Labels as padded :class:`Bags` (no per-step rewards: they are unknown)."""
    lengths = np.array([len(x) for x in labels.observations], np.int64)
    T, D = int(lengths.max()), labels.obs_dim
    x = np.zeros((len(labels), T, D), np.float32)  # N,T,D
    for i, obs in enumerate(labels.observations):
        x[i, : len(obs)] = obs
    return Bags(x, lengths, labels.returns.astype(np.float32))


def concat_bags(parts: Sequence[Bags]) -> Bags:
    """Bags one after another, padded to the longest; rewards kept only if all have them."""
    parts = [p for p in parts if len(p)]
    T = max(p.observations.shape[1] for p in parts)
    D = parts[0].observations.shape[2]
    x = np.zeros((sum(len(p) for p in parts), T, D), np.float32)  # N,T,D
    rewards = None
    if all(p.rewards is not None for p in parts):
        rewards = np.zeros(x.shape[:2], np.float32)  # N,T
    at = 0
    for p in parts:
        n, t = len(p), p.observations.shape[1]
        x[at : at + n, :t] = p.observations
        if rewards is not None and p.rewards is not None:
            rewards[at : at + n, :t] = p.rewards
        at += n
    return Bags(
        x,
        np.concatenate([p.lengths for p in parts]),
        np.concatenate([p.returns for p in parts]),
        rewards,
    )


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


def _publish(model: MILRewardModel, models_dir: Path, name: str, version: int, **meta: Any) -> Path:
    folder = models_dir / name
    final = folder / f"v{version}.safetensors"
    # A hidden name: the service skips dot files, so it never sees a half-written version.
    tmp = folder / f".v{version}.{os.getpid()}.safetensors"
    save_checkpoint(model, tmp, version=version, **meta)
    try:
        load_checkpoint(tmp)  # what the service will do: never publish what it cannot load
    except CheckpointError as exc:
        tmp.unlink(missing_ok=True)
        raise RetrainError(f"the new checkpoint does not load back: {exc}") from None
    try:
        # link, not replace: a version that appeared meanwhile is never overwritten.
        os.link(tmp, final)
    except FileExistsError:
        raise RetrainError(
            f"{final} appeared while retraining (another retrain?); nothing was published: "
            "rerun to train against the new current version"
        ) from None
    finally:
        tmp.unlink(missing_ok=True)
    return final


def retrain(
    spec: RetrainSpec,
    *,
    on_epoch: Callable[[EpochLog, TrainResult], None] | None = None,
    echo: Callable[[str], None] = print,
) -> RetrainReport:
    """Runs one retrain (module docstring) and returns what it did; publishes if it passes."""
    task, arch = task_of(spec.model), spec.model.rpartition("-")[2]
    if arch not in ARCHITECTURES:
        raise RetrainError(f"{spec.model!r}: the architecture must be one of {ARCHITECTURES}")
    task_spec = get_task(task)
    current, versions = latest_checkpoint(spec.models_dir, spec.model)
    if current is None and not spec.from_scratch:
        raise RetrainError(
            f"no checkpoint of {spec.model} under {spec.models_dir}: point --models at the "
            "served checkpoints, or pass --from-scratch to train a first version"
        )
    current_version = None if current is None else current.version
    base_path = spec.base_dataset or Path("data") / f"{task}.npz"
    if not base_path.exists():
        raise RetrainError(
            f"no base dataset at {base_path}: create it with `spectator data generate {task}` "
            "or pass --base-dataset"
        )
    base, base_meta = dataset_bags(base_path)
    if base_meta.get("task") != task:
        raise RetrainError(f"{base_path} holds task {base_meta.get('task')!r}, not {task!r}")
    try:
        labels = read_labels(spec.labels, spec.model, sources=spec.sources)
    except LabelReadError as exc:
        raise RetrainError(str(exc)) from None
    if len(labels) < 3:
        raise RetrainError(
            f"{len(labels)} labels for {spec.model} in the store (need at least 3 to hold out "
            "validation and test labels): submit labels with POST /v1/labels first"
        )
    if labels.obs_dim != task_spec.obs_dim:
        raise RetrainError(
            f"the labels observe {labels.obs_dim} features; {spec.model} observes "
            f"{task_spec.obs_dim}"
        )

    split_seed = spec.split_seed
    if split_seed is None:
        trained = {} if current is None else current.metadata.get("training", {})
        split_seed = int(trained.get("split_seed", 0) or 0)
    b_train, b_val, b_test = split_indices(len(base), seed=split_seed)
    rng = np.random.default_rng([split_seed, 7])
    base_train = _subsample(base.subset(b_train), spec.max_base_bags, rng)
    val_limit = None if spec.max_base_bags is None else max(1, spec.max_base_bags // 8)
    base_val = _subsample(base.subset(b_val), val_limit, rng)
    base_test = base.subset(b_test)
    label_bags = labels_to_bags(labels)
    l_train, l_val, l_test = split_indices(len(label_bags), seed=spec.label_split_seed)
    label_train, label_val = label_bags.subset(l_train), label_bags.subset(l_val)
    label_test = label_bags.subset(l_test)
    train = concat_bags([base_train, *([label_train] * max(1, spec.label_repeat))])
    val = concat_bags([base_val, label_val])

    if spec.train is not None:
        config = spec.train
    elif spec.from_scratch:
        config = recipe_for(task)
    else:
        config = fine_tune_config(task)
    metrics: dict[str, dict[str, float | None]] = {}
    if current is not None:
        metrics["current"] = _scores(current.model, base_test, label_test)
    if spec.from_scratch or current is None:
        candidate = _fresh_model(task, arch, train, config.seed)
    else:
        candidate = copy.deepcopy(current.model)
    if spec.from_scratch or current is None:
        what = "training afresh" + ("" if current is None else f" (current: v{current.version})")
    else:
        what = f"fine-tuning v{current.version}"
    echo(
        f"{spec.model}: {what} on {len(base_train)} base + "
        f"{len(label_train)} label bags (× {max(1, spec.label_repeat)}), validating on "
        f"{len(val)}, testing on {len(base_test)} base + {len(label_test)} label bags"
    )
    result = train_model(candidate, train, val, config, on_epoch=on_epoch)
    metrics["candidate"] = _scores(candidate, base_test, label_test)

    score = metrics["candidate"][GATE_METRIC]
    assert score is not None
    before = None if current is None else metrics["current"][GATE_METRIC]
    threshold = None if before is None else before * (1.0 + spec.tolerance)
    gate = Gate(
        metric=GATE_METRIC,
        bags=len(base_test),
        current_version=current_version,
        current=before,
        candidate=score,
        tolerance=spec.tolerance,
        threshold=threshold,
        passed=threshold is None or score <= threshold,
    )
    data = {
        "base_dataset": str(base_path),
        "split_seed": split_seed,
        "label_split_seed": spec.label_split_seed,
        "label_store": redact_url(spec.labels),
        "labels": len(labels),
        "label_sources": labels.source_counts(),
        "bags": {
            "base_train": len(base_train),
            "base_val": len(base_val),
            "base_test": len(base_test),
            "label_train": len(label_train),
            "label_val": len(label_val),
            "label_test": len(label_test),
        },
    }
    training = {
        **config.as_dict(),
        "from_scratch": spec.from_scratch or current is None,
        "label_repeat": spec.label_repeat,
        "best_epoch": result.best_epoch,
        "epochs_run": result.epochs_run,
        "train_seconds": round(result.seconds, 2),
    }
    report = RetrainReport(
        spec.model, gate, False, None, None, current_version, metrics, data, training
    )
    for who, scores in metrics.items():
        shown = ", ".join(f"{k} {v:.6g}" for k, v in scores.items() if v is not None)
        echo(f"{'v' + str(current_version) if who == 'current' else who:>9}: {shown}")
    echo(gate.describe())
    if spec.dry_run:
        echo("dry run: nothing published")
        return report
    if not gate.passed:
        echo(f"not published: {spec.model} stays at v{current_version}")
        return report

    version = max(versions, default=0) + 1
    candidate_metrics = metrics["candidate"]
    report.path = _publish(
        candidate,
        spec.models_dir,
        spec.model,
        version,
        task=task,
        training={
            **training,
            "dataset": str(base_path),
            "dataset_config": base_meta.get("generator"),
            "split_seed": split_seed,
        },
        seed=config.seed,
        metrics={
            "test_return_mse": candidate_metrics["base_test_return_mse"],
            "test_reward_mse": candidate_metrics["base_test_reward_mse"],
            **candidate_metrics,
        },
        extra={
            "gate": gate.as_dict(),
            "retrain": {"parent_version": current_version, **data},
        },
    )
    report.published, report.version = True, version
    echo(f"published {spec.model} v{version} → {report.path}")
    return report
