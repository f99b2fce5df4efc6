"""Training from a task's stored return labels: which task, which split, which model size.

Holds :func:`load_label_data` (→ :class:`LabelData`), :func:`find_task` (→ :class:`LabelTask`),
:func:`split_of`, :func:`split_labels`, :func:`model_sizes`, :func:`label_model_config`,
:func:`task_labels_to_bags`, :func:`labels_fingerprint`, :func:`discard_stale_run`,
:data:`MIN_LABELS`, :data:`SPLIT_RULE` and :class:`LabelTrainingError`.

**The labels** are :func:`spectator.labelstore.read_task_labels`: the task's labelled episodes
(``EPISODES`` with a ``RETURNS`` row) and the model-form labels of its models (``LABELS``,
``<task>-<arch>``), each ``episode_id`` once, every row checked against its digest.

**The split** is fixed by each label's ``episode_id`` alone (:func:`split_of`): the first 8
bytes of ``sha256(episode_id)`` read as a big-endian integer u in [0, 2⁶⁴) put it in the
training split when u < 0.8 · 2⁶⁴, in validation when u < 0.9 · 2⁶⁴, in the test split
otherwise (80/10/10 in expectation). Adding labels never moves an existing episode to another
split, so the test split only grows: a model trained today is never scored on an episode an
earlier model trained on, and ``spectator retrain`` gates a user task on that test split. Every
repeat of a run uses this one split (repeats differ by their seed only). Training needs at
least :data:`MIN_LABELS` labels and one in each split.

**The task** is a built-in one (``spectator.tasks``: its preset, normaliser and label scale,
as for its generated data), else a row of the store's ``TASKS`` table (``obs_dim``,
``obs_names``), else, where labels exist without a ``TASKS`` row, the labels' own D.

**The model of a user task** is sized from D (:func:`model_sizes`)::

    D <= 16        encoder 64-32-32,   head 32-16   (the nav2d preset's shape)
    16 < D <= 64   encoder 128-64-64,  head 64-32   (the lunar preset's widths)
    D > 64         encoder 256-128-64, head 64-32

with an LSTM hidden size of 2 (as every preset), no dropout (on the counting task of
``python -m benchmarks.label_recipe``, dropout 0.1 left the held-out return MSE 3 to 19 times
that without, at 300 to 3,000 labels), an identity output (rewards of either sign), z-score
normalisation fitted on the training split and label scale 1 (predictions in the labels' own
units). ``--preset toy|nav2d|lunar`` takes a preset's sizes
instead (and its output activation: lunar's LeakyReLU keeps rewards >= 0).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from sqlalchemy import Engine, inspect, select
from sqlalchemy.exc import SQLAlchemyError

from spectator.labelstore import (
    TASKS,
    CorruptLabelError,
    LabelDatabaseMissingError,
    TaskLabel,
    make_reader_engine,
    read_task_labels,
    redact_url,
)
from spectator.models import ModelConfig, fit_minmax, fit_zscore
from spectator.models.config import Architecture
from spectator.tasks.registry import TASK_NAMES
from spectator.tasks.registry import TASKS as BUILTIN_TASKS
from spectator.training.bags import Bags

__all__ = [
    "MIN_LABELS",
    "SPLIT_RULE",
    "LabelData",
    "LabelTask",
    "LabelTrainingError",
    "SplitName",
    "discard_stale_run",
    "find_task",
    "label_model_config",
    "labels_fingerprint",
    "load_label_data",
    "model_sizes",
    "split_labels",
    "split_of",
    "task_labels_to_bags",
]

#: The fewest labels a task trains from (and retrains from).
MIN_LABELS = 10
#: How the split is made, as recorded in metrics, checkpoints and retrain reports.
SPLIT_RULE = "sha256(episode_id) 80/10/10"
SplitName = Literal["train", "val", "test"]
_TRAIN_BELOW = int(0.8 * 2**64)
_VAL_BELOW = int(0.9 * 2**64)
_SPLIT_WORDS = {"train": "train", "val": "validation", "test": "test"}


class LabelTrainingError(RuntimeError):
    """Training from labels cannot start (the message, one line, says why and what to do)."""


def split_of(episode_id: str) -> SplitName:
    """The split of the label with ``episode_id``: a function of the id alone (module docstring)."""
    u = int.from_bytes(hashlib.sha256(episode_id.encode()).digest()[:8], "big")
    if u < _TRAIN_BELOW:
        return "train"
    return "val" if u < _VAL_BELOW else "test"


def split_labels(labels: Sequence[TaskLabel]) -> dict[SplitName, list[TaskLabel]]:
    """``labels`` by split (:func:`split_of`), each in the order given."""
    parts: dict[SplitName, list[TaskLabel]] = {"train": [], "val": [], "test": []}
    for label in labels:
        parts[split_of(label.episode_id)].append(label)
    return parts


@dataclass(frozen=True)
class LabelTask:
    """What training from labels needs of a task.

    Attributes:
        name: the task name.
        obs_dim, obs_names: D and one name per feature (``x0``, ``x1``… where none are stored).
        origin: ``built-in``, ``TASKS`` (a user task's row) or ``labels`` (no row: D from them).
        preset: a built-in task's preset, ``None`` for a user task (sized by :func:`model_sizes`).
        normaliser: ``zscore`` or (Lunar Lander) ``minmax``, fitted on the training split.
        label_scale: 1 but for Lunar Lander (100).
    """

    name: str
    obs_dim: int
    obs_names: tuple[str, ...]
    origin: Literal["built-in", "TASKS", "labels"]
    preset: str | None = None
    normaliser: str = "zscore"
    label_scale: float = 1.0

    @property
    def builtin(self) -> bool:
        return self.origin == "built-in"

    def describe(self) -> str:
        if self.builtin:
            return f"built-in task, D={self.obs_dim}"
        where = "defined in the store" if self.origin == "TASKS" else "no TASKS row: D from labels"
        return f"user task, D={self.obs_dim}, {where}"


def _names(obs_dim: int) -> tuple[str, ...]:
    return tuple(f"x{i}" for i in range(obs_dim))


def _stored_task(engine: Engine, name: str) -> LabelTask | None:
    """The ``TASKS`` row of ``name``, if the table and the row exist."""
    if not inspect(engine).has_table(TASKS.name):
        return None
    with engine.connect() as conn:
        row = conn.execute(select(TASKS).where(TASKS.c.name == name)).first()
    if row is None:
        return None
    obs_dim = int(row.obs_dim)
    names = _names(obs_dim)
    if row.obs_names:
        stored = json.loads(row.obs_names)
        if isinstance(stored, list) and len(stored) == obs_dim:
            names = tuple(str(n) for n in stored)
    return LabelTask(name, obs_dim, names, "TASKS")


def find_task(engine: Engine | None, name: str, labels: Sequence[TaskLabel] = ()) -> LabelTask:
    """The task ``name``: built-in, else its ``TASKS`` row in ``engine``'s store, else the D of
    its ``labels`` (module docstring).

    Raises:
        LabelTrainingError: none of the three.
    """
    if name in BUILTIN_TASKS:
        spec = BUILTIN_TASKS[name]
        return LabelTask(
            name,
            spec.obs_dim,
            tuple(spec.obs_names),
            "built-in",
            preset=spec.preset,
            normaliser=spec.normaliser,
            label_scale=spec.label_scale,
        )
    stored = None if engine is None else _stored_task(engine, name)
    if stored is not None:
        return stored
    if labels:
        obs_dim = int(labels[0].observations.shape[1])
        return LabelTask(name, obs_dim, _names(obs_dim), "labels")
    raise LabelTrainingError(
        f"unknown task {name!r}: it is not built-in ({', '.join(TASK_NAMES)}), not defined in "
        "the label store (POST /v1/tasks) and has no labels there"
    )


def model_sizes(obs_dim: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """(encoder widths, head widths) of a user task's model observing ``obs_dim`` features
    (the rule in the module docstring)."""
    if obs_dim <= 16:
        return (64, 32, 32), (32, 16)
    if obs_dim <= 64:
        return (128, 64, 64), (64, 32)
    return (256, 128, 64), (64, 32)


def _preset_name(encoder: tuple[int, ...], head: tuple[int, ...]) -> str:
    """What a rule-sized config records as its preset (informational once resolved)."""
    return "auto:" + "-".join(map(str, encoder)) + "/" + "-".join(map(str, head))


def label_model_config(
    task: LabelTask, arch: Architecture, train: Bags, preset: str | None = None
) -> ModelConfig:
    """The configuration of a model of ``task`` trained on ``train``: ``preset``'s sizes if
    given, else a built-in task's preset, else :func:`model_sizes`; the normaliser fitted on
    ``train``'s valid steps."""
    fit = fit_minmax if task.normaliser == "minmax" else fit_zscore
    normaliser = fit(train.valid_steps())
    chosen = preset or task.preset
    if chosen is not None:
        return ModelConfig.from_preset(
            arch,
            chosen,
            obs_dim=task.obs_dim,
            obs_names=task.obs_names,
            normaliser=normaliser,
            label_scale=task.label_scale,
        )
    encoder, head = model_sizes(task.obs_dim)
    return ModelConfig(
        arch=arch,
        preset=_preset_name(encoder, head),
        obs_dim=task.obs_dim,
        obs_names=task.obs_names,
        encoder=encoder,
        head=head,
        hidden_size=2,
        dropout=0.0,
        output_activation="identity",
        leaky_slope=0.0,
        normaliser=normaliser,
        label_scale=task.label_scale,
    )


def task_labels_to_bags(labels: Sequence[TaskLabel], obs_dim: int) -> Bags:
    """``labels`` as padded :class:`Bags` (no per-step rewards: they are unknown)."""
    if not labels:
        return Bags(
            np.zeros((0, 1, obs_dim), np.float32), np.zeros(0, np.int64), np.zeros(0, np.float32)
        )
    lengths = np.array([len(label.observations) for label in labels], np.int64)
    x = np.zeros((len(labels), int(lengths.max()), obs_dim), np.float32)  # N,T,D
    for i, label in enumerate(labels):
        x[i, : len(label.observations)] = label.observations
    returns = np.array([label.return_value for label in labels], np.float32)
    return Bags(x, lengths, returns)


def labels_fingerprint(labels: Sequence[TaskLabel]) -> str:
    """sha256 (hex) of a set of labels (ids, returns, observations), whatever their order: a
    run records it, so a run trained on other labels is not taken for a finished one."""
    h = hashlib.sha256(b"spectator-label-set-v1\0")
    for label in sorted(labels, key=lambda lab: lab.episode_id):
        x = np.ascontiguousarray(label.observations, dtype="<f4")
        h.update(label.episode_id.encode() + b"\0")
        h.update(np.float64(label.return_value).tobytes())
        h.update(np.array(x.shape, "<u4").tobytes() + hashlib.sha256(x.tobytes()).digest())
    return h.hexdigest()


@dataclass(frozen=True)
class LabelData:
    """A task's labels, split, as bags; what one training from labels uses."""

    task: LabelTask
    store: str  # the label store's URL, password redacted
    labels: list[TaskLabel]
    splits: dict[SplitName, list[TaskLabel]]
    train: Bags
    val: Bags
    test: Bags
    fingerprint: str

    def sizes(self) -> dict[str, int]:
        return {name: len(part) for name, part in self.splits.items()}

    def sources(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        for label in self.labels:
            counts[label.source] = counts.get(label.source, 0) + 1
        return dict(sorted(counts.items()))

    def record(self) -> dict[str, Any]:
        """What a run or a retrain records about its data."""
        return {
            "label_store": self.store,
            "labels": len(self.labels),
            "label_sources": self.sources(),
            "labels_fingerprint": self.fingerprint,
            "split": SPLIT_RULE,
            "bags": self.sizes(),
            "task_origin": self.task.origin,
        }

    def describe(self) -> str:
        sizes = self.sizes()
        return (
            f"{len(self.labels)} labels in {self.store}: {sizes['train']} train / "
            f"{sizes['val']} validation / {sizes['test']} test (by {SPLIT_RULE})"
        )


def _first_line(exc: BaseException) -> str:
    return str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__


def _read(url: str, task: str) -> tuple[list[TaskLabel], LabelTask]:
    try:
        engine = make_reader_engine(url)
    except LabelDatabaseMissingError:
        raise LabelTrainingError(
            f"no label database at {redact_url(url)}: the server creates it with the first "
            "label (SPECTATOR_LABEL_STORE), or pass --labels URL"
        ) from None
    try:
        labels = read_task_labels(engine, task)
        found = find_task(engine, task, labels)
    except CorruptLabelError as exc:
        raise LabelTrainingError(f"{redact_url(url)}: {exc}") from None
    except SQLAlchemyError as exc:
        raise LabelTrainingError(
            f"cannot read labels from {redact_url(url)}: {_first_line(exc)}"
        ) from None
    finally:
        engine.dispose()
    return labels, found


def load_label_data(url: str, task: str, *, sources: Sequence[str] = ()) -> LabelData:
    """Task ``task``'s labels in the store at ``url`` (only ``sources``, when given), split.

    Raises:
        LabelTrainingError: no database, an unknown task, no labels, labels of another D,
            fewer than :data:`MIN_LABELS`, or a split left empty.
    """
    labels, found = _read(url, task)
    store = redact_url(url)
    if sources:
        labels = [label for label in labels if label.source in set(sources)]
    if not labels:
        which = f" from {', '.join(sources)}" if sources else ""
        raise LabelTrainingError(
            f"no return labels{which} of task {task!r} in {store}: label episodes first "
            "(POST /v1/labels, or spectator labels import)"
        )
    wrong = [label for label in labels if label.observations.shape[1] != found.obs_dim]
    if wrong:
        raise LabelTrainingError(
            f"{len(wrong)} of the {len(labels)} labels of task {task!r} observe "
            f"{wrong[0].observations.shape[1]} features; the task observes {found.obs_dim}"
        )
    if len(labels) < MIN_LABELS:
        raise LabelTrainingError(
            f"{len(labels)} labels of task {task!r} in {store}; training needs at least "
            f"{MIN_LABELS} (split {SPLIT_RULE}): add labels first"
        )
    splits = split_labels(labels)
    empty = [_SPLIT_WORDS[name] for name, part in splits.items() if not part]
    if empty:
        shown = " / ".join(f"{len(part)} {_SPLIT_WORDS[name]}" for name, part in splits.items())
        raise LabelTrainingError(
            f"the {len(labels)} labels of task {task!r} split {shown} (by {SPLIT_RULE}); "
            f"the {' and '.join(empty)} split needs at least one: add labels"
        )
    return LabelData(
        task=found,
        store=store,
        labels=labels,
        splits=splits,
        train=task_labels_to_bags(splits["train"], found.obs_dim),
        val=task_labels_to_bags(splits["val"], found.obs_dim),
        test=task_labels_to_bags(splits["test"], found.obs_dim),
        fingerprint=labels_fingerprint(labels),
    )


def discard_stale_run(folder: Path, fingerprint: str) -> int | None:
    """Removes a run in ``folder`` that was trained on other labels, so it trains again, and
    returns how many labels it had; ``None`` when there was no run or it was trained on these
    labels (a finished run is then skipped as usual).

    Raises:
        LabelTrainingError: ``folder`` holds a run trained on a dataset file (never removed:
            train from labels into another ``--out``).
    """
    done = folder / "metrics.json"
    if not done.exists():
        return None
    data = json.loads(done.read_text()).get("data") or {}
    if "labels_fingerprint" not in data:
        raise LabelTrainingError(
            f"{folder} holds a run trained on a dataset file, not on labels: pass another "
            "--out for runs from labels"
        )
    if data["labels_fingerprint"] == fingerprint:
        return None
    for name in ("metrics.json", "model.safetensors", "history.json"):
        (folder / name).unlink(missing_ok=True)
    return int(data.get("labels", 0))
