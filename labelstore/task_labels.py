"""Reading a task's labels of every kind: returns, pairwise preferences, ordinal ratings.

A return label reaches the database in one of two forms: for a served model
(``POST /v1/labels {model, ...}``, a row of ``LABELS`` whose model is ``<task>-<arch>``), or
for a stored episode of a task (``EPISODES`` with its ``RETURNS`` row). Training from labels
wants both as one list: :func:`read_task_labels`. Each row is checked against its digest
(a row that does not match raises :class:`CorruptLabelError`: the database was edited or
damaged), and an ``episode_id`` in both forms counts once, as the episode's label.

Preferences and ratings refer to stored episodes by ``episode_id`` (``POST /v1/preferences``,
``POST /v1/ratings``): :func:`read_task_preferences` and :func:`read_task_ratings` read them
(in the order they were stored), :func:`read_task_scale` the task's rating scale (worst level
first; :data:`DEFAULT_SCALE` while none is stored) and :func:`read_task_episodes` the
observations of the task's stored episodes, each checked against its digest.

Tables an older database does not have yet read as empty.
"""

from __future__ import annotations

import json
from collections.abc import Collection
from dataclasses import dataclass
from typing import Any, Literal, cast

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import Connection, Engine, select

from spectator.labelstore.encoding import (
    content_digest,
    decode_observations,
    episode_digest,
    preference_digest,
)
from spectator.labelstore.tables import (
    EPISODES,
    LABELS,
    PREFERENCES,
    RATINGS,
    RETURNS,
    TASK_SCALES,
)

__all__ = [
    "DEFAULT_SCALE",
    "CorruptLabelError",
    "TaskLabel",
    "TaskPreference",
    "TaskRating",
    "model_task",
    "parse_scale",
    "read_task_episodes",
    "read_task_labels",
    "read_task_preferences",
    "read_task_ratings",
    "read_task_scale",
]

#: The rating scale of a task that has none stored: worst → best.
DEFAULT_SCALE: tuple[str, ...] = ("bad", "neutral", "good")

#: Episode ids per ``IN (…)`` query (SQLite allows 32766 parameters; PostgreSQL 65535).
_ID_CHUNK = 500


class CorruptLabelError(ValueError):
    """A stored row whose content does not match its digest."""


@dataclass(frozen=True)
class TaskLabel:
    """One return-labelled trajectory of a task."""

    episode_id: str
    observations: NDArray[np.float32]  # T,D
    return_value: float
    source: str


@dataclass(frozen=True)
class TaskPreference:
    """A pairwise preference between two stored episodes of a task (``a`` ≻ ``b`` when
    ``preferred`` is ``"a"``, ``b`` ≻ ``a`` when ``"b"``, neither for ``"tie"``)."""

    preference_id: str
    a: str  # episode_id of stored episode a
    b: str  # episode_id of stored episode b
    preferred: Literal["a", "b", "tie"]
    source: str


@dataclass(frozen=True)
class TaskRating:
    """An ordinal rating of a stored episode: an index into the task's scale, 0 = worst."""

    episode_id: str
    rating: int
    source: str


def model_task(model: str) -> str:
    """The task of a served model's name: ``key-csc`` → ``key``, and an ensemble's
    ``key-ens-csc`` → ``key`` (task names have no '-', so the task is the first part)."""
    return model.split("-", 1)[0]


def read_task_labels(engine: Engine, task: str) -> list[TaskLabel]:
    """Every return-labelled trajectory of ``task``, in the order they were stored.

    Labelled episodes first (``RETURNS`` joined to ``EPISODES``), then the model-form labels
    of the task's models whose ``episode_id`` is not an episode's. Tables an older database
    does not have yet read as empty.
    """
    labels: list[TaskLabel] = []
    with engine.connect() as conn:
        tables = set(engine.dialect.get_table_names(conn))
        if {EPISODES.name, RETURNS.name} <= tables:
            query = (
                select(EPISODES, RETURNS.c.return_value, RETURNS.c.source.label("label_source"))
                .join(RETURNS, RETURNS.c.episode_id == EPISODES.c.episode_id)
                .where(EPISODES.c.task == task)
                .order_by(RETURNS.c.id)
            )
            for row in conn.execute(query):
                x = decode_observations(row.observations, row.steps, row.obs_dim)
                if episode_digest(task, x) != row.digest:
                    raise CorruptLabelError(f"episode {row.episode_id!r} does not match its digest")
                labels.append(TaskLabel(row.episode_id, x, row.return_value, row.label_source))
        if LABELS.name in tables:
            seen = {label.episode_id for label in labels}
            query = select(LABELS).where(LABELS.c.model.like(f"{task}-%")).order_by(LABELS.c.id)
            for row in conn.execute(query):
                if model_task(row.model) != task or row.episode_id in seen:
                    continue
                x = decode_observations(row.observations, row.steps, row.obs_dim)
                if content_digest(row.model, row.source, row.return_value, x) != row.digest:
                    raise CorruptLabelError(f"label {row.episode_id!r} does not match its digest")
                labels.append(TaskLabel(row.episode_id, x, row.return_value, row.source))
    return labels


