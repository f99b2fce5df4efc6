"""Preferences, ratings and rating scales of stored episodes: :class:`FeedbackStore`
(``PREFERENCES``, ``RATINGS``, ``TASK_SCALES``).

Both kinds refer to stored episodes (``EPISODES``) of one task, by ``episode_id``; an item can
bring an episode along instead (inline observations, :class:`EpisodeRef` with ``new``), which
is stored with it under an id derived from its digest, so a retry stores it once. Writes come
as a list of items (:data:`FeedbackWrite`) and are done in **one transaction**, like
:meth:`~spectator.service.labels.episode_store.EpisodeStore.write`: each item is checked
before anything of it is written, so an item that fails (its error is its answer, not
raised) leaves nothing of itself, and the others are stored.

- A **preference** is idempotent by its ``preference_id``: the same id with the same digest
  (task, a, b, preferred, source) is a repeat, with another a :class:`PreferenceConflictError`.
- A **rating** is one per episode, as a return is: the same index and source again is a
  repeat, another a :class:`RatingConflictError`. It is checked against the task's scale
  inside the transaction; a task's first rating stores the default scale
  (:data:`~spectator.labelstore.DEFAULT_SCALE`) when none is set, so the indices stored keep
  their meaning: a scale never changes.
- A **scale** is set once (:meth:`FeedbackStore.set_scale`): the same levels again are a
  repeat, others a :class:`ScaleConflictError`.

Exceptions (answers of items, or raised by ``set_scale``):

    LabelStoreError
     ├── EpisodeMissingError          (episode_store) a referenced episode is not stored
     ├── EpisodeConflictError         (episode_store) an inline episode's id holds others
     ├── EpisodeTaskError             a referenced episode belongs to another task
     ├── PreferenceConflictError      the preference_id is stored with other content
     ├── RatingConflictError          the episode is rated already, otherwise
     ├── RatingScaleError             the rating is not a level of the task's scale
     └── ScaleConflictError           the task's scale is set to other levels
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy import Connection, func, select
from sqlalchemy.exc import SQLAlchemyError

from spectator.labelstore import (
    DEFAULT_SCALE,
    EPISODES,
    PREFERENCES,
    RATINGS,
    TASK_SCALES,
    parse_scale,
    preference_digest,
)
from spectator.service.labels.episode_store import (
    EpisodeConflictError,
    EpisodeMissingError,
    NewEpisode,
    StoredEpisode,
    episode_values,
    find_episode,
    new_stored_episode,
)
from spectator.service.labels.label_store import (
    LabelStore,
    LabelStoreError,
    LabelStoreUnavailableError,
)
from spectator.service.labels.store_base import read, tally, write_each
from spectator.service.labels.task_store import insert_new

__all__ = [
    "EpisodeRef",
    "EpisodeTaskError",
    "FeedbackCounts",
    "FeedbackStore",
    "FeedbackWrite",
    "FeedbackWritten",
    "NewPreference",
    "NewRating",
    "PreferenceConflictError",
    "PreferenceWritten",
    "RatingConflictError",
    "RatingScaleError",
    "RatingWritten",
    "ScaleConflictError",
    "StoredPreference",
    "StoredRating",
    "StoredScale",
    "level_index",
]


@dataclass(frozen=True)
class EpisodeRef:
    """An episode an item refers to: a stored one (``new`` None), or inline observations
    (``new``), stored with the item unless an episode of that id is stored already."""

    episode_id: str
    new: NewEpisode | None = None


@dataclass(frozen=True)
class NewPreference:
    preference_id: str
    task: str
    a: EpisodeRef
    b: EpisodeRef
    preferred: str  # "a", "b" or "tie"
    source: str

    @property
    def digest(self) -> str:
        a, b = self.a.episode_id, self.b.episode_id
        return preference_digest(self.task, a, b, self.preferred, self.source)


@dataclass(frozen=True)
class StoredPreference:
    preference_id: str
    task: str
    a: str
    b: str
    preferred: str
    source: str
    digest: str
    created_at: float


@dataclass(frozen=True)
class NewRating:
    """A rating of ``episode``: a level's name, or its index (0 = worst)."""

    task: str
    episode: EpisodeRef
    rating: str | int
    source: str


@dataclass(frozen=True)
class StoredRating:
    episode_id: str
    task: str
    rating: int  # the index into ``scale``
    level: str  # scale[rating]
    source: str
    created_at: float


@dataclass(frozen=True)
class StoredScale:
    task: str
    scale: tuple[str, ...]
    created_at: float


FeedbackWrite = NewPreference | NewRating


