"""Retraining from stored labels, published only through a no-regression gate.

Holds :class:`RetrainSpec`, :func:`retrain` (→ :class:`RetrainReport` with its :class:`Gate`),
:func:`retrain_config`, :func:`fine_tune_config`, :func:`latest_checkpoint`,
:func:`labels_to_bags`, :func:`concat_bags` and :class:`RetrainError`.

One retrain of ``<task>-<arch>``:

1. the current checkpoint is the highest version of that name under the models directory
   (the layout the service serves, ``<dir>/<task>-<arch>/v<version>.safetensors``);
2. the base dataset (``data/<task>.npz`` by default) is split 80/10/10 with the current
   checkpoint's own split seed, so its test split is data that model never trained on; the labels
   (:func:`spectator.training.label_export.read_labels`) are split 80/10/10 with their own seed;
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
import json
import logging
import os
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from spectator.labelstore import redact_url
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
from spectator.training.label_export import LabelReadError, LabelSet, read_labels, task_of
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
    "retrain_config",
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
        train: optimisation settings (default :func:`retrain_config`: :func:`fine_tune_config`,
            or the task's recipe with ``from_scratch``).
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

    def write(self, path: Path) -> None:
        """Writes :meth:`as_dict` as JSON to ``path`` (its folder created if missing)."""
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.as_dict(), indent=2, sort_keys=True) + "\n")

    def score_lines(self) -> list[str]:
        """One line per scored model (the current version, the candidate), then the gate."""
        lines = []
        for who, scores in self.metrics.items():
            name = f"v{self.current_version}" if who == "current" else who
            shown = ", ".join(f"{k} {v:.6g}" for k, v in scores.items() if v is not None)
            lines.append(f"{name:>9}: {shown}")
        return [*lines, self.gate.describe()]


def fine_tune_config(task: str, **overrides: Any) -> TrainConfig:
    """The task's recipe made gentler for fine-tuning: a third of the learning rate, held
    constant, 30 epochs, patience 10 (the starting point is already a good model)."""
    base = recipe_for(task)
    tuned = replace(base, lr=base.lr / 3, max_epochs=30, patience=10, min_lr_ratio=1.0)
    return replace(tuned, **{k: v for k, v in overrides.items() if v is not None})


def retrain_config(model: str, *, from_scratch: bool = False, **overrides: Any) -> TrainConfig:
    """The optimisation settings of a retrain of ``model``: the task's recipe with
    ``from_scratch``, else :func:`fine_tune_config`; any non-``None`` ``overrides`` applied.

    Raises:
        RetrainError: the task has no training recipe.
    """
    task = model.rpartition("-")[0]
    try:
        base = recipe_for(task) if from_scratch else fine_tune_config(task)
    except KeyError as exc:
        raise RetrainError(str(exc.args[0])) from None
    return replace(base, **{k: v for k, v in overrides.items() if v is not None})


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


def _task_and_arch(model: str) -> tuple[str, str]:
    task, arch = task_of(model), model.rpartition("-")[2]
    if arch not in ARCHITECTURES:
        raise RetrainError(f"{model!r}: the architecture must be one of {ARCHITECTURES}")
    return task, arch


def _find_current(spec: RetrainSpec) -> tuple[Checkpoint | None, list[int]]:
    """The current checkpoint and every version; none is an error unless ``from_scratch``."""
    current, versions = latest_checkpoint(spec.models_dir, spec.model)
    if current is None and not spec.from_scratch:
        raise RetrainError(
            f"no checkpoint of {spec.model} under {spec.models_dir}: point --models at the "
            "served checkpoints, or pass --from-scratch to train a first version"
        )
    return current, versions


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


def _load_labels(spec: RetrainSpec, obs_dim: int) -> LabelSet:
    """The model's stored labels: at least 3 (train, validation, test), of ``obs_dim``."""
    try:
        labels = read_labels(spec.labels, spec.model, sources=spec.sources)
    except LabelReadError as exc:
        raise RetrainError(str(exc)) from None
    if len(labels) < 3:
        raise RetrainError(
            f"{len(labels)} labels for {spec.model} in the store (need at least 3 to hold out "
            "validation and test labels): submit labels with POST /v1/labels first"
        )
    if labels.obs_dim != obs_dim:
        raise RetrainError(
            f"the labels observe {labels.obs_dim} features; {spec.model} observes {obs_dim}"
        )
    return labels


def _gather_inputs(spec: RetrainSpec) -> _Inputs:
    task, arch = _task_and_arch(spec.model)
    task_spec = get_task(task)
    current, versions = _find_current(spec)
    base_path, base, base_meta = _load_base(spec, task)
    labels = _load_labels(spec, task_spec.obs_dim)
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


def _judge(
    metrics: dict[str, dict[str, float | None]],
    current_version: int | None,
    bags: int,
    tolerance: float,
) -> Gate:
    """The gate: the candidate's :data:`GATE_METRIC` against the current one's × (1 + tolerance)."""
    score = metrics["candidate"][GATE_METRIC]
    assert score is not None
    before = None if current_version is None else metrics["current"][GATE_METRIC]
    threshold = None if before is None else before * (1.0 + tolerance)
    return Gate(
        metric=GATE_METRIC,
        bags=bags,
        current_version=current_version,
        current=before,
        candidate=score,
        tolerance=tolerance,
        threshold=threshold,
        passed=threshold is None or score <= threshold,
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
    path = _publish(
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
    inputs = _gather_inputs(spec)
    splits = _split(spec, inputs)
    config = spec.train
    if config is None:
        config = retrain_config(spec.model, from_scratch=spec.from_scratch)
    metrics: dict[str, dict[str, float | None]] = {}
    if inputs.current is not None:
        metrics["current"] = _scores(inputs.current.model, splits.base_test, splits.label_test)
    candidate, what = _candidate(spec, inputs, splits.train, config)
    echo(_plan(spec, what, splits))
    result = train_model(candidate, splits.train, splits.val, config, on_epoch=on_epoch)
    metrics["candidate"] = _scores(candidate, splits.base_test, splits.label_test)
    gate = _judge(metrics, inputs.current_version, len(splits.base_test), spec.tolerance)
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
    for line in report.score_lines():
        echo(line)
    if spec.dry_run:
        echo("dry run: nothing published")
    elif not gate.passed:
        echo(f"not published: {spec.model} stays at v{inputs.current_version}")
    else:
        report.version, report.path = _publish_candidate(candidate, spec, inputs, config, report)
        report.published = True
        echo(f"published {spec.model} v{report.version} → {report.path}")
    return report