def _tables(conn: Connection) -> set[str]:
    return set(conn.dialect.get_table_names(conn))


def read_task_preferences(engine: Engine, task: str) -> list[TaskPreference]:
    """Every pairwise preference of ``task``, in the order they were stored; each checked
    against its digest (:class:`CorruptLabelError` for one that does not match)."""
    found: list[TaskPreference] = []
    with engine.connect() as conn:
        if PREFERENCES.name not in _tables(conn):
            return found
        query = select(PREFERENCES).where(PREFERENCES.c.task == task).order_by(PREFERENCES.c.id)
        for row in conn.execute(query):
            a, b, preferred = row.episode_a, row.episode_b, row.preferred
            digest = preference_digest(task, a, b, preferred, row.source)
            if preferred not in ("a", "b", "tie") or digest != row.digest:
                raise CorruptLabelError(
                    f"preference {row.preference_id!r} does not match its digest"
                )
            answer = cast(Literal["a", "b", "tie"], preferred)
            found.append(TaskPreference(row.preference_id, a, b, answer, row.source))
    return found


def read_task_ratings(engine: Engine, task: str) -> list[TaskRating]:
    """Every rating of ``task``'s episodes, in the order they were stored (one per episode);
    ``rating`` indexes :func:`read_task_scale`'s levels."""
    with engine.connect() as conn:
        if RATINGS.name not in _tables(conn):
            return []
        query = select(RATINGS).where(RATINGS.c.task == task).order_by(RATINGS.c.id)
        return [TaskRating(r.episode_id, int(r.rating), r.source) for r in conn.execute(query)]


def parse_scale(text: str) -> tuple[str, ...]:
    """A ``TASK_SCALES.scale`` value (a JSON list of level names) as a tuple."""
    levels = json.loads(text)
    if not isinstance(levels, list) or not all(isinstance(v, str) for v in levels):
        raise CorruptLabelError(f"a stored scale is not a JSON list of names: {text[:80]!r}")
    return tuple(levels)


def read_task_scale(engine: Engine, task: str) -> tuple[str, ...]:
    """``task``'s rating scale, worst level first: the stored one, else :data:`DEFAULT_SCALE`
    (a task's first rating stores the default, so the scale never changes under ratings)."""
    with engine.connect() as conn:
        if TASK_SCALES.name not in _tables(conn):
            return DEFAULT_SCALE
        text = conn.execute(
            select(TASK_SCALES.c.scale).where(TASK_SCALES.c.task == task)
        ).scalar_one_or_none()
    return DEFAULT_SCALE if text is None else parse_scale(text)


def read_task_episodes(
    engine: Engine, task: str, episode_ids: Collection[str] | None = None
) -> dict[str, NDArray[np.float32]]:
    """The observations (T, D) of ``task``'s stored episodes, by ``episode_id``, in the order
    they were stored: all of them, or only those of ``episode_ids`` (ids that are not a
    stored episode of ``task`` are left out: compare the keys). Each is checked against its
    digest (:class:`CorruptLabelError`). Labelled or not: labels are read on their own
    (:func:`read_task_labels`, :func:`read_task_preferences`, :func:`read_task_ratings`).
    """
    rows: list[Any] = []
    with engine.connect() as conn:
        if EPISODES.name not in _tables(conn):
            return {}
        query = select(
            EPISODES.c.id,
            EPISODES.c.episode_id,
            EPISODES.c.steps,
            EPISODES.c.obs_dim,
            EPISODES.c.observations,
            EPISODES.c.digest,
        ).where(EPISODES.c.task == task)
        if episode_ids is None:
            rows.extend(conn.execute(query.order_by(EPISODES.c.id)))
        else:
            wanted = sorted(set(episode_ids))
            for at in range(0, len(wanted), _ID_CHUNK):
                chunk = wanted[at : at + _ID_CHUNK]
                rows.extend(conn.execute(query.where(EPISODES.c.episode_id.in_(chunk))))
            rows.sort(key=lambda r: r.id)
    episodes: dict[str, NDArray[np.float32]] = {}
    for row in rows:
        x = decode_observations(bytes(row.observations), row.steps, row.obs_dim)
        if episode_digest(task, x) != row.digest:
            raise CorruptLabelError(f"episode {row.episode_id!r} does not match its digest")
        episodes[row.episode_id] = x
    return episodes
