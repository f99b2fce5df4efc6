"""Training from a task's stored labels: which task, which split, which model size.

Holds :func:`load_label_data` (→ :class:`LabelData`), :func:`find_task` (→ :class:`LabelTask`),
:func:`split_of`, :func:`split_labels`, :func:`model_sizes`, :func:`label_model_config`,
:func:`task_labels_to_bags`, :func:`labels_fingerprint`, :func:`discard_stale_run`,
:data:`MIN_LABELS`, :data:`SPLIT_RULE` and :class:`LabelTrainingError`.

**The labels** are :func:`spectator.labelstore.read_task_labels`: the task's labelled episodes
(``EPISODES`` with a ``RETURNS`` row) and the model-form labels of its models (``LABELS``,
``<task>-<arch>``), each ``episode_id`` once, every row checked against its digest.

**Preferences and ratings** (:func:`spectator.labelstore.read_task_preferences`,
:func:`~spectator.labelstore.read_task_ratings`, on the scale of
:func:`~spectator.labelstore.read_task_scale`) are read too (``kinds`` chooses which kinds),
with the observations of the episodes they refer to that have no return label
(:func:`~spectator.labelstore.read_task_episodes`): such an episode becomes a bag without a
return (``Bags.has_return`` false), which the return loss and the return MSE skip. They train
as :mod:`spectator.training.label_forms` says (Bradley–Terry, cumulative-link).

**The split** is fixed by each label's ``episode_id`` alone (:func:`split_of`): the first 8
bytes of ``sha256(episode_id)`` read as a big-endian integer u in [0, 2⁶⁴) put it in the
training split when u < 0.8 · 2⁶⁴, in validation when u < 0.9 · 2⁶⁴, in the test split
otherwise (80/10/10 in expectation). Adding labels never moves an existing episode to another
split, so the test split only grows: a model trained today is never scored on an episode an
earlier model trained on, and ``spectator retrain`` gates a user task on that test split. Every
repeat of a run uses this one split (repeats differ by their seed only). A rating follows its
episode. A preference (:func:`pair_split`, :data:`PAIR_SPLIT_RULE`) is used for training only
when both its episodes are in the training split, for validation when both are in training
or validation and at least one in validation, and for the test split otherwise (one of them
is a test episode), so a test episode never influences training, nor a validation episode the
gradient. A split's bags are its own labelled episodes (those with a return first, in the
order stored, then those with only ratings or pairs) and then the episodes of other splits
that its pairs compare (*borrowed*: no return there, so the return MSE of a split is over its
own episodes only). Training needs at least :data:`MIN_LABELS` labels of all kinds together
(a return, a preference and a rating count one each; a store with only preferences trains)
and one label of some kind in each split.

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
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from sqlalchemy import Engine, inspect, select
from sqlalchemy.exc import SQLAlchemyError

from spectator.labelstore import (
    DEFAULT_SCALE,
    TASKS,
    CorruptLabelError,
    LabelDatabaseMissingError,
    TaskLabel,
    TaskPreference,
    TaskRating,
    make_reader_engine,
    read_task_episodes,
    read_task_labels,
    read_task_preferences,
    read_task_ratings,
    read_task_scale,
    redact_url,
)
from spectator.models import ModelConfig, fit_minmax, fit_zscore
from spectator.models.config import Architecture
from spectator.tasks.registry import TASK_NAMES
from spectator.tasks.registry import TASKS as BUILTIN_TASKS
from spectator.training.bags import Bags
from spectator.training.label_forms import (
    OUTCOME_TARGETS,
    FormLabels,
    LabelForms,
    Preferences,
    Ratings,
)

__all__ = [
    "LABEL_KINDS",
    "MIN_LABELS",
    "PAIR_SPLIT_RULE",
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
    "pair_split",
    "split_labels",
    "split_of",
    "task_labels_to_bags",
]

#: The fewest labels a task trains from (and retrains from): of all kinds together.
MIN_LABELS = 10
#: How the split is made, as recorded in metrics, checkpoints and retrain reports.
SPLIT_RULE = "sha256(episode_id) 80/10/10"
#: How a preference's split follows its episodes' (:func:`pair_split`).
PAIR_SPLIT_RULE = "train if both train; val if both in train+val, one val; else test"
#: The label kinds a store holds, as ``load_label_data``'s ``kinds`` names them.
LABEL_KINDS: tuple[str, ...] = ("return", "preference", "rating")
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


def pair_split(a: str, b: str) -> SplitName:
    """The split of a preference between episodes ``a`` and ``b`` (module docstring)."""
    sides = {split_of(a), split_of(b)}
    if sides == {"train"}:
        return "train"
    return "val" if sides <= {"train", "val"} else "test"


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


def find_task(
    engine: Engine | None,
    name: str,
    labels: Sequence[TaskLabel] = (),
    episodes: Sequence[np.ndarray] = (),
) -> LabelTask:
    """The task ``name``: built-in, else its ``TASKS`` row in ``engine``'s store, else the D of
    its ``labels`` (or of its other labelled ``episodes``' observations; module docstring).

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
    if labels or episodes:
        first = labels[0].observations if labels else episodes[0]
        obs_dim = int(first.shape[1])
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


def forms_fingerprint(
    returns_fingerprint: str,
    preferences: Sequence[TaskPreference],
    ratings: Sequence[TaskRating],
    scale: Sequence[str],
    episodes: dict[str, np.ndarray],
) -> str:
    """sha256 (hex) of a label set with preferences or ratings: the returns' fingerprint, the
    pairs, the ratings, the scale and the observations of the episodes without a return, each
    in a fixed order (a label set of returns only keeps :func:`labels_fingerprint`)."""
    h = hashlib.sha256(b"spectator-label-forms-v1\0" + returns_fingerprint.encode() + b"\0")
    for p in sorted(preferences, key=lambda p: p.preference_id):
        h.update("\0".join((p.preference_id, p.a, p.b, p.preferred)).encode() + b"\1")
    for r in sorted(ratings, key=lambda r: (r.episode_id, r.rating, r.source)):
        h.update(f"{r.episode_id}\0{r.rating}".encode() + b"\2")
    h.update(json.dumps(list(scale)).encode() + b"\3")
    for episode_id in sorted(episodes):
        x = np.ascontiguousarray(episodes[episode_id], dtype="<f4")
        h.update(episode_id.encode() + b"\0")
        h.update(np.array(x.shape, "<u4").tobytes() + hashlib.sha256(x.tobytes()).digest())
    return h.hexdigest()


@dataclass(frozen=True)
class LabelData:
    """A task's labels, split, as bags; what one training from labels uses.

    ``labels`` and ``splits`` are the return labels; ``preferences`` and ``ratings`` the other
    kinds (``pair_splits``, ``rating_splits`` by split), ``forms`` them over the splits'
    bags (``None`` without either), ``scale`` the task's rating scale.
    """

    task: LabelTask
    store: str  # the label store's URL, password redacted
    labels: list[TaskLabel]
    splits: dict[SplitName, list[TaskLabel]]
    train: Bags
    val: Bags
    test: Bags
    fingerprint: str
    preferences: list[TaskPreference] = field(default_factory=list)
    ratings: list[TaskRating] = field(default_factory=list)
    pair_splits: dict[SplitName, list[TaskPreference]] = field(default_factory=dict)
    rating_splits: dict[SplitName, list[TaskRating]] = field(default_factory=dict)
    scale: tuple[str, ...] = DEFAULT_SCALE
    forms: LabelForms | None = None

    def sizes(self) -> dict[str, int]:
        """Bags per split (with label forms: the split's own episodes and those it borrows)."""
        return {"train": len(self.train), "val": len(self.val), "test": len(self.test)}

    def kinds(self) -> dict[str, int]:
        """Labels of each kind: ``{"return": n, "preference": n, "rating": n}``."""
        return {
            "return": len(self.labels),
            "preference": len(self.preferences),
            "rating": len(self.ratings),
        }

    def kind_splits(self) -> dict[str, dict[str, int]]:
        """Labels of each kind by split."""
        names: tuple[SplitName, ...] = ("train", "val", "test")
        return {
            "return": {n: len(self.splits.get(n, [])) for n in names},
            "preference": {n: len(self.pair_splits.get(n, [])) for n in names},
            "rating": {n: len(self.rating_splits.get(n, [])) for n in names},
        }

    def training_labels(self) -> int:
        """The training labels of the most numerous kind: what sizes a user task's batch
        (:func:`~spectator.training.recipes.label_batch_size`; with return labels alone, the
        training bags)."""
        if self.forms is None:
            return len(self.train)
        return max(split["train"] for split in self.kind_splits().values())

    def sources(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        every: list[TaskLabel | TaskPreference | TaskRating] = [
            *self.labels,
            *self.preferences,
            *self.ratings,
        ]
        for label in every:
            counts[label.source] = counts.get(label.source, 0) + 1
        return dict(sorted(counts.items()))

    def record(self) -> dict[str, Any]:
        """What a run or a retrain records about its data."""
        record: dict[str, Any] = {
            "label_store": self.store,
            "labels": sum(self.kinds().values()),
            "label_sources": self.sources(),
            "labels_fingerprint": self.fingerprint,
            "split": SPLIT_RULE,
            "bags": self.sizes(),
            "task_origin": self.task.origin,
        }
        if self.forms is not None:
            record["labels_by_kind"] = self.kinds()
            record["labels_by_split"] = self.kind_splits()
            record["pair_split"] = PAIR_SPLIT_RULE
            record["rating_scale"] = list(self.scale)
        return record

    def describe(self) -> str:
        sizes = self.sizes()
        if self.forms is None:
            return (
                f"{len(self.labels)} labels in {self.store}: {sizes['train']} train / "
                f"{sizes['val']} validation / {sizes['test']} test (by {SPLIT_RULE})"
            )
        kinds = self.kinds()
        return (
            f"{kinds['return']} returns, {kinds['preference']} preferences, "
            f"{kinds['rating']} ratings ({sum(kinds.values())} labels) in {self.store}: "
            f"bags {sizes['train']} train / {sizes['val']} validation / {sizes['test']} test "
            f"(by {SPLIT_RULE}; pairs: {PAIR_SPLIT_RULE})"
        )


def _first_line(exc: BaseException) -> str:
    return str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__


@dataclass(frozen=True)
class _Stored:
    """What the store holds of a task (before filtering by source)."""

    labels: list[TaskLabel]
    preferences: list[TaskPreference]
    ratings: list[TaskRating]
    scale: tuple[str, ...]
    episodes: dict[str, np.ndarray]  # observations of referenced episodes without a return
    task: LabelTask


def _read(url: str, task: str, kinds: Collection[str] = LABEL_KINDS) -> _Stored:
    try:
        engine = make_reader_engine(url)
    except LabelDatabaseMissingError:
        raise LabelTrainingError(
            f"no label database at {redact_url(url)}: the server creates it with the first "
            "label (SPECTATOR_LABEL_STORE), or pass --labels URL"
        ) from None
    try:
        labels = read_task_labels(engine, task) if "return" in kinds else []
        preferences = read_task_preferences(engine, task) if "preference" in kinds else []
        ratings = read_task_ratings(engine, task) if "rating" in kinds else []
        scale = read_task_scale(engine, task) if ratings else DEFAULT_SCALE
        have = {label.episode_id for label in labels}
        wanted = {e for p in preferences for e in (p.a, p.b)} | {r.episode_id for r in ratings}
        missing = sorted(wanted - have)
        episodes = read_task_episodes(engine, task, missing) if missing else {}
        found = find_task(engine, task, labels, list(episodes.values()))
    except CorruptLabelError as exc:
        raise LabelTrainingError(f"{redact_url(url)}: {exc}") from None
    except SQLAlchemyError as exc:
        raise LabelTrainingError(
            f"cannot read labels from {redact_url(url)}: {_first_line(exc)}"
        ) from None
    finally:
        engine.dispose()
    return _Stored(labels, preferences, ratings, tuple(scale), episodes, found)


def _split_bags(own: Sequence[TaskLabel], others: Sequence[np.ndarray], obs_dim: int) -> Bags:
    """A split's bags: its return-labelled episodes ``own``, then ``others`` (no return)."""
    if not others:
        return task_labels_to_bags(own, obs_dim)
    xs = [label.observations for label in own] + list(others)
    lengths = np.array([len(x) for x in xs], np.int64)
    padded = np.zeros((len(xs), int(lengths.max()), obs_dim), np.float32)  # N,T,D
    for i, x in enumerate(xs):
        padded[i, : len(x)] = x
    returns = np.full(len(xs), np.nan, np.float32)
    returns[: len(own)] = [label.return_value for label in own]
    has_return = np.zeros(len(xs), bool)
    has_return[: len(own)] = True
    return Bags(padded, lengths, returns, has_return=has_return)


def _assemble(
    stored: _Stored,
    labels: list[TaskLabel],
    preferences: list[TaskPreference],
    ratings: list[TaskRating],
) -> tuple[dict[SplitName, Bags], LabelForms | None, dict[str, Any]]:
    """Each split's bags and, with preferences or ratings, the forms over them."""
    obs_dim = stored.task.obs_dim
    splits = split_labels(labels)
    pair_parts: dict[SplitName, list[TaskPreference]] = {"train": [], "val": [], "test": []}
    for p in preferences:
        pair_parts[pair_split(p.a, p.b)].append(p)
    rating_parts: dict[SplitName, list[TaskRating]] = {"train": [], "val": [], "test": []}
    for r in ratings:
        rating_parts[split_of(r.episode_id)].append(r)
    observations = {label.episode_id: label.observations for label in labels}
    observations.update(stored.episodes)
    bags: dict[SplitName, Bags] = {}
    parts: dict[SplitName, FormLabels] = {}
    for name in ("train", "val", "test"):
        index = {label.episode_id: i for i, label in enumerate(splits[name])}
        own_extra: list[str] = []
        borrowed: list[str] = []
        referenced = [r.episode_id for r in rating_parts[name]]
        referenced += [e for p in pair_parts[name] for e in (p.a, p.b)]
        for episode_id in referenced:
            if episode_id in index or episode_id in own_extra or episode_id in borrowed:
                continue
            (own_extra if split_of(episode_id) == name else borrowed).append(episode_id)
        extra = own_extra + borrowed
        for i, episode_id in enumerate(extra, start=len(index)):
            index[episode_id] = i
        bags[name] = _split_bags(splits[name], [observations[e] for e in extra], obs_dim)
        pairs = pair_parts[name]
        parts[name] = FormLabels(
            Preferences.of(
                [index[p.a] for p in pairs],
                [index[p.b] for p in pairs],
                [OUTCOME_TARGETS[p.preferred] for p in pairs],
            ),
            Ratings.of(
                [index[r.episode_id] for r in rating_parts[name]],
                [r.rating for r in rating_parts[name]],
            ),
        )
    forms = None
    if preferences or ratings:
        forms = LabelForms(parts["train"], parts["val"], parts["test"], len(stored.scale))
    return bags, forms, {"splits": splits, "pairs": pair_parts, "ratings": rating_parts}


def load_label_data(
    url: str,
    task: str,
    *,
    sources: Sequence[str] = (),
    kinds: Collection[str] = LABEL_KINDS,
) -> LabelData:
    """Task ``task``'s labels in the store at ``url`` (only ``sources``, when given; only the
    ``kinds`` of :data:`LABEL_KINDS` given), split (module docstring).

    Raises:
        LabelTrainingError: no database, an unknown task, no labels, labels of another D, a
            preference or rating of an episode not stored, a rating off the task's scale,
            fewer than :data:`MIN_LABELS` labels of all kinds, or a split left without labels.
    """
    unknown = set(kinds) - set(LABEL_KINDS)
    if unknown:
        raise ValueError(f"unknown label kinds {sorted(unknown)}: choose from {LABEL_KINDS}")
    stored = _read(url, task, kinds)
    found, store = stored.task, redact_url(url)
    labels, preferences, ratings = stored.labels, stored.preferences, stored.ratings
    if sources:
        chosen = set(sources)
        labels = [label for label in labels if label.source in chosen]
        preferences = [p for p in preferences if p.source in chosen]
        ratings = [r for r in ratings if r.source in chosen]
    total = len(labels) + len(preferences) + len(ratings)
    if not total:
        which = f" from {', '.join(sources)}" if sources else ""
        raise LabelTrainingError(
            f"no return labels{which} of task {task!r} in {store}, nor preferences or "
            "ratings: label episodes first (POST /v1/labels, /v1/preferences or /v1/ratings, "
            "or spectator labels import)"
        )
    have = {label.episode_id for label in labels} | set(stored.episodes)
    for p in preferences:
        lost = next((e for e in (p.a, p.b) if e not in have), None)
        if lost is not None:
            raise LabelTrainingError(
                f"preference {p.preference_id!r} of task {task!r} compares episode {lost!r}, "
                f"which is not a stored episode of the task in {store}"
            )
    for r in ratings:
        if r.episode_id not in have:
            raise LabelTrainingError(
                f"a rating of task {task!r} rates episode {r.episode_id!r}, which is not a "
                f"stored episode of the task in {store}"
            )
        if not 0 <= r.rating < len(stored.scale):
            raise LabelTrainingError(
                f"episode {r.episode_id!r} is rated {r.rating}, off the task's scale "
                f"{list(stored.scale)} (levels 0..{len(stored.scale) - 1})"
            )
    observed = [label.observations for label in labels] + list(stored.episodes.values())
    wrong = [x for x in observed if x.shape[1] != found.obs_dim]
    if wrong:
        raise LabelTrainingError(
            f"{len(wrong)} of the {len(observed)} labels of task {task!r} observe "
            f"{wrong[0].shape[1]} features; the task observes {found.obs_dim}"
        )
    if total < MIN_LABELS:
        raise LabelTrainingError(
            f"{total} labels of task {task!r} in {store}; training needs at least "
            f"{MIN_LABELS} (returns, preferences and ratings together; split {SPLIT_RULE}): "
            "add labels first"
        )
    bags, forms, parts = _assemble(stored, labels, preferences, ratings)
    splits = parts["splits"]
    per_split = {
        name: len(splits[name]) + len(parts["pairs"][name]) + len(parts["ratings"][name])
        for name in ("train", "val", "test")
    }
    empty = [_SPLIT_WORDS[name] for name, n in per_split.items() if not n]
    if empty:
        shown = " / ".join(f"{n} {_SPLIT_WORDS[name]}" for name, n in per_split.items())
        rule = SPLIT_RULE if forms is None else f"{SPLIT_RULE}; pairs: {PAIR_SPLIT_RULE}"
        raise LabelTrainingError(
            f"the {total} labels of task {task!r} split {shown} (by {rule}); "
            f"the {' and '.join(empty)} split needs at least one: add labels"
        )
    fingerprint = labels_fingerprint(labels)
    if forms is not None:
        used = {e for p in preferences for e in (p.a, p.b)} | {r.episode_id for r in ratings}
        episodes = {e: x for e, x in stored.episodes.items() if e in used}
        fingerprint = forms_fingerprint(fingerprint, preferences, ratings, stored.scale, episodes)
    return LabelData(
        task=found,
        store=store,
        labels=labels,
        splits=splits,
        train=bags["train"],
        val=bags["val"],
        test=bags["test"],
        fingerprint=fingerprint,
        preferences=preferences,
        ratings=ratings,
        pair_splits=parts["pairs"],
        rating_splits=parts["ratings"],
        scale=stored.scale,
        forms=forms,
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