@dataclass(frozen=True)
class PreferenceWritten:
    """A stored preference; ``created``: this write stored it; ``new_episodes``: the inline
    episodes this write stored with it."""

    preference: StoredPreference
    created: bool
    new_episodes: tuple[StoredEpisode, ...] = ()


@dataclass(frozen=True)
class RatingWritten:
    """A stored rating and its episode; ``created``: this write stored the rating."""

    rating: StoredRating
    episode: StoredEpisode
    created: bool
    new_episodes: tuple[StoredEpisode, ...] = ()


FeedbackWritten = PreferenceWritten | RatingWritten


@dataclass(frozen=True)
class FeedbackCounts:
    """A task's preferences and ratings: how many, by source, ratings by scale index."""

    preferences: int = 0
    preference_sources: dict[str, int] = field(default_factory=dict)
    ratings: int = 0
    rating_sources: dict[str, int] = field(default_factory=dict)
    rating_levels: dict[int, int] = field(default_factory=dict)
    scale: tuple[str, ...] | None = None  # the stored scale, None while unset


class EpisodeTaskError(LabelStoreError):
    """A referenced episode belongs to another task than the item's."""

    def __init__(self, episode: StoredEpisode, task: str) -> None:
        super().__init__(episode.episode_id)
        self.episode = episode
        self.task = task


class PreferenceConflictError(LabelStoreError):
    """The preference id is stored with other content (``existing``)."""

    def __init__(self, existing: StoredPreference) -> None:
        super().__init__(existing.preference_id)
        self.existing = existing


class RatingConflictError(LabelStoreError):
    """The episode is rated already, with another rating or source (``existing``)."""

    def __init__(self, existing: StoredRating) -> None:
        super().__init__(existing.episode_id)
        self.existing = existing


class RatingScaleError(LabelStoreError):
    """``rating`` is not a level (or index) of the task's ``scale``."""

    def __init__(self, task: str, rating: str | int, scale: tuple[str, ...], set_: bool) -> None:
        super().__init__(str(rating))
        self.task = task
        self.rating = rating
        self.scale = scale
        self.set = set_  # the scale is stored (else: the default, not stored yet)


class ScaleConflictError(LabelStoreError):
    """The task's scale is set to other levels (``existing``)."""

    def __init__(self, existing: StoredScale) -> None:
        super().__init__(existing.task)
        self.existing = existing


class _RaceError(LabelStoreUnavailableError):
    """Another writer stored, between this item's checks and its inserts, a row this item
    meant to store: the whole write is rolled back (503; a retry sees the row)."""

    def __init__(self, what: str) -> None:
        super().__init__(f"{what} was stored by another request at the same moment")


def _preference(row: Any) -> StoredPreference:
    return StoredPreference(
        preference_id=row.preference_id,
        task=row.task,
        a=row.episode_a,
        b=row.episode_b,
        preferred=row.preferred,
        source=row.source,
        digest=row.digest,
        created_at=float(row.created_at),
    )


def _scale_json(scale: Sequence[str]) -> str:
    return json.dumps(list(scale), ensure_ascii=False, separators=(",", ":"))


def level_index(rating: str | int, scale: tuple[str, ...]) -> int | None:
    """The index of ``rating`` (a level's name, or an index) in ``scale``, or None."""
    if isinstance(rating, str):
        return scale.index(rating) if rating in scale else None
    return rating if 0 <= rating < len(scale) else None


