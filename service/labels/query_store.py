"""What ``GET /v1/queries`` reads from the label database: :class:`QueryStore`.

The candidates of a query are a task's stored episodes (``EPISODES``) without a label of the
kind asked for: no return, or no rating (``RATINGS``); for
preferences, every stored episode, and the pairs already compared (``PREFERENCES``, either
order) to leave out. Lists come oldest first (insertion order), ids and step counts only;
:meth:`QueryStore.observations` reads the observations of the few that are scored, each
checked against its digest (:func:`~spectator.labelstore.read_task_episodes`).

An episode has a return when a ``RETURNS`` row labels it, or when a model-form label of one of
the task's models (``LABELS``, which training reads beside them:
:func:`~spectator.labelstore.read_task_labels`) has its ``episode_id`` or comes from its
session: a ``record: true`` session labelled by ``POST /v1/sessions/{id}/label`` is stored as
an episode (id: the session's) and as a label (id: ``session-<id>`` by default), the same
observations twice. The labels are read once and matched in Python (``LABELS`` has no index
on ``session_id``).

Every method is synchronous (the service runs them in worker threads) and raises
:class:`~spectator.service.labels.label_store.LabelStoreUnavailableError` when the database
does not answer.
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import Connection, exists, select
from sqlalchemy.exc import SQLAlchemyError

from spectator.labelstore import EPISODES, LABELS, PREFERENCES, RATINGS, RETURNS
from spectator.labelstore import read_task_episodes as _read_task_episodes
from spectator.service.labels.label_store import LabelStore
from spectator.service.labels.store_base import read

__all__ = ["PoolEpisode", "QueryStore"]


@dataclass(frozen=True)
class PoolEpisode:
    """A stored episode a query may propose: its id and length."""

    episode_id: str
    steps: int


class QueryStore:
    """Reads for ``GET /v1/queries`` from the database of ``labels`` (thread-safe)."""

    def __init__(self, labels: LabelStore) -> None:
        self.labels = labels

    def unlabelled(self, task: str, kind: Literal["return", "rating"]) -> list[PoolEpisode]:
        """``task``'s stored episodes without a ``kind`` label, oldest first."""
        query = select(EPISODES.c.episode_id, EPISODES.c.steps, EPISODES.c.session_id).where(
            EPISODES.c.task == task
        )
        table = RETURNS if kind == "return" else RATINGS
        query = query.where(~exists().where(table.c.episode_id == EPISODES.c.episode_id))
        labels = select(LABELS.c.episode_id, LABELS.c.session_id).where(
            LABELS.c.model.startswith(f"{task}-", autoescape=True)
        )

        def pool(conn: Connection) -> list[PoolEpisode]:
            rows = conn.execute(query.order_by(EPISODES.c.id)).all()
            labelled = conn.execute(labels).all() if kind == "return" else []
            ids = {str(r.episode_id) for r in labelled}
            sessions = {str(r.session_id) for r in labelled if r.session_id is not None}
            return [
                PoolEpisode(str(r.episode_id), int(r.steps))
                for r in rows
                if str(r.episode_id) not in ids
                and (r.session_id is None or str(r.session_id) not in sessions)
            ]

        return read(self.labels, pool)

    def episodes(self, task: str) -> list[PoolEpisode]:
        """Every stored episode of ``task``, oldest first."""
        query = select(EPISODES.c.episode_id, EPISODES.c.steps).where(EPISODES.c.task == task)

        def pool(conn: Connection) -> list[PoolEpisode]:
            rows = conn.execute(query.order_by(EPISODES.c.id)).all()
            return [PoolEpisode(str(r.episode_id), int(r.steps)) for r in rows]

        return read(self.labels, pool)

    def compared(self, task: str) -> set[tuple[str, str]]:
        """The pairs of ``task``'s episodes a preference compares, each as ``(lower id,
        higher id)`` whichever order it was stored in."""
        query = select(PREFERENCES.c.episode_a, PREFERENCES.c.episode_b).where(
            PREFERENCES.c.task == task
        )

        def pairs(conn: Connection) -> set[tuple[str, str]]:
            rows = conn.execute(query).all()
            return {(min(str(a), str(b)), max(str(a), str(b))) for a, b in rows}

        return read(self.labels, pairs)

    def observations(
        self, task: str, episode_ids: Collection[str]
    ) -> dict[str, NDArray[np.float32]]:
        """The observations (T, D) of those of ``episode_ids`` that are stored episodes of
        ``task``, checked against their digests."""
        self.labels.ensure_schema()
        try:
            return _read_task_episodes(self.labels.engine, task, episode_ids)
        except SQLAlchemyError as exc:
            raise self.labels.unavailable(exc) from None
