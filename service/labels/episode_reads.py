"""Reading stored episodes back: :class:`EpisodeReads`, for ``GET /v1/tasks/{name}/episodes``
and ``GET /v1/episodes/{episode_id}`` (the page at ``/ui`` browses and labels them).

A listing is one page of a task's episodes, newest first (the most recent are the ones a
labeller is asked about), each with what is stored about it: its return label (value and
source), its rating (the level's index and source) and how many preferences compare it.
Observations are read for one episode at a time and checked against its digest
(:func:`~spectator.labelstore.read_task_episodes`), so a page never sends a corrupt row as
if it were data.

Every method is synchronous (the routes run them in worker threads) and raises
:class:`~spectator.service.labels.label_store.LabelStoreUnavailableError` when the database
does not answer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import Connection, func, or_, select, union_all
from sqlalchemy.exc import SQLAlchemyError

from spectator.labelstore import EPISODES, PREFERENCES, RATINGS, RETURNS
from spectator.labelstore import read_task_episodes as _read_task_episodes
from spectator.service.labels.episode_store import EPISODE_COLUMNS, StoredEpisode, stored_episode
from spectator.service.labels.label_store import LabelStore
from spectator.service.labels.store_base import read

__all__ = ["EpisodeLabels", "EpisodePage", "EpisodeReads", "ListedEpisode"]


@dataclass(frozen=True)
class EpisodeLabels:
    """What is stored about one episode: its return (value, source), its rating (index into
    the task's scale, source), and the number of preferences that compare it."""

    ret: tuple[float, str] | None = None
    rating: tuple[int, str] | None = None
    preferences: int = 0


@dataclass(frozen=True)
class ListedEpisode:
    episode: StoredEpisode
    labels: EpisodeLabels


@dataclass(frozen=True)
class EpisodePage:
    """``total`` episodes of the task; ``items`` from ``offset``, newest first."""

    total: int
    items: list[ListedEpisode]


def _labels_of(conn: Connection, ids: list[str]) -> dict[str, EpisodeLabels]:
    if not ids:
        return {}
    returns = {
        str(r.episode_id): (float(r.return_value), str(r.source))
        for r in conn.execute(
            select(RETURNS.c.episode_id, RETURNS.c.return_value, RETURNS.c.source).where(
                RETURNS.c.episode_id.in_(ids)
            )
        )
    }
    ratings = {
        str(r.episode_id): (int(r.rating), str(r.source))
        for r in conn.execute(
            select(RATINGS.c.episode_id, RATINGS.c.rating, RATINGS.c.source).where(
                RATINGS.c.episode_id.in_(ids)
            )
        )
    }
    sides = union_all(
        select(PREFERENCES.c.episode_a.label("episode_id")).where(PREFERENCES.c.episode_a.in_(ids)),
        select(PREFERENCES.c.episode_b.label("episode_id")).where(PREFERENCES.c.episode_b.in_(ids)),
    ).subquery()
    compared = {
        str(episode_id): int(n)
        for episode_id, n in conn.execute(
            select(sides.c.episode_id, func.count()).group_by(sides.c.episode_id)
        )
    }
    return {
        i: EpisodeLabels(returns.get(i), ratings.get(i), compared.get(i, 0))
        for i in ids
        if i in returns or i in ratings or i in compared
    }


class EpisodeReads:
    """Reads of stored episodes from the database of ``labels`` (thread-safe)."""

    def __init__(self, labels: LabelStore) -> None:
        self.labels = labels

    def page(self, task: str, offset: int, limit: int, unlabelled: bool = False) -> EpisodePage:
        """``task``'s episodes from ``offset``, at most ``limit``, newest first; with
        ``unlabelled`` only those without a return, a rating or a preference."""
        where = [EPISODES.c.task == task]
        if unlabelled:
            where.append(
                ~select(RETURNS.c.id).where(RETURNS.c.episode_id == EPISODES.c.episode_id).exists()
            )
            where.append(
                ~select(RATINGS.c.id).where(RATINGS.c.episode_id == EPISODES.c.episode_id).exists()
            )
            where.append(
                ~select(PREFERENCES.c.id)
                .where(
                    or_(
                        PREFERENCES.c.episode_a == EPISODES.c.episode_id,
                        PREFERENCES.c.episode_b == EPISODES.c.episode_id,
                    )
                )
                .exists()
            )

        def query(conn: Connection) -> EpisodePage:
            total = int(conn.execute(select(func.count()).where(*where)).scalar_one())
            rows = conn.execute(
                select(*EPISODE_COLUMNS)
                .where(*where)
                .order_by(EPISODES.c.id.desc())
                .offset(offset)
                .limit(limit)
            ).all()
            episodes = [stored_episode(r) for r in rows]
            labels = _labels_of(conn, [e.episode_id for e in episodes])
            return EpisodePage(
                total,
                [ListedEpisode(e, labels.get(e.episode_id, EpisodeLabels())) for e in episodes],
            )

        return read(self.labels, query)

    def one(self, episode_id: str) -> tuple[ListedEpisode, NDArray[np.float32]] | None:
        """The stored episode ``episode_id``, what is stored about it and its observations
        (T, D), checked against its digest; None when no episode has the id."""

        def query(conn: Connection) -> ListedEpisode | None:
            row = conn.execute(
                select(*EPISODE_COLUMNS).where(EPISODES.c.episode_id == episode_id)
            ).first()
            if row is None:
                return None
            episode = stored_episode(row)
            labels = _labels_of(conn, [episode_id]).get(episode_id, EpisodeLabels())
            return ListedEpisode(episode, labels)

        found = read(self.labels, query)
        if found is None:
            return None
        try:
            observations = _read_task_episodes(self.labels.engine, found.episode.task, [episode_id])
        except SQLAlchemyError as exc:
            raise self.labels.unavailable(exc) from None
        if episode_id not in observations:  # deleted between the two reads
            return None
        return found, observations[episode_id]