class FeedbackStore:
    """Preferences, ratings and scales in the database of ``labels`` (synchronous,
    thread-safe, like it)."""

    def __init__(self, labels: LabelStore) -> None:
        self.labels = labels

    # -- writes ---------------------------------------------------------------------------------
    def write(self, writes: Sequence[FeedbackWrite]) -> list[FeedbackWritten | LabelStoreError]:
        """Does every item in one transaction; per item, what it wrote or why it failed.

        Raises:
            LabelStoreUnavailableError: the database failed, or a race with another writer
                (nothing was stored; a retry succeeds).
        """
        return write_each(self.labels, writes, self._one)

    def _one(
        self, conn: Connection, w: FeedbackWrite, now: float
    ) -> FeedbackWritten | LabelStoreError:
        if isinstance(w, NewPreference):
            return self._add_preference(conn, w, now)
        return self._add_rating(conn, w, now)

    @staticmethod
    def _find(
        conn: Connection, ref: EpisodeRef, task: str
    ) -> StoredEpisode | NewEpisode | LabelStoreError:
        """The stored episode ``ref`` names, or the new one to store; or why it cannot be."""
        stored = find_episode(conn, ref.episode_id)
        if stored is None:
            return ref.new if ref.new is not None else EpisodeMissingError(ref.episode_id)
        if ref.new is not None and (stored.digest != ref.new.digest or stored.task != task):
            return EpisodeConflictError(stored)
        if stored.task != task:
            return EpisodeTaskError(stored, task)
        return stored

    @classmethod
    def _store_episode(
        cls, conn: Connection, ep: NewEpisode, now: float
    ) -> tuple[StoredEpisode, bool]:
        """Stores ``ep``; the stored episode and whether this call stored it (an episode of the
        same content stored meanwhile by another writer is that one)."""
        if insert_new(conn, EPISODES, episode_values(ep, now), "episode_id"):
            return new_stored_episode(ep, now), True
        found = cls._find(conn, EpisodeRef(ep.episode_id, ep), ep.task)
        if not isinstance(found, StoredEpisode):
            raise _RaceError(f"episode {ep.episode_id}")
        return found, False

    def _add_preference(
        self, conn: Connection, p: NewPreference, now: float
    ) -> PreferenceWritten | LabelStoreError:
        found = []
        for ref in (p.a, p.b):
            episode = self._find(conn, ref, p.task)
            if isinstance(episode, LabelStoreError):
                return episode
            found.append(episode)
        digest = p.digest
        existing = self._preference_of(conn, p.preference_id)
        if existing is not None:
            if existing.digest != digest:
                return PreferenceConflictError(existing)
            return PreferenceWritten(existing, False)
        new = []
        for episode in found:
            if isinstance(episode, NewEpisode):
                stored, created = self._store_episode(conn, episode, now)
                if created:
                    new.append(stored)
        values = {
            "preference_id": p.preference_id,
            "task": p.task,
            "episode_a": p.a.episode_id,
            "episode_b": p.b.episode_id,
            "preferred": p.preferred,
            "source": p.source,
            "digest": digest,
            "created_at": now,
        }
        if not insert_new(conn, PREFERENCES, values, "preference_id"):
            # Stored by another writer since the check (PostgreSQL; SQLite writers queue).
            existing = self._preference_of(conn, p.preference_id)
            if existing is not None and existing.digest == digest:
                return PreferenceWritten(existing, False, tuple(new))
            if existing is not None and not new:
                return PreferenceConflictError(existing)
            raise _RaceError(f"preference {p.preference_id}")
        stored_preference = StoredPreference(
            p.preference_id,
            p.task,
            p.a.episode_id,
            p.b.episode_id,
            p.preferred,
            p.source,
            digest,
            now,
        )
        return PreferenceWritten(stored_preference, True, tuple(new))

    @staticmethod
    def _preference_of(conn: Connection, preference_id: str) -> StoredPreference | None:
        row = conn.execute(
            select(PREFERENCES).where(PREFERENCES.c.preference_id == preference_id)
        ).first()
        return None if row is None else _preference(row)

    @staticmethod
    def _scale_of(conn: Connection, task: str) -> StoredScale | None:
        row = conn.execute(select(TASK_SCALES).where(TASK_SCALES.c.task == task)).first()
        if row is None:
            return None
        return StoredScale(row.task, parse_scale(row.scale), float(row.created_at))

    @staticmethod
    def _rating_of(
        conn: Connection, episode_id: str, scale: tuple[str, ...]
    ) -> StoredRating | None:
        row = conn.execute(select(RATINGS).where(RATINGS.c.episode_id == episode_id)).first()
        if row is None:
            return None
        index = int(row.rating)
        level = scale[index] if index < len(scale) else str(index)
        return StoredRating(episode_id, row.task, index, level, row.source, float(row.created_at))

    def _add_rating(
        self, conn: Connection, r: NewRating, now: float
    ) -> RatingWritten | LabelStoreError:
        episode = self._find(conn, r.episode, r.task)
        if isinstance(episode, LabelStoreError):
            return episode
        stored_scale = self._scale_of(conn, r.task)
        scale = stored_scale.scale if stored_scale is not None else DEFAULT_SCALE
        index = level_index(r.rating, scale)
        if index is None:
            return RatingScaleError(r.task, r.rating, scale, stored_scale is not None)
        episode_id = r.episode.episode_id
        existing = self._rating_of(conn, episode_id, scale)
        if existing is not None:
            if existing.rating == index and existing.source == r.source:
                assert isinstance(episode, StoredEpisode)  # a rated episode is stored
                return RatingWritten(existing, episode, False)
            return RatingConflictError(existing)
        new: tuple[StoredEpisode, ...] = ()
        if isinstance(episode, NewEpisode):
            episode, created = self._store_episode(conn, episode, now)
            new = (episode,) if created else ()
        if stored_scale is None:
            # The default scale, fixed by the first rating (module docstring).
            values = {"task": r.task, "scale": _scale_json(DEFAULT_SCALE), "created_at": now}
            if not insert_new(conn, TASK_SCALES, values, "task"):
                meanwhile = self._scale_of(conn, r.task)
                if meanwhile is None or meanwhile.scale != DEFAULT_SCALE:
                    raise _RaceError(f"the scale of task {r.task}")  # a retry checks against it
        values = {
            "episode_id": episode_id,
            "task": r.task,
            "rating": index,
            "source": r.source,
            "created_at": now,
        }
        if not insert_new(conn, RATINGS, values, "episode_id"):
            existing = self._rating_of(conn, episode_id, scale)
            if existing is not None and existing.rating == index and existing.source == r.source:
                return RatingWritten(existing, episode, False, new)
            if existing is not None and not new:
                return RatingConflictError(existing)
            raise _RaceError(f"the rating of episode {episode_id}")
        rating = StoredRating(episode_id, r.task, index, scale[index], r.source, now)
        return RatingWritten(rating, episode, True, new)

    def set_scale(self, task: str, scale: tuple[str, ...]) -> tuple[StoredScale, bool]:
        """Sets ``task``'s scale; the stored scale and whether this call stored it.

        Raises:
            ScaleConflictError: the task's scale is set to other levels (by an earlier call,
                or to the default by its first rating).
            LabelStoreUnavailableError: the database failed.
        """
        self.labels.ensure_schema()
        now = self.labels.clock()
        values = {"task": task, "scale": _scale_json(scale), "created_at": now}
        try:
            with self.labels.begin_write() as conn:
                if insert_new(conn, TASK_SCALES, values, "task"):
                    return StoredScale(task, scale, now), True
                existing = self._scale_of(conn, task)
        except SQLAlchemyError as exc:
            raise self.labels.unavailable(exc) from None
        if existing is None:
            raise LabelStoreUnavailableError(f"the database refused the scale of {task} silently")
        if existing.scale != scale:
            raise ScaleConflictError(existing)
        return existing, False

    # -- reads ----------------------------------------------------------------------------------
    def scale(self, task: str) -> StoredScale | None:
        """``task``'s stored scale, or None (then the default applies)."""
        return read(self.labels, lambda conn: self._scale_of(conn, task))

    def counts(self, task: str | None = None) -> dict[str, FeedbackCounts]:
        """Preferences and ratings per task (only ``task``'s when given), and the stored
        scales, for ``GET /v1/tasks``."""
        preferences = select(PREFERENCES.c.task, PREFERENCES.c.source, func.count()).group_by(
            PREFERENCES.c.task, PREFERENCES.c.source
        )
        ratings = select(RATINGS.c.task, RATINGS.c.source, RATINGS.c.rating, func.count()).group_by(
            RATINGS.c.task, RATINGS.c.source, RATINGS.c.rating
        )
        scales = select(TASK_SCALES.c.task, TASK_SCALES.c.scale)
        if task is not None:
            preferences = preferences.where(PREFERENCES.c.task == task)
            ratings = ratings.where(RATINGS.c.task == task)
            scales = scales.where(TASK_SCALES.c.task == task)
        preference_rows, rating_rows, scale_rows = read(
            self.labels,
            lambda conn: (
                conn.execute(preferences).all(),
                conn.execute(ratings).all(),
                conn.execute(scales).all(),
            ),
        )
        judges: dict[str, dict[str, int]] = {}
        raters: dict[str, dict[str, int]] = {}
        levels: dict[str, dict[int, int]] = {}
        for name, source, n in preference_rows:
            tally(judges.setdefault(str(name), {}), str(source), int(n))
        for name, source, level, n in rating_rows:
            tally(raters.setdefault(str(name), {}), str(source), int(n))
            tally(levels.setdefault(str(name), {}), int(level), int(n))
        stored = {str(name): parse_scale(text) for name, text in scale_rows}
        return {
            name: FeedbackCounts(
                preferences=sum(judges.get(name, {}).values()),
                preference_sources=dict(sorted(judges.get(name, {}).items())),
                ratings=sum(raters.get(name, {}).values()),
                rating_sources=dict(sorted(raters.get(name, {}).items())),
                rating_levels=dict(sorted(levels.get(name, {}).items())),
                scale=stored.get(name),
            )
            for name in sorted(set(judges) | set(raters) | set(stored))
        }
