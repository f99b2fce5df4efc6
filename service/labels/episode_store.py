"""Stored episodes and their return labels: :class:`EpisodeStore` (``EPISODES``, ``RETURNS``).

An episode is a trajectory of a task, stored with or without its return; a return label
refers to a stored episode by ``episode_id``. Writes come as a list of items
(:data:`Write`: an episode, an episode with its return, a return for a stored episode, or a
model-form label of ``LABELS``) and are done in **one transaction**: the answers come after
one commit, and a batch of a thousand costs one fsync, not a thousand. Each item is
checked before anything of it is written, so an item that fails (its error is its answer,
not raised) leaves nothing of itself, and the others are stored.

Idempotency, as for labels: the unique ``episode_id`` decides (``INSERT … ON CONFLICT DO
NOTHING``); an episode stored again with the same digest (task, T, D, observations) is a
repeat, with another digest an :class:`EpisodeConflictError`; a return stored again with
the same value and source is a repeat, with another an :class:`ReturnConflictError`.

Exceptions (answers of items, or raised by the reads):

    LabelStoreError
     ├── EpisodeConflictError         the episode id is stored with other observations
     ├── ReturnConflictError          the episode is labelled with another return
     ├── EpisodeMissingError          labelling an episode that is not stored
     └── LabelConflictError           (label_store) a model-form label with other content
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy import Connection, func, select

from spectator.labelstore import EPISODES, LABELS, RETURNS, model_task
from spectator.service.labels.label_store import (
    LabelConflictError,
    LabelStore,
    LabelStoreError,
    LabelStoreUnavailableError,
    NewLabel,
    StoredLabel,
)
from spectator.service.labels.store_base import read, tally, write_each
from spectator.service.labels.task_store import insert_new

#: The columns of ``EPISODES`` but its observations.
EPISODE_COLUMNS = [c for c in EPISODES.c if c.name != "observations"]

__all__ = [
    "EPISODE_COLUMNS",
    "AddEpisode",
    "AddLabel",
    "AddLabelledEpisode",
    "AddReturn",
    "EpisodeConflictError",
    "EpisodeMissingError",
    "EpisodeStore",
    "EpisodeWritten",
    "LabelWritten",
    "NewEpisode",
    "NewReturn",
    "ReturnConflictError",
    "ReturnWritten",
    "StoredEpisode",
    "StoredReturn",
    "TaskCounts",
    "Write",
    "Written",
    "episode_values",
    "find_episode",
    "new_stored_episode",
    "stored_episode",
]


@dataclass(frozen=True)
class NewEpisode:
    """A validated episode, ready to insert (``observations`` encoded, ``digest`` made)."""

    episode_id: str
    task: str
    source: str
    steps: int
    obs_dim: int
    observations: bytes
    digest: str
    session_id: str | None = None


@dataclass(frozen=True)
class StoredEpisode:
    """A stored episode without its observations."""

    episode_id: str
    task: str
    source: str
    steps: int
    obs_dim: int
    digest: str
    session_id: str | None
    created_at: float


@dataclass(frozen=True)
class NewReturn:
    """A return label for the episode ``episode_id``."""

    episode_id: str
    ret: float
    source: str


@dataclass(frozen=True)
class StoredReturn:
    episode_id: str
    task: str
    ret: float
    source: str
    created_at: float


# -- the items of a write, and what each answers ------------------------------------------------
@dataclass(frozen=True)
class AddEpisode:
    episode: NewEpisode


@dataclass(frozen=True)
class AddLabelledEpisode:
    """An episode and its return (``POST /v1/labels {task, …}``)."""

    episode: NewEpisode
    ret: NewReturn


@dataclass(frozen=True)
class AddReturn:
    """A return for an episode stored earlier (``POST /v1/labels {episode_id, return}``)."""

    ret: NewReturn


@dataclass(frozen=True)
class AddLabel:
    """A model-form label (``LABELS``), as :meth:`LabelStore.add` stores it."""

    label: NewLabel


Write = AddEpisode | AddLabelledEpisode | AddReturn | AddLabel


@dataclass(frozen=True)
class EpisodeWritten:
    episode: StoredEpisode
    created: bool


@dataclass(frozen=True)
class ReturnWritten:
    """The labelled episode and its return; ``created``: this write stored the return."""

    episode: StoredEpisode
    ret: StoredReturn
    created: bool


@dataclass(frozen=True)
class LabelWritten:
    label: StoredLabel
    created: bool


Written = EpisodeWritten | ReturnWritten | LabelWritten


@dataclass(frozen=True)
class TaskCounts:
    """A task's stored episodes, and its return labels in either form (each once), also by
    source."""

    episodes: int = 0
    labels: int = 0
    label_sources: dict[str, int] = field(default_factory=dict)


class EpisodeConflictError(LabelStoreError):
    """The episode id is stored with another digest (``existing``)."""

    def __init__(self, existing: StoredEpisode) -> None:
        super().__init__(existing.episode_id)
        self.existing = existing


class ReturnConflictError(LabelStoreError):
    """The episode is labelled already, with another return or source (``existing``)."""

    def __init__(self, existing: StoredReturn) -> None:
        super().__init__(existing.episode_id)
        self.existing = existing


class EpisodeMissingError(LabelStoreError):
    """No stored episode has this id."""

    def __init__(self, episode_id: str) -> None:
        super().__init__(episode_id)
        self.episode_id = episode_id


def stored_episode(row: Any) -> StoredEpisode:
    """An ``EPISODES`` row (read without its observations) as a :class:`StoredEpisode`."""
    return StoredEpisode(
        episode_id=row.episode_id,
        task=row.task,
        source=row.source,
        steps=int(row.steps),
        obs_dim=int(row.obs_dim),
        digest=row.digest,
        session_id=row.session_id,
        created_at=float(row.created_at),
    )


def episode_values(ep: NewEpisode, now: float) -> dict[str, Any]:
    """The ``EPISODES`` row of ``ep``, stored at ``now``."""
    return {
        "episode_id": ep.episode_id,
        "task": ep.task,
        "source": ep.source,
        "steps": ep.steps,
        "obs_dim": ep.obs_dim,
        "observations": ep.observations,
        "digest": ep.digest,
        "session_id": ep.session_id,
        "created_at": now,
    }


def new_stored_episode(ep: NewEpisode, now: float) -> StoredEpisode:
    """``ep`` as stored at ``now`` by this write."""
    return StoredEpisode(
        episode_id=ep.episode_id,
        task=ep.task,
        source=ep.source,
        steps=ep.steps,
        obs_dim=ep.obs_dim,
        digest=ep.digest,
        session_id=ep.session_id,
        created_at=now,
    )


def find_episode(conn: Connection, episode_id: str) -> StoredEpisode | None:
    """The stored episode ``episode_id`` (without its observations), or None."""
    row = conn.execute(select(*EPISODE_COLUMNS).where(EPISODES.c.episode_id == episode_id)).first()
    return None if row is None else stored_episode(row)


def _return(row: Any) -> StoredReturn:
    return StoredReturn(
        episode_id=row.episode_id,
        task=row.task,
        ret=float(row.return_value),
        source=row.source,
        created_at=float(row.created_at),
    )


def _label(row: Any) -> StoredLabel:
    return StoredLabel(
        label_id=int(row.id),
        episode_id=row.episode_id,
        model=row.model,
        model_version=int(row.model_version),
        source=row.source,
        ret=float(row.return_value),
        steps=int(row.steps),
        obs_dim=int(row.obs_dim),
        digest=row.digest,
        session_id=row.session_id,
        created_at=float(row.created_at),
    )


_LABEL_COLUMNS = [c for c in LABELS.c if c.name != "observations"]


class _VanishedRowError(LabelStoreUnavailableError):
    """A row the database refused to insert is not there to compare with."""

    def __init__(self, what: str) -> None:
        super().__init__(f"the database refused {what} without holding another")


class EpisodeStore:
    """Episodes and returns in the database of ``labels`` (synchronous, thread-safe)."""

    def __init__(self, labels: LabelStore) -> None:
        self.labels = labels

    # -- writes ---------------------------------------------------------------------------------
    def write(self, writes: Sequence[Write]) -> list[Written | LabelStoreError]:
        """Does every item in one transaction; per item, what it wrote or why it failed.

        Raises:
            LabelStoreUnavailableError: the database failed (nothing was stored).
        """
        return write_each(self.labels, writes, self._one)

    def _one(self, conn: Connection, w: Write, now: float) -> Written | LabelStoreError:
        if isinstance(w, AddEpisode):
            return self._add_episode(conn, w.episode, now)
        if isinstance(w, AddLabelledEpisode):
            stored = self._add_episode(conn, w.episode, now)
            if not isinstance(stored, EpisodeWritten):
                return stored
            return self._add_return(conn, stored, w.ret, now)
        if isinstance(w, AddReturn):
            episode = find_episode(conn, w.ret.episode_id)
            if episode is None:
                return EpisodeMissingError(w.ret.episode_id)
            return self._add_return(conn, EpisodeWritten(episode, False), w.ret, now)
        return self._add_label(conn, w.label, now)

    @staticmethod
    def _add_episode(
        conn: Connection, ep: NewEpisode, now: float
    ) -> EpisodeWritten | EpisodeConflictError:
        if insert_new(conn, EPISODES, episode_values(ep, now), "episode_id"):
            return EpisodeWritten(new_stored_episode(ep, now), True)
        existing = find_episode(conn, ep.episode_id)
        if existing is None:
            raise _VanishedRowError(f"episode {ep.episode_id}")
        if existing.digest != ep.digest or existing.task != ep.task:
            return EpisodeConflictError(existing)
        return EpisodeWritten(existing, False)

    @staticmethod
    def _add_return(
        conn: Connection, stored: EpisodeWritten, ret: NewReturn, now: float
    ) -> ReturnWritten | ReturnConflictError:
        episode = stored.episode
        values = {
            "episode_id": episode.episode_id,
            "task": episode.task,
            "return_value": ret.ret,
            "source": ret.source,
            "created_at": now,
        }
        if insert_new(conn, RETURNS, values, "episode_id"):
            new = StoredReturn(episode.episode_id, episode.task, ret.ret, ret.source, now)
            return ReturnWritten(episode, new, True)
        row = conn.execute(
            select(RETURNS).where(RETURNS.c.episode_id == episode.episode_id)
        ).first()
        if row is None:
            raise _VanishedRowError(f"the return of episode {episode.episode_id}")
        existing = _return(row)
        if existing.ret == ret.ret and existing.source == ret.source:
            return ReturnWritten(episode, existing, False)
        if stored.created:
            # A return for an episode this transaction has just inserted: another writer
            # labelled an episode it could not see. Roll the whole write back (503: retry).
            raise _VanishedRowError(f"episode {episode.episode_id}, labelled while it was stored")
        return ReturnConflictError(existing)

    @staticmethod
    def _add_label(
        conn: Connection, label: NewLabel, now: float
    ) -> LabelWritten | LabelConflictError:
        values = {
            "episode_id": label.episode_id,
            "model": label.model,
            "model_version": label.model_version,
            "source": label.source,
            "return_value": label.ret,
            "steps": label.steps,
            "obs_dim": label.obs_dim,
            "observations": label.observations,
            "digest": label.digest,
            "session_id": label.session_id,
            "created_at": now,
        }
        if insert_new(conn, LABELS, values, "episode_id"):
            row = conn.execute(
                select(LABELS.c.id).where(LABELS.c.episode_id == label.episode_id)
            ).first()
            if row is None:
                raise _VanishedRowError(f"label {label.episode_id}")
            stored = StoredLabel(
                label_id=int(row.id),
                episode_id=label.episode_id,
                model=label.model,
                model_version=label.model_version,
                source=label.source,
                ret=label.ret,
                steps=label.steps,
                obs_dim=label.obs_dim,
                digest=label.digest,
                session_id=label.session_id,
                created_at=now,
            )
            return LabelWritten(stored, True)
        found = conn.execute(
            select(*_LABEL_COLUMNS).where(LABELS.c.episode_id == label.episode_id)
        ).first()
        if found is None:
            raise _VanishedRowError(f"label {label.episode_id}")
        existing = _label(found)
        if existing.digest != label.digest:
            return LabelConflictError(existing)
        return LabelWritten(existing, False)

    # -- reads ----------------------------------------------------------------------------------
    def get(self, episode_id: str) -> StoredEpisode | None:
        """The stored episode with this id, or None."""
        return read(self.labels, lambda conn: find_episode(conn, episode_id))

    def counts(self, task: str | None = None) -> dict[str, TaskCounts]:
        """Episodes and return labels per task (only ``task``'s when given), labels also by
        source.

        Labels count as :func:`spectator.labelstore.read_task_labels` reads them: the
        returns of the task's episodes, plus the model-form labels of its models
        (``<task>-<arch>``) whose ``episode_id`` is not a labelled episode of the task.
        """
        episodes = select(EPISODES.c.task, func.count()).group_by(EPISODES.c.task)
        returns = select(RETURNS.c.task, RETURNS.c.source, func.count()).group_by(
            RETURNS.c.task, RETURNS.c.source
        )
        labels = (
            select(LABELS.c.model, LABELS.c.source, RETURNS.c.task, func.count())
            .select_from(LABELS.outerjoin(RETURNS, RETURNS.c.episode_id == LABELS.c.episode_id))
            .group_by(LABELS.c.model, LABELS.c.source, RETURNS.c.task)
        )
        if task is not None:
            episodes = episodes.where(EPISODES.c.task == task)
            returns = returns.where(RETURNS.c.task == task)
            labels = labels.where(LABELS.c.model.startswith(f"{task}-", autoescape=True))
        episode_rows, return_rows, label_rows = read(
            self.labels,
            lambda conn: (
                conn.execute(episodes).all(),
                conn.execute(returns).all(),
                conn.execute(labels).all(),
            ),
        )
        n_episodes = {str(t): int(n) for t, n in episode_rows}
        by_source: dict[str, dict[str, int]] = {}

        def add(owner: str, source: str, n: int) -> None:
            tally(by_source.setdefault(owner, {}), source, n)

        for t, source, n in return_rows:
            add(str(t), str(source), int(n))
        for model, source, labelled_task, n in label_rows:
            owner = model_task(str(model))
            if labelled_task == owner or (task is not None and owner != task):
                continue  # counted as its episode's label, or another task's model
            add(owner, str(source), int(n))
        return {
            t: TaskCounts(
                n_episodes.get(t, 0),
                sum(by_source.get(t, {}).values()),
                dict(sorted(by_source.get(t, {}).items())),
            )
            for t in sorted(set(n_episodes) | set(by_source))
        }
