"""What every retrain shares: its spec, errors, gate and report, the current version, publishing.

Holds :class:`RetrainSpec`, :class:`RetrainError`, :class:`Gate`, :class:`RetrainReport`,
:func:`retrain_config`, :func:`fine_tune_config`, :func:`latest_checkpoint`,
:func:`publish_version`, :func:`find_current`, :func:`task_and_arch`, :func:`labels_to_bags`
and :func:`concat_bags`, used by the retrain of a built-in task (:mod:`spectator.training.retrain`,
gated on its base data) and of a user task (:mod:`spectator.training.task_retrain`, gated on the
test split of its own labels).
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy.exc import SQLAlchemyError

from spectator.labelstore import (
    CorruptLabelError,
    LabelDatabaseMissingError,
    make_reader_engine,
    read_task_labels,
    redact_url,
)
from spectator.models import (
    Checkpoint,
    CheckpointError,
    MILRewardModel,
    load_checkpoint,
    read_checkpoint,
    save_checkpoint,
)
from spectator.models.config import ARCHITECTURES
from spectator.training.bags import Bags
from spectator.training.label_export import LabelSet, task_of
from spectator.training.mil_training import TrainConfig
from spectator.training.recipes import recipe_for

__all__ = [
    "BASE_TEST_SPLIT",
    "GATE_METRIC",
    "Gate",
    "RetrainError",
    "RetrainReport",
    "RetrainSpec",
    "concat_bags",
    "conclude",
    "find_current",
    "fine_tune_config",
    "judge",
    "labels_to_bags",
    "latest_checkpoint",
    "publish_version",
    "read_labels_of_task",
    "retrain_config",
    "task_and_arch",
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
            or the task's recipe with ``from_scratch``, for as many training bags as there are,
            with ``train_overrides`` applied).
        train_overrides: fields of the default ``train`` to override (non-``None`` ones).
        sources: only labels from these sources (all when empty).
        split_seed: the base split's seed (default: the current checkpoint's, else 0).
        label_split_seed: the seed of the labels' 80/10/10 split (a user task's labels split
            by a hash of their ``episode_id`` instead, and take none of the base options).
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
    train_overrides: dict[str, Any] = field(default_factory=dict)
    sources: tuple[str, ...] = ()
    split_seed: int | None = None
    label_split_seed: int = 0
    label_repeat: int = 1
    max_base_bags: int | None = None
    tolerance: float = 0.0
    dry_run: bool = False


#: What a built-in task's gate is computed on (:attr:`Gate.split`).
BASE_TEST_SPLIT = "base test bags"


@dataclass(frozen=True)
class Gate:
    """The publication rule and its numbers (stored as ``metadata["gate"]``); ``split`` says
    what the ``bags`` are: the base dataset's test split, or a user task's labels' test split."""

    metric: str
    bags: int
    current_version: int | None
    current: float | None
    candidate: float
    tolerance: float
    threshold: float | None
    passed: bool
    split: str = BASE_TEST_SPLIT

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def describe(self) -> str:
        verdict = "PASSED" if self.passed else "REFUSED"
        if self.current is None or self.threshold is None:
            return (
                f"gate ({self.metric}, {self.bags} {self.split}): no current version; "
                f"candidate {self.candidate:.6g}: {verdict}"
            )
        slack = f" × (1 + {self.tolerance:g}) = {self.threshold:.6g}" if self.tolerance else ""
        relation = "<=" if self.passed else ">"
        return (
            f"gate ({self.metric}, {self.bags} {self.split}): candidate {self.candidate:.6g} "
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


def fine_tune_config(task: str, *, labels: int | None = None, **overrides: Any) -> TrainConfig:
    """The task's recipe (for ``labels`` training labels of the most numerous kind, which a
    user task's batch size follows)
    made gentler for fine-tuning: a third of the learning rate, held constant, 30 epochs,
    patience 10 (the starting point is already a good model)."""
    base = recipe_for(task, labels=labels)
    tuned = replace(base, lr=base.lr / 3, max_epochs=30, patience=10, min_lr_ratio=1.0)
    return replace(tuned, **{k: v for k, v in overrides.items() if v is not None})


def retrain_config(
    model: str, *, from_scratch: bool = False, labels: int | None = None, **overrides: Any
) -> TrainConfig:
    """The optimisation settings of a retrain of ``model``: the task's recipe with
    ``from_scratch``, else :func:`fine_tune_config` (a user task's for ``labels`` training
    labels); any non-``None`` ``overrides`` applied.

    Raises:
        RetrainError: the task has no training recipe.
    """
    task = task_of(model)
    try:
        base = (
            recipe_for(task, labels=labels)
            if from_scratch
            else fine_tune_config(task, labels=labels)
        )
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


def publish_version(
    model: MILRewardModel, models_dir: Path, name: str, version: int, **meta: Any
) -> Path:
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


def task_and_arch(model: str) -> tuple[str, str]:
    task, arch = task_of(model), model.rpartition("-")[2]
    if arch not in ARCHITECTURES:
        raise RetrainError(f"{model!r}: the architecture must be one of {ARCHITECTURES}")
    if model.count("-") > 1:
        raise RetrainError(
            f"{model!r} is an ensemble: retraining one is not supported yet; retrain the runs of "
            f"its members (spectator train) and write it again (spectator models ensemble)"
        )
    return task, arch


def find_current(spec: RetrainSpec) -> tuple[Checkpoint | None, list[int]]:
    """The current checkpoint and every version; none is an error unless ``from_scratch``."""
    current, versions = latest_checkpoint(spec.models_dir, spec.model)
    if current is None and not spec.from_scratch:
        raise RetrainError(
            f"no checkpoint of {spec.model} under {spec.models_dir}: point --models at the "
            "served checkpoints, or pass --from-scratch to train a first version"
        )
    return current, versions


def read_labels_of_task(url: str, model: str, task: str, sources: Sequence[str] = ()) -> LabelSet:
    """The labels of ``task`` in the store at ``url``, of either form
    (:func:`spectator.labelstore.read_task_labels`), only ``sources`` when given, as a
    :class:`LabelSet` named ``model`` (model versions and times are not read: zero)."""
    try:
        engine = make_reader_engine(url)
    except LabelDatabaseMissingError:
        raise RetrainError(
            f"no label store at {redact_url(url)}: the server creates it with the first label "
            "(SPECTATOR_LABEL_STORE), or pass --labels URL"
        ) from None
    try:
        labels = read_task_labels(engine, task)
    except CorruptLabelError as exc:
        raise RetrainError(f"{redact_url(url)}: {exc}") from None
    except SQLAlchemyError as exc:
        first = str(exc).strip().splitlines()[0]
        raise RetrainError(f"cannot read labels from {redact_url(url)}: {first}") from None
    finally:
        engine.dispose()
    if sources:
        labels = [label for label in labels if label.source in set(sources)]
    n = len(labels)
    return LabelSet(
        model=model,
        observations=[label.observations for label in labels],
        returns=np.array([label.return_value for label in labels], np.float64),
        episode_ids=[label.episode_id for label in labels],
        sources=[label.source for label in labels],
        versions=np.zeros(n, np.int64),
        created_at=np.zeros(n, np.float64),
    )


def judge(
    metrics: dict[str, dict[str, float | None]],
    metric: str,
    current_version: int | None,
    bags: int,
    tolerance: float,
    split: str = BASE_TEST_SPLIT,
) -> Gate:
    """The gate: the candidate's ``metric`` against the current one's × (1 + tolerance)."""
    score = metrics["candidate"][metric]
    assert score is not None
    before = None if current_version is None else metrics["current"][metric]
    threshold = None if before is None else before * (1.0 + tolerance)
    return Gate(
        metric=metric,
        bags=bags,
        current_version=current_version,
        current=before,
        candidate=score,
        tolerance=tolerance,
        threshold=threshold,
        passed=threshold is None or score <= threshold,
        split=split,
    )


def conclude(
    report: RetrainReport,
    spec: RetrainSpec,
    echo: Callable[[str], None],
    publish: Callable[[], tuple[int, Path]],
) -> RetrainReport:
    """Prints the report's scores and gate, then publishes (``publish``) if the gate passed
    and this is no dry run; returns the report, its version and path filled in."""
    for line in report.score_lines():
        echo(line)
    if spec.dry_run:
        echo("dry run: nothing published")
    elif not report.gate.passed:
        echo(f"not published: {spec.model} stays at v{report.current_version}")
    else:
        report.version, report.path = publish()
        report.published = True
        echo(f"published {spec.model} v{report.version} → {report.path}")
    return report
